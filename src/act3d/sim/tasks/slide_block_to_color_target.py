"""RLBench's slide_block_to_color_target (PerAct's suite): four targets, coloured green, blue, pink
and yellow, lie on the four sides of a block (their order around it and the whole arrangement's
rotation random per episode); push the block onto the named one with the closed gripper. The push
itself is :class:`~act3d.sim.tasks.slide_block_to_target.SlideBlockToTarget`'s version 1 (straight to the
point above the one behind the block; the version peract18's demos, expert rates and checkpoint were
measured with). 4 keyposes."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import TABLE_TOP_Z, z_quat
from act3d.sim.tasks.slide_block_to_target import HALF, SlideBlockToTarget

#: RLBench's four target colours (RGBA).
TARGET_COLOURS = {
    "green": (0.0, 0.6, 0.0, 1.0), "blue": (0.0, 0.1, 0.9, 1.0), "pink": (1.0, 0.45, 0.7, 1.0),
    "yellow": (0.95, 0.9, 0.0, 1.0),
}
BLOCK_REGION = ((0.5, 0.58), (-0.1, 0.1))
DISTANCE = (0.11, 0.14)  # block centre to target centre, metres


class SlideBlockToColorTarget(SlideBlockToTarget):
    name = "slide_block_to_color_target"
    templates = (
        "slide the block to the {color} target", "push the block until it sits on the {color} target",
        "slide the block onto the {color} square", "push the cube over the {color} area",
    )
    palette = tuple(TARGET_COLOURS)
    n_targets = 4
    above_target_first = False
    expert_version = 1

    def reset(self, scene, rng, variation):
        named = self.palette[variation]
        colours = [named] + [str(c) for c in rng.permutation([c for c in self.palette if c != named])]
        block = np.array([rng.uniform(*BLOCK_REGION[0]), rng.uniform(*BLOCK_REGION[1])])
        angles = rng.uniform(-np.pi, np.pi) + np.pi / 2 * rng.permutation(4)
        for i, (c, a) in enumerate(zip(colours, angles, strict=True)):
            p = block + rng.uniform(*DISTANCE) * np.array([np.cos(a), np.sin(a)])
            scene.set_fixed_body(f"target{i}", [p[0], p[1], TABLE_TOP_Z + 0.001], z_quat(a))
            scene.set_geom_rgba(f"target{i}_geom", TARGET_COLOURS[c])
        scene.set_free_body("block", [block[0], block[1], self.on_table(HALF)], z_quat(angles[0]))
        return self.variation_args(variation)
