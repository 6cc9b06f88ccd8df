"""RLBench's place_cups (PerAct's suite): three cups stand on the table in front of a cup holder;
place 1, 2 or 3 of them (the variation) on the holder. Success: that many cups sit in the holder's
sockets and the gripper is open.

Adapted from RLBench: its mug tree holds mugs hung by their handles on three spokes, which this
two-finger gripper cannot do reliably. Here the holder is a plank with three cup-shaped sockets in
a row (the lower part of the cups' own tapered shell, without a bottom); a cup lowered into a socket
nests in it as in ``stack_cups``. The cups are ``stack_cups``'s, all of one colour (RLBench's mugs
look alike). The expert fills the sockets from the robot's right (-y), each with the remaining cup
nearest to it: pick by the rim facing the robot, carry without turning, lower into the socket.
8 keyposes per cup: pick (4) + place (4).
"""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import TABLE_TOP_Z, Task, z_quat
from act3d.sim.tasks.stack_cups import (
    BOTTOM_R,
    CLEAR,
    CUP_H,
    NEST,
    SLOPE,
    colour_cup,
    cup_keyposes,
    cup_xml,
    shell_geoms,
)

N_CUPS = 3
COUNTS = (1, 2, 3)
SOCKET_H = 0.035  # height of a socket
SOCKET_SPACING = 0.12  # metres between sockets along the plank
PLANK = (0.05, 0.19, 0.006)  # half sizes of the holder's plank
CUP_RGBA = (0.85, 0.85, 0.8, 1.0)
WOOD = "0.55 0.4 0.25 1"  # the holder's colour
ROW_Y = (-0.15, 0.0, 0.15)  # where the cups stand across the table (each moved by up to 2 cm), metres


class PlaceCups(Task):
    name = "place_cups"
    templates = (
        "place {n} {cups} on the cup holder", "pick up {n} {cups} and put {them} in the holder",
        "move {n} {cups} from the table to the cup holder", "set {n} {cups} into the sockets of the cup holder",
    )
    variations = tuple(f"{n} cup{'s' if n > 1 else ''}" for n in COUNTS)

    @classmethod
    def variation_args(cls, variation: int) -> dict:
        n = COUNTS[variation]
        return {"n": n, "cups": "cups" if n > 1 else "cup", "them": "them" if n > 1 else "it"}

    @classmethod
    def objects_xml(cls) -> str:
        top = 2 * PLANK[2]
        sockets = "".join(
            f'<body name="socket{j}" pos="0 {(j - 1) * SOCKET_SPACING} {top}">'
            f'{shell_geoms(f"socket{j}_wall", BOTTOM_R, BOTTOM_R + SLOPE * SOCKET_H, SOCKET_H, rgba=WOOD)}</body>'
            for j in range(len(COUNTS))
        )
        holder = (
            f'<body name="holder" pos="0 0 -1"><geom name="holder_plank" type="box" pos="0 0 {PLANK[2]}" '
            f'size="{PLANK[0]} {PLANK[1]} {PLANK[2]}" rgba="{WOOD}"/>{sockets}</body>'
        )
        return holder + "".join(cup_xml(f"cup{i}") for i in range(N_CUPS))

    def reset(self, scene, rng, variation):
        self.n = COUNTS[variation]
        holder = np.array([rng.uniform(0.61, 0.65), rng.uniform(-0.03, 0.03), TABLE_TOP_Z])
        scene.set_fixed_body("holder", holder, z_quat(rng.uniform(-0.25, 0.25)))
        for i, y in enumerate(ROW_Y):
            p = [rng.uniform(0.42, 0.48), y + rng.uniform(-0.02, 0.02), TABLE_TOP_Z]
            scene.set_free_body(f"cup{i}", p, [0, 0, 0, 1])
            colour_cup(scene, f"cup{i}", CUP_RGBA)
        return self.variation_args(variation)

    def _sockets(self, scene) -> list[np.ndarray]:
        """The sockets' base centres (3,), from the robot's right (-y)."""
        return [scene.body_pose(f"socket{j}")[0] for j in range(len(COUNTS))]

    def expert(self, scene):
        cups = {i: scene.body_pose(f"cup{i}")[0] for i in range(N_CUPS)}
        sockets = self._sockets(scene)
        clear_z = sockets[0][2] + NEST + CUP_H + CLEAR  # above the rims of cups in sockets and on the table
        out = []
        for socket in sockets[: self.n]:
            i = min(cups, key=lambda c: float(np.linalg.norm((cups[c] - socket)[:2])))
            out += cup_keyposes(cups.pop(i), socket + [0, 0, NEST], clear_z)
        return out

    def success(self, scene) -> bool:
        seated = 0
        for i in range(N_CUPS):
            p = scene.body_pose(f"cup{i}")[0]
            seated += any(np.linalg.norm((p - s)[:2]) < 0.01 and abs(p[2] - s[2] - NEST) < 0.3 * NEST
                          for s in self._sockets(scene))
        return seated >= self.n and scene.finger_opening() > 0.05
