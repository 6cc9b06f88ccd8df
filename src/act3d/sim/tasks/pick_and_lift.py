"""Pick up the block of a named colour (placed at a random yaw, among distractors) and lift it.
4 keyposes; the grasp yaw follows the block's yaw."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    COLORS,
    ColourTask,
    box_body,
    grasp_yaw,
    named_and_distractor_colors,
    pick_keyposes,
    sample_positions,
    yaw_of,
    z_quat,
)

N_BLOCKS = 3
HALF = 0.02
LIFT = 0.15


class PickAndLift(ColourTask):
    name = "pick_and_lift"
    templates = (
        "pick up the {color} block and lift it", "lift the {color} cube", "grasp the {color} block and raise it",
    )
    colour_of = "block"

    @classmethod
    def objects_xml(cls) -> str:
        return "".join(box_body(f"block{i}", HALF) for i in range(N_BLOCKS))

    def reset(self, scene, rng, variation):
        colors = named_and_distractor_colors(rng, variation, N_BLOCKS)
        for i, (c, p) in enumerate(zip(colors, sample_positions(rng, N_BLOCKS, 0.1), strict=True)):
            scene.set_free_body(f"block{i}", [p[0], p[1], self.on_table(HALF)], z_quat(rng.uniform(-np.pi, np.pi)))
            scene.set_geom_rgba(f"block{i}_geom", COLORS[c])
        return self.variation_args(variation)

    def expert(self, scene):
        pos, quat = scene.body_pose("block0")
        return pick_keyposes(pos, grasp_yaw(yaw_of(quat)), lift=LIFT)

    def success(self, scene) -> bool:
        return bool(scene.body_pose("block0")[0][2] > self.on_table(HALF) + 0.1)
