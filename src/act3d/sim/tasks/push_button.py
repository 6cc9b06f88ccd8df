"""Push the button of a named colour (three spring-loaded buttons, an articulated object):
close the gripper, go above the button, press it. 3 keyposes."""

from __future__ import annotations

from act3d.sim.tasks.base import (
    COLORS,
    TABLE_TOP_Z,
    ColourTask,
    keypose,
    named_and_distractor_colors,
    sample_positions,
    top_down_quat,
)

N_BUTTONS = 3
TRAVEL = 0.012  # metres the cap can be pushed down
BASE_HALF_H = 0.015
CAP_HALF_H = 0.008
PRESSED = 0.008


class PushButton(ColourTask):
    name = "push_button"
    templates = ("push the {color} button", "press the {color} button", "push down the {color} button")
    colour_of = "button"

    @classmethod
    def objects_xml(cls) -> str:
        out = []
        for i in range(N_BUTTONS):
            out.append(
                f'<body name="button{i}" pos="0 0 -1">'
                f'<geom name="button{i}_base" type="box" size="0.03 0.03 {BASE_HALF_H}" rgba="0.3 0.3 0.3 1"/>'
                f'<body name="button{i}_cap" pos="0 0 {BASE_HALF_H + CAP_HALF_H}">'
                f'<joint name="button{i}_joint" type="slide" axis="0 0 1" range="-{TRAVEL} 0" stiffness="300" '
                f'damping="2" springref="0"/>'
                f'<geom name="button{i}_geom" type="cylinder" size="0.018 {CAP_HALF_H}" mass="0.01" rgba="1 0 0 1"/>'
                f"</body></body>"
            )
        excludes = "".join(f'<exclude body1="button{i}" body2="button{i}_cap"/>' for i in range(N_BUTTONS))
        return "".join(out) + f"<contact>{excludes}</contact>"

    def reset(self, scene, rng, variation):
        colors = named_and_distractor_colors(rng, variation, N_BUTTONS)
        for i, (c, p) in enumerate(zip(colors, sample_positions(rng, N_BUTTONS, 0.12), strict=True)):
            scene.set_fixed_body(f"button{i}", [p[0], p[1], TABLE_TOP_Z + BASE_HALF_H], [0, 0, 0, 1])
            scene.set_geom_rgba(f"button{i}_geom", COLORS[c])
        return self.variation_args(variation)

    def expert(self, scene):
        home, home_quat = scene.ee_pose()
        top = scene.body_pose("button0_cap")[0] + [0, 0, CAP_HALF_H]
        q = top_down_quat(0.0)
        # the closed fingertips reach ~1 cm below the grip site
        return [
            keypose(home, home_quat, False),
            keypose(top + [0, 0, 0.08], q, False),
            keypose(top + [0, 0, 0.006 - TRAVEL], q, False, ignore_collisions=True),
        ]

    def success(self, scene) -> bool:
        return bool(scene.joint_qpos("button0_joint") < -PRESSED)
