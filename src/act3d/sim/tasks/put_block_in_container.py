"""Put the named block into the container of a named colour (two open-top containers, two
blocks at random yaw). 8 keyposes: pick (4) + place (4)."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    COLOR_NAMES,
    COLORS,
    TABLE_TOP_Z,
    Task,
    box_body,
    grasp_yaw,
    pick_keyposes,
    place_keyposes,
    sample_positions,
    yaw_of,
    z_quat,
)

HALF = 0.02
INNER = 0.06  # half inner width of a container
WALL = 0.005
WALL_H = 0.025  # half wall height
N = 2


def container_xml(name: str) -> str:
    walls = [
        ("floor", (0, 0, WALL), (INNER + WALL, INNER + WALL, WALL)),
        ("w0", (INNER + WALL, 0, WALL_H), (WALL, INNER + 2 * WALL, WALL_H)),
        ("w1", (-INNER - WALL, 0, WALL_H), (WALL, INNER + 2 * WALL, WALL_H)),
        ("w2", (0, INNER + WALL, WALL_H), (INNER, WALL, WALL_H)),
        ("w3", (0, -INNER - WALL, WALL_H), (INNER, WALL, WALL_H)),
    ]
    geoms = "".join(
        f'<geom name="{name}_{n}" type="box" pos="{p[0]} {p[1]} {p[2]}" size="{s[0]} {s[1]} {s[2]}" rgba="1 0 0 1"/>'
        for n, p, s in walls
    )
    return f'<body name="{name}" pos="0 0 -1">{geoms}</body>'


class PutBlockInContainer(Task):
    name = "put_block_in_container"
    templates = (
        "put the {block} block in the {container} container", "place the {block} cube into the {container} box",
        "drop the {block} block in the {container} bin",
    )
    variations = tuple(f"{c} container" for c in COLOR_NAMES)

    @classmethod
    def variation_args(cls, variation: int) -> dict:
        return {"container": COLOR_NAMES[variation], "block": COLOR_NAMES[(variation + 1) % len(COLOR_NAMES)]}

    @classmethod
    def objects_xml(cls) -> str:
        return "".join(container_xml(f"container{i}") for i in range(N)) + "".join(
            box_body(f"block{i}", HALF) for i in range(N)
        )

    def reset(self, scene, rng, variation):
        target = COLOR_NAMES[variation]
        others = [c for c in COLOR_NAMES if c != target]
        cont_colors = [target, rng.choice(others)]
        block_colors = list(rng.choice(COLOR_NAMES, N, replace=False))
        cont_xy = sample_positions(rng, N, 0.2, region=((0.45, 0.65), (-0.25, 0.25)))
        # far enough from the containers for the open fingers (5 cm beside the block) to clear their walls
        block_xy = sample_positions(rng, N, 0.16, region=((0.38, 0.7), (-0.3, 0.3)), avoid=cont_xy)
        for i in range(N):
            scene.set_fixed_body(f"container{i}", [*cont_xy[i], TABLE_TOP_Z], z_quat(rng.uniform(-0.3, 0.3)))
            for g in ("floor", "w0", "w1", "w2", "w3"):
                scene.set_geom_rgba(f"container{i}_{g}", COLORS[cont_colors[i]])
            scene.set_free_body(f"block{i}", [*block_xy[i], self.on_table(HALF)], z_quat(rng.uniform(-np.pi, np.pi)))
            scene.set_geom_rgba(f"block{i}_geom", COLORS[block_colors[i]])
        return {"container": target, "block": block_colors[0]}

    def expert(self, scene):
        pos, quat = scene.body_pose("block0")
        yaw = grasp_yaw(yaw_of(quat))
        cont = scene.body_pose("container0")[0]
        drop = np.r_[cont[:2], TABLE_TOP_Z + 2 * WALL + HALF + 0.015]
        return pick_keyposes(pos, yaw, lift=0.15) + place_keyposes(drop, yaw, approach=0.1, retreat=0.1)

    def success(self, scene) -> bool:
        block = scene.body_pose("block0")[0]
        cont, quat = scene.body_pose("container0")
        c, s = np.cos(-yaw_of(quat)), np.sin(-yaw_of(quat))
        d = block[:2] - cont[:2]
        local = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        inside = bool(np.all(np.abs(local) < INNER))
        low = block[2] < TABLE_TOP_Z + 2 * WALL_H + HALF
        return inside and low and scene.finger_opening() > 0.05
