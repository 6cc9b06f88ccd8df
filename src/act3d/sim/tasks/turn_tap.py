"""RLBench's turn_tap (PerAct's suite): a tap with a left and a right handle, each a cross bar on a
vertical hinge; grasp the named handle from above and turn it a quarter turn (by turning the
wrist). Success: that handle has turned by more than 90 degrees (RLBench's 1.57 rad). 6 keyposes."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import TABLE_TOP_Z, ChoiceTask, grasp_yaw, keypose, top_down_quat, z_quat

SIDES = ("left", "right")
BASE = (0.04, 0.12, 0.02)  # half sizes of the tap's base
STEM_H = 0.03  # half height of a handle's stem
BAR = (0.035, 0.008, 0.008)  # half sizes of a handle's cross bar
HANDLE_Y = 0.075  # handles' offset from the centre along the base
TURN = np.deg2rad(105.0)
TURNED = np.pi / 2


class TurnTap(ChoiceTask):
    name = "turn_tap"
    templates = ("turn the {side} tap", "rotate the {side} tap", "grasp the {side} tap and turn it")
    argument = "side"
    choices = SIDES

    @classmethod
    def objects_xml(cls) -> str:
        bar_z = 2 * BASE[2] + 2 * STEM_H + BAR[2]
        handles = "".join(
            f'<body name="tap_{s}" pos="0 {y} 0">'
            f'<joint name="tap_{s}_joint" type="hinge" axis="0 0 1" range="-3 3" damping="0.05" frictionloss="0.01"/>'
            f'<geom name="tap_{s}_stem" type="cylinder" pos="0 0 {2 * BASE[2] + STEM_H}" size="0.008 {STEM_H}" '
            f'rgba="0.7 0.7 0.72 1" contype="0" conaffinity="0" mass="0.01"/>'
            f'<geom name="tap_{s}_bar" type="box" pos="0 0 {bar_z}" size="{BAR[0]} {BAR[1]} {BAR[2]}" '
            f'rgba="{"0.2 0.3 0.8" if s == "left" else "0.8 0.2 0.2"} 1" mass="0.02" friction="2 0.01 0.0001" '
            f'condim="4"/></body>'
            for s, y in (("left", HANDLE_Y), ("right", -HANDLE_Y))
        )
        excludes = "".join(f'<exclude body1="tap" body2="tap_{s}"/>' for s in SIDES)
        return (
            f'<body name="tap" pos="0 0 -1"><geom name="tap_base" type="box" pos="0 0 {BASE[2]}" '
            f'size="{BASE[0]} {BASE[1]} {BASE[2]}" rgba="0.75 0.75 0.78 1"/>{handles}</body>'
            f"<contact>{excludes}</contact>"
        )

    def reset(self, scene, rng, variation):
        self.side = SIDES[variation]
        # the tap faces the robot: its left handle (seen from the robot) is at +y in its frame
        pos = [rng.uniform(0.5, 0.62), rng.uniform(-0.12, 0.12), TABLE_TOP_Z]
        scene.set_fixed_body("tap", pos, z_quat(rng.uniform(-0.4, 0.4)))
        for s in SIDES:
            scene.data.joint(f"tap_{s}_joint").qpos[0] = rng.uniform(-0.5, 0.5)
        scene.forward()
        self._start = {s: scene.joint_qpos(f"tap_{s}_joint") for s in SIDES}
        return self.variation_args(variation)

    def expert(self, scene):
        g = scene.data.geom(f"tap_{self.side}_bar")
        p, R = g.xpos.copy(), g.xmat.reshape(3, 3)
        yaw = grasp_yaw(float(np.arctan2(R[1, 0], R[0, 0])) + np.pi / 2, symmetry=np.pi)  # close across the bar
        turn = -TURN if yaw > 0 else TURN  # towards zero yaw first: the wrist stays inside its range
        grasp = p + [0, 0, 0.004]
        q, q_turned = top_down_quat(yaw), top_down_quat(yaw + turn)
        return [
            keypose(grasp + [0, 0, 0.08], q, True),
            keypose(grasp, q, True),
            keypose(grasp, q, False),
            keypose(grasp, q_turned, False, ignore_collisions=True),
            keypose(grasp, q_turned, True, ignore_collisions=True),
            keypose(grasp + [0, 0, 0.08], q_turned, True),
        ]

    def success(self, scene) -> bool:
        return bool(abs(scene.joint_qpos(f"tap_{self.side}_joint") - self._start[self.side]) > TURNED)
