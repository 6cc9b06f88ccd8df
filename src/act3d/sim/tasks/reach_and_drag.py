"""RLBench's reach_and_drag (PerAct's suite): a stick lies on the table; grasp it by one end and
use its other end to drag the cube onto the target, whose colour the variation names (one target,
as in RLBench). The stick is held crosswise behind the cube (on its side away from the target) and
pulled towards the target. 7 keyposes."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    PALETTE20_NAMES,
    TABLE_TOP_Z,
    ColourTask,
    box_body,
    fold_angle,
    keypose,
    palette_rgba,
    pick_keyposes,
    top_down_quat,
    yaw_of,
    z_quat,
)

HALF = 0.02  # the cube's half size
STICK = (0.12, 0.008, 0.012)  # the stick's half sizes (length along its x)
GRASP_IN = 0.03  # grasp this far in from the stick's end
CONTACT = 0.14  # along the stick from the grasp to where it touches the cube
GAP = 0.01  # between cube and stick when the stick is lowered behind it
TARGET = 0.04  # half size of the target square


class ReachAndDrag(ColourTask):
    name = "reach_and_drag"
    templates = (
        "use the stick to drag the cube onto the {color} target",
        "pick up the stick and pull the cube onto the {color} target with it",
        "drag the block towards the {color} square with the stick",
        "grasping the stick by one end, move the cube onto the {color} target with its other end",
    )
    colour_of = "target"
    palette = PALETTE20_NAMES

    @classmethod
    def objects_xml(cls) -> str:
        target = (f'<body name="target" pos="0 0 -1"><geom name="target_geom" type="box" '
                  f'size="{TARGET} {TARGET} 0.001" contype="0" conaffinity="0" rgba="1 0 0 1"/></body>')
        return (box_body("cube", HALF, rgba=(0.6, 0.6, 0.65, 1), mass=0.05)
                + box_body("stick", STICK, rgba=(0.55, 0.35, 0.15, 1), mass=0.03) + target)

    def reset(self, scene, rng, variation):
        cube = np.array([rng.uniform(0.58, 0.64), rng.uniform(-0.1, 0.1)])
        away = rng.uniform(-0.6, 0.6)  # direction from the target to the cube
        target = cube - rng.uniform(0.1, 0.14) * np.array([np.cos(away), np.sin(away)])
        scene.set_free_body("cube", [cube[0], cube[1], self.on_table(HALF)], z_quat(rng.uniform(-np.pi, np.pi)))
        scene.set_fixed_body("target", [target[0], target[1], TABLE_TOP_Z + 0.001], z_quat(away))
        scene.set_geom_rgba("target_geom", palette_rgba(self.palette[variation]))
        side = rng.choice([-1.0, 1.0])
        stick = [rng.uniform(0.38, 0.44), side * rng.uniform(0.15, 0.22), self.on_table(STICK[2])]
        scene.set_free_body("stick", stick, z_quat(rng.uniform(-np.pi, np.pi)))
        return self.variation_args(variation)

    def expert(self, scene):
        c, q = scene.body_pose("stick")
        stick_yaw = yaw_of(q)
        u = np.array([np.cos(stick_yaw), np.sin(stick_yaw), 0.0])
        s = 1.0 if u[0] >= 0 else -1.0  # grasp the end nearer the robot (smaller x)
        grasp = np.r_[(c - s * (STICK[0] - GRASP_IN) * u)[:2], TABLE_TOP_Z + 2 * STICK[2] - 0.004]
        along = s * u  # from the grasp to the stick's far end
        g0 = fold_angle(stick_yaw, np.pi)  # fingers close across the stick
        cube = scene.body_pose("cube")[0]
        target = scene.body_pose("target")[0]
        away = (cube - target)[:2] / np.linalg.norm((cube - target)[:2])
        behind = cube[:2] + away * (HALF + STICK[1] + GAP)
        # hold the stick across the pull, on the side that turns the wrist least
        options = []
        for sign in (1.0, -1.0):
            a = sign * np.array([-away[1], away[0]])
            turn = fold_angle(np.arctan2(a[1], a[0]) - np.arctan2(along[1], along[0]), 2 * np.pi)
            options.append((abs(g0 + turn), g0 + turn, a))
        _, yaw, a = min(options, key=lambda o: o[0])
        start = np.r_[behind - CONTACT * a, grasp[2] + 0.004]  # the stick just clear of the table
        end = start - np.r_[away * (np.linalg.norm((cube - target)[:2]) + GAP), 0.0]
        q1 = top_down_quat(yaw)
        return [
            *pick_keyposes(grasp, g0, approach=0.1, lift=0.1),
            keypose(start + [0, 0, 0.06], q1, False),
            keypose(start, q1, False),
            keypose(end, q1, False, ignore_collisions=True),
        ]

    def success(self, scene) -> bool:
        cube = scene.body_pose("cube")[0]
        target = scene.body_pose("target")[0]
        return bool(np.linalg.norm((cube - target)[:2]) < TARGET - 0.01)
