"""Put the square nut or the round ring (variation) on its peg: grasp the nut's handle (random
yaw), carry it over the matching peg with the gripper turned to yaw 0 (the handle along -x) and
lower it around the peg (6-8 mm clearance). 8 keyposes."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    TABLE_TOP_Z,
    WORKSPACE,
    ChoiceTask,
    grasp_yaw,
    keypose,
    rot_z,
    sample_positions,
    top_down_quat,
    yaw_of,
    z_quat,
)

NUTS = ("square nut", "round ring")
T = 0.0125  # half thickness of a nut
OUTER = 0.035
HOLE = 0.02  # half width of the square hole / inner radius of the ring
HANDLE = 0.03  # half length of the handle
PEG_R, PEG_H = 0.012, 0.03  # half width / radius and half height of a peg


def _box(name, pos, size, yaw=0.0):
    q = z_quat(yaw)
    return (
        f'<geom name="{name}" type="box" pos="{pos[0]:.5f} {pos[1]:.5f} {pos[2]:.5f}" '
        f'size="{size[0]:.5f} {size[1]:.5f} {size[2]:.5f}" quat="{q[3]:.6f} {q[0]:.6f} {q[1]:.6f} {q[2]:.6f}" '
        f'rgba="0.7 0.7 0.75 1" friction="1 0.005 0.0001" condim="4"/>'
    )


def nut_xml(name: str, round_: bool, handle: bool = True, outer: float = OUTER, hole: float = HOLE) -> str:
    """A free body ``name``: a square nut (or an 8-sided ring) of outer half width ``outer``, hole half
    width ``hole`` and half thickness :data:`T` (metres), with a handle along +x unless ``handle=False``."""
    half_side = (outer - hole) / 2
    if round_:
        n = 8
        tangent = outer * np.tan(np.pi / n)
        geoms = [
            _box(f"{name}_g{k}", ((hole + half_side) * np.cos(a), (hole + half_side) * np.sin(a), 0),
                 (half_side, tangent, T), a)
            for k, a in enumerate(np.arange(n) * 2 * np.pi / n)
        ]
    else:
        mid = hole + half_side
        geoms = [
            _box(f"{name}_g0", (mid, 0, 0), (half_side, outer, T)),
            _box(f"{name}_g1", (-mid, 0, 0), (half_side, outer, T)),
            _box(f"{name}_g2", (0, mid, 0), (hole, half_side, T)),
            _box(f"{name}_g3", (0, -mid, 0), (hole, half_side, T)),
        ]
    if handle:
        geoms.append(_box(f"{name}_handle", (outer + HANDLE, 0, 0), (HANDLE, 0.008, T)))
    return f'<body name="{name}" pos="0 0 -1"><freejoint/>{"".join(geoms)}</body>'


class PutNutOnPeg(ChoiceTask):
    name = "put_nut_on_peg"
    templates = ("put the {nut} on its peg", "place the {nut} onto the matching peg", "fit the {nut} over its peg")
    argument = "nut"
    choices = NUTS
    expert_version = 2

    @classmethod
    def objects_xml(cls) -> str:
        pegs = (
            f'<body name="peg0" pos="0 0 -1"><geom name="peg0_geom" type="box" size="{PEG_R} {PEG_R} {PEG_H}" '
            f'rgba="0.8 0.3 0.2 1"/></body>'
            f'<body name="peg1" pos="0 0 -1"><geom name="peg1_geom" type="cylinder" size="{PEG_R} {PEG_H}" '
            f'rgba="0.2 0.4 0.8 1"/></body>'
        )
        return nut_xml("nut0", False) + nut_xml("nut1", True) + pegs

    def reset(self, scene, rng, variation):
        self.nut = variation
        pegs = sample_positions(rng, 2, 0.12, region=((0.58, 0.68), (-0.22, 0.22)))
        nuts = sample_positions(rng, 2, 0.2, region=((0.38, 0.48), WORKSPACE[1]), avoid=pegs)
        for i in range(2):
            scene.set_fixed_body(f"peg{i}", [*pegs[i], TABLE_TOP_Z + PEG_H], [0, 0, 0, 1])
            # keep the handle pointing away from the pegs' side (towards -x, within 89 degrees: the grasp
            # yaw then never wraps, and turning it to 0 always brings the handle to -x)
            scene.set_free_body(f"nut{i}", [*nuts[i], TABLE_TOP_Z + T], z_quat(np.pi + rng.uniform(-1.55, 1.55)))
        return self.variation_args(variation)

    def expert(self, scene):
        nut, quat = scene.body_pose(f"nut{self.nut}")
        yaw = yaw_of(quat)
        handle = nut + (OUTER + HANDLE) * np.array([np.cos(yaw), np.sin(yaw), 0.0])
        grasp = np.r_[handle[:2], TABLE_TOP_Z + 0.016]
        g = grasp_yaw(yaw + np.pi / 2, symmetry=np.pi)
        q = top_down_quat(g)
        # carry with the gripper turned to yaw 0: the placing keyposes then have one orientation and sit at
        # a fixed world offset from the peg (the handle points along -x) instead of one that turns with
        # the nut's random yaw, where a few degrees of yaw error move the nut ring by 1 mm per degree
        q_place = top_down_quat(0.0)
        offset = (rot_z(-g) @ (grasp - nut))[:2]  # the nut, from the grasp, once the gripper turned by -g
        peg = scene.body_pose(f"peg{self.nut}")[0]
        over = np.r_[peg[:2] + offset, grasp[2]]
        return [
            keypose(grasp + [0, 0, 0.1], q, True),
            keypose(grasp, q, True),
            keypose(grasp, q, False),
            keypose(grasp + [0, 0, 0.1], q, False),
            keypose(over + [0, 0, 2 * PEG_H + 0.03], q_place, False),
            keypose(over + [0, 0, 0.006], q_place, False, ignore_collisions=True),
            keypose(over + [0, 0, 0.006], q_place, True, ignore_collisions=True),
            keypose(over + [0, 0, 0.1], q_place, True),
        ]

    def success(self, scene) -> bool:
        nut = scene.body_pose(f"nut{self.nut}")[0]
        peg = scene.body_pose(f"peg{self.nut}")[0]
        return bool(np.linalg.norm((nut - peg)[:2]) < 0.01 and nut[2] < TABLE_TOP_Z + T + 0.02)
