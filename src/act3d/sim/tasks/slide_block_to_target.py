"""Slide the block onto the target of a named colour by pushing it with the closed gripper.
5 keyposes; the push direction (and gripper yaw) changes per episode.

Expert version 3 first moves above the named target, keeping the home orientation, then above the point
behind the block, where it turns to the push yaw. Version 1 went straight to the point above the one behind
the block: that point lies on the far side of the block from the named square, 13 cm above the table, so a
policy had to ground the colour and the push direction in one prediction; it missed it in most held-out demos
and pushed toward the other target in 27 of 44 failed episodes (docs/results/whole-benchmark.md, "keypose focus").
From above the target, the point behind lies on the line from the gripper through the block. Version 2 did
the same but already turned to the push yaw above the target; the policy got that yaw wrong in 17 episodes
(docs/results/whole-benchmark.md, "target-first experts"), so version 3 leaves the first keypose nothing to get
wrong but its position."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from act3d.sim.tasks.base import (
    COLOR_NAMES,
    COLORS,
    TABLE_TOP_Z,
    ColourTask,
    box_body,
    fold_angle,
    keypose,
    top_down_quat,
    z_quat,
)

HALF = 0.025
N_TARGETS = 2
FINGER = 0.012  # half thickness of the closed fingers


class SlideBlockToTarget(ColourTask):
    name = "slide_block_to_target"
    templates = (
        "slide the block to the {color} target", "push the cube onto the {color} square",
        "slide the block onto the {color} area",
    )
    colour_of = "target"
    expert_version = 3
    #: target squares in the scene; ``target0`` is always the named one
    n_targets = N_TARGETS
    #: whether the push starts with a keypose above the named target (version 3; subclasses may keep the
    #: version-1 push of four keyposes)
    above_target_first: ClassVar[bool] = True

    @classmethod
    def objects_xml(cls) -> str:
        targets = "".join(
            f'<body name="target{i}" pos="0 0 -1"><geom name="target{i}_geom" type="box" size="0.04 0.04 0.001" '
            f'contype="0" conaffinity="0" rgba="1 0 0 1"/></body>'
            for i in range(cls.n_targets)
        )
        return box_body("block", HALF, rgba=(0.7, 0.7, 0.7, 1), mass=0.1) + targets

    def reset(self, scene, rng, variation):
        others = [c for c in COLOR_NAMES if c != COLOR_NAMES[variation]]
        colors = [COLOR_NAMES[variation], rng.choice(others)]
        block = np.array([rng.uniform(0.45, 0.6), rng.uniform(-0.12, 0.12)])
        angles = rng.uniform(-np.pi, np.pi) + np.array([0.0, rng.uniform(2 * np.pi / 3, 4 * np.pi / 3)])
        for i, (c, a) in enumerate(zip(colors, angles, strict=True)):
            p = block + rng.uniform(0.12, 0.18) * np.array([np.cos(a), np.sin(a)])
            scene.set_fixed_body(f"target{i}", [p[0], p[1], TABLE_TOP_Z + 0.001], z_quat(a))
            scene.set_geom_rgba(f"target{i}_geom", COLORS[c])
        scene.set_free_body("block", [block[0], block[1], self.on_table(HALF)], z_quat(angles[0]))
        return self.variation_args(variation)

    def expert(self, scene):
        return self._push(scene, "target0")

    def distractor_experts(self, scene):
        """The push toward each other target: the point behind the block lies opposite the target."""
        return [self._push(scene, f"target{i}") for i in range(1, self.n_targets)]

    def _push(self, scene, target_body: str):
        """Keyposes pushing the block onto ``target_body``: home, above the target (home orientation; only
        with :attr:`above_target_first`), above the point behind the block, that point, the push's end (push
        yaw)."""
        home, home_quat = scene.ee_pose()
        block = scene.body_pose("block")[0]
        target = scene.body_pose(target_body)[0]
        d = (target - block)[:2]
        d /= np.linalg.norm(d)
        yaw = fold_angle(float(np.arctan2(d[1], d[0])), np.pi)  # fingers side by side across the push
        q = top_down_quat(yaw)
        z = TABLE_TOP_Z + 0.03
        lift = [0, 0, 0.1]
        behind = np.r_[block[:2] - d * (HALF + FINGER + 0.03), z]
        end = np.r_[target[:2] - d * (HALF + FINGER), z]
        above_target = [keypose(np.r_[target[:2], z] + lift, home_quat, False)] if self.above_target_first else []
        return [
            keypose(home, home_quat, False),
            *above_target,
            keypose(behind + lift, q, False),
            keypose(behind, q, False),
            keypose(end, q, False, ignore_collisions=True),
        ]

    def success(self, scene) -> bool:
        block = scene.body_pose("block")[0]
        target = scene.body_pose("target0")[0]
        return bool(np.linalg.norm((block - target)[:2]) < 0.03)
