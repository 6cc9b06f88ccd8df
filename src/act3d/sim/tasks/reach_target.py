"""Reach the target of a named colour (two distractor targets). 1 keypose."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    COLORS,
    TABLE_TOP_Z,
    ColourTask,
    keypose,
    named_and_distractor_colors,
    sample_positions,
    top_down_quat,
)

N_TARGETS = 3
RADIUS = 0.025


class ReachTarget(ColourTask):
    name = "reach_target"
    templates = ("reach the {color} target", "touch the {color} ball with the gripper", "go to the {color} sphere")
    colour_of = "target"

    @classmethod
    def objects_xml(cls) -> str:
        return "".join(
            f'<body name="target{i}" pos="0 0 -1"><geom name="target{i}_geom" type="sphere" size="{RADIUS}" '
            f'contype="0" conaffinity="0" group="1" rgba="1 0 0 1"/></body>'
            for i in range(N_TARGETS)
        )

    def reset(self, scene, rng, variation):
        colors = named_and_distractor_colors(rng, variation, N_TARGETS)
        xy = sample_positions(rng, N_TARGETS, 0.1)
        for i, (c, p) in enumerate(zip(colors, xy, strict=True)):
            scene.set_fixed_body(f"target{i}", [p[0], p[1], TABLE_TOP_Z + rng.uniform(0.05, 0.3)], [0, 0, 0, 1])
            scene.set_geom_rgba(f"target{i}_geom", COLORS[c])
        return self.variation_args(variation)

    def _target(self, scene) -> np.ndarray:
        return scene.body_pose("target0")[0]

    def expert(self, scene):
        return [keypose(self._target(scene), top_down_quat(0.0), True)]

    def success(self, scene) -> bool:
        return bool(np.linalg.norm(scene.ee_pose()[0] - self._target(scene)) < 0.03)
