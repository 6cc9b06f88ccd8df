"""RLBench's meat_off_grill (PerAct's suite): a chicken leg and a steak lie on a grill; take the
named one off and set it down on the table in front of the grill. Success: that piece rests on the
table outside the grill's footprint and the gripper is open. 8 keyposes: pick (4) + place (4)."""

from __future__ import annotations

import numpy as np

from act3d.geometry import quat_to_matrix
from act3d.sim.tasks.base import (
    TABLE_TOP_Z,
    ChoiceTask,
    grasp_yaw,
    pick_keyposes,
    place_keyposes,
    yaw_of,
    z_quat,
)

MEAT = ("chicken", "steak")
GRILL = (0.09, 0.13, 0.035)  # half sizes of the grill's body, metres
CHICKEN_R, CHICKEN_L = 0.02, 0.03  # capsule radius and half length
STEAK = (0.035, 0.025, 0.015)
HALF_H = {"chicken": CHICKEN_R, "steak": STEAK[2]}
SLOT_Y = {"chicken": 0.055, "steak": -0.055}  # where each piece lies on the grill (grill frame)
IN_FRONT = 0.08  # set down this far in front of the grill's front edge


class MeatOffGrill(ChoiceTask):
    name = "meat_off_grill"
    templates = (
        "take the {meat} off the grill", "pick up the {meat} and put it down next to the grill",
        "remove the {meat} from the grill and set it aside",
    )
    argument = "meat"
    choices = MEAT

    @classmethod
    def objects_xml(cls) -> str:
        gx, gy, gz = GRILL
        bars = "".join(
            f'<geom name="grill_bar{i}" type="box" pos="{x:.3f} 0 {2 * gz + 0.002}" size="0.004 {gy - 0.01} 0.002" '
            f'rgba="0.15 0.15 0.15 1" contype="0" conaffinity="0"/>'
            for i, x in enumerate(np.linspace(-gx + 0.015, gx - 0.015, 7))
        )
        grill = (
            f'<body name="grill" pos="0 0 -1"><geom name="grill_body" type="box" pos="0 0 {gz}" '
            f'size="{gx} {gy} {gz}" rgba="0.3 0.3 0.32 1"/>{bars}</body>'
        )
        chicken = (
            f'<body name="chicken" pos="0 0 -1"><freejoint/><geom name="chicken_geom" type="capsule" '
            f'fromto="{-CHICKEN_L} 0 0 {CHICKEN_L} 0 0" size="{CHICKEN_R}" mass="0.05" rgba="0.85 0.6 0.35 1" '
            f'friction="1 0.005 0.0001" condim="4"/></body>'
        )
        steak = (
            f'<body name="steak" pos="0 0 -1"><freejoint/><geom name="steak_geom" type="box" '
            f'size="{STEAK[0]} {STEAK[1]} {STEAK[2]}" mass="0.05" rgba="0.55 0.15 0.12 1" '
            f'friction="1 0.005 0.0001" condim="4"/></body>'
        )
        return grill + chicken + steak

    def reset(self, scene, rng, variation):
        self.meat = MEAT[variation]
        pos = np.array([rng.uniform(0.56, 0.64), rng.uniform(-0.1, 0.1), TABLE_TOP_Z])
        yaw = rng.uniform(-0.3, 0.3)
        scene.set_fixed_body("grill", pos, z_quat(yaw))
        R = quat_to_matrix(z_quat(yaw))
        top = TABLE_TOP_Z + 2 * GRILL[2]
        for m in MEAT:
            local = np.array([rng.uniform(-0.02, 0.02), SLOT_Y[m] + rng.uniform(-0.01, 0.01), 0.0])
            p = pos + R @ local
            scene.set_free_body(m, [p[0], p[1], top + HALF_H[m]], z_quat(yaw + rng.uniform(-0.4, 0.4)))
        return self.variation_args(variation)

    def _grill_frame(self, scene, point):
        """``point`` (3,) in the grill's frame (x towards its back, y along its length)."""
        p, q = scene.body_pose("grill")
        return quat_to_matrix(q).T @ (np.asarray(point) - p)

    def expert(self, scene):
        pos, quat = scene.body_pose(self.meat)
        yaw = grasp_yaw(yaw_of(quat) + np.pi / 2, symmetry=np.pi)  # pinch across the piece's width
        grill, grill_quat = scene.body_pose("grill")
        R = quat_to_matrix(grill_quat)
        local = self._grill_frame(scene, pos)
        down = grill + R @ [-GRILL[0] - IN_FRONT, local[1], 0.0]
        down[2] = TABLE_TOP_Z + HALF_H[self.meat] + 0.005
        return pick_keyposes(pos, yaw, lift=0.1) + place_keyposes(down, yaw, approach=0.1, retreat=0.08)

    def success(self, scene) -> bool:
        p = scene.body_pose(self.meat)[0]
        local = self._grill_frame(scene, p)
        off = abs(local[0]) > GRILL[0] or abs(local[1]) > GRILL[1]
        return bool(off and p[2] < TABLE_TOP_Z + HALF_H[self.meat] + 0.01 and scene.finger_opening() > 0.05)
