"""RLBench's close_jar (PerAct's suite): two jars, one of the named colour and one of another, and
a lid on the table; put the lid on the named jar. The lid's skirt fits over the jar's neck (4 mm
clearance), so a lid that is on is held in place. Success: the lid sits on the named jar and the
gripper is open. 8 keyposes: pick (4) + place (4)."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    PALETTE20_NAMES,
    TABLE_TOP_Z,
    ColourTask,
    distractor_colours,
    palette_rgba,
    pick_keyposes,
    place_keyposes,
    sample_positions,
    z_quat,
)

N_JARS = 2
JAR_R, JAR_H = 0.035, 0.045  # body radius and half height
NECK_R, NECK_H = 0.022, 0.008  # neck radius and half height
LID_R, LID_T = 0.031, 0.005  # lid radius and half thickness of its top
SKIRT_IN, SKIRT_H = 0.026, 0.007  # inner radius and half height of the skirt (it stops short of the shoulder)
SIDES = 8
SEATED = 2 * JAR_H + 2 * NECK_H + LID_T  # lid body centre above the table when closed
GRASP_UP = 0.004  # grasp this far above the lid body's centre


def _lid_xml() -> str:
    half = (LID_R - SKIRT_IN) / 2
    tangent = LID_R * np.tan(np.pi / SIDES)
    skirt = "".join(
        f'<geom name="lid_skirt{k}" type="box" pos="{(SKIRT_IN + half) * np.cos(a):.5f} '
        f'{(SKIRT_IN + half) * np.sin(a):.5f} {-LID_T - SKIRT_H}" size="{half:.5f} {tangent:.5f} {SKIRT_H}" '
        f'euler="0 0 {a:.5f}" rgba="0.8 0.8 0.8 1" friction="1 0.005 0.0001" condim="4"/>'
        for k, a in enumerate(np.arange(SIDES) * 2 * np.pi / SIDES)
    )
    top = (f'<geom name="lid_top" type="cylinder" size="{LID_R} {LID_T}" mass="0.02" rgba="0.8 0.8 0.8 1" '
           f'friction="1 0.005 0.0001" condim="4"/>')
    return f'<body name="lid" pos="0 0 -1"><freejoint/>{top}{skirt}</body>'


def _jar_xml(i: int) -> str:
    return (
        f'<body name="jar{i}" pos="0 0 -1">'
        f'<geom name="jar{i}_body" type="cylinder" pos="0 0 {JAR_H}" size="{JAR_R} {JAR_H}" rgba="1 0 0 1"/>'
        f'<geom name="jar{i}_neck" type="cylinder" pos="0 0 {2 * JAR_H + NECK_H}" size="{NECK_R} {NECK_H}" '
        f'rgba="0.9 0.9 0.9 1"/></body>'
    )


class CloseJar(ColourTask):
    name = "close_jar"
    templates = (
        "close the {color} jar", "put the lid on the {color} jar", "pick up the lid and close the {color} jar with it",
        "seal the {color} jar with the lid",
    )
    colour_of = "jar"
    palette = PALETTE20_NAMES

    @classmethod
    def objects_xml(cls) -> str:
        return "".join(_jar_xml(i) for i in range(N_JARS)) + _lid_xml()

    def reset(self, scene, rng, variation):
        named = self.palette[variation]
        self.jar = int(rng.integers(N_JARS))
        other = distractor_colours(rng, named, 1)[0]
        jars = sample_positions(rng, N_JARS, 0.14, region=((0.55, 0.66), (-0.2, 0.2)))
        lid = sample_positions(rng, 1, 0.12, region=((0.4, 0.48), (-0.15, 0.15)), avoid=jars)[0]
        for i, p in enumerate(jars):
            scene.set_fixed_body(f"jar{i}", [p[0], p[1], TABLE_TOP_Z], [0, 0, 0, 1])
            scene.set_geom_rgba(f"jar{i}_body", palette_rgba(named if i == self.jar else other))
        lid_z = TABLE_TOP_Z + 2 * SKIRT_H + LID_T
        scene.set_free_body("lid", [lid[0], lid[1], lid_z], z_quat(rng.uniform(-np.pi, np.pi)))
        return self.variation_args(variation)

    def expert(self, scene):
        lid = scene.body_pose("lid")[0]
        jar = scene.body_pose(f"jar{self.jar}")[0]
        # the lid is an 8-sided prism: any yaw closes across it; keep the gripper at yaw 0
        grasp = lid + [0, 0, GRASP_UP]
        on = np.r_[jar[:2], TABLE_TOP_Z + SEATED + GRASP_UP + 0.003]
        return pick_keyposes(grasp, 0.0, lift=0.15) + place_keyposes(on, 0.0, approach=0.06, retreat=0.08,
                                                                    ignore_collisions=True)

    def success(self, scene) -> bool:
        lid = scene.body_pose("lid")[0]
        jar = scene.body_pose(f"jar{self.jar}")[0]
        seated = abs(lid[2] - (TABLE_TOP_Z + SEATED)) < 0.006
        return bool(np.linalg.norm((lid - jar)[:2]) < 0.006 and seated and scene.finger_opening() > 0.05)
