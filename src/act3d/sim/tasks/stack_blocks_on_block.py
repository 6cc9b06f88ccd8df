"""act3d8's stacking task: stack N blocks (variation: N = 2 or 3) on the block of a named colour.
(Called ``stack_blocks`` until RLBench's definition took that name for the peract18 suite; demos and
results recorded before then under ``stack_blocks`` are of this task.) Blocks lie at random yaw;
each placed block is aligned with the base; the expert moves the blocks nearest the base first.
8 keyposes per moved block."""

from __future__ import annotations

from itertools import permutations

import numpy as np

from act3d.sim.tasks.base import (
    COLOR_NAMES,
    COLORS,
    Task,
    box_body,
    grasp_yaw,
    pick_keyposes,
    place_keyposes,
    sample_positions,
    yaw_of,
    z_quat,
)

HALF = 0.02
N_BLOCKS = 4
COUNTS = (2, 3)


class StackBlocksOnBlock(Task):
    name = "stack_blocks_on_block"
    templates = (
        "stack {n} blocks on the {color} block", "build a tower of {n} blocks on the {color} cube",
        "put blocks on the {color} block until the stack is {n} high",
    )
    variations = tuple(f"stack of {n}" for n in COUNTS)
    # versions 3, 4, 5 and 6 were tried in whole-benchmark runs and reverted (docs/results/whole-benchmark.md)
    expert_version = 2  # next: 7

    @classmethod
    def variation_args(cls, variation: int) -> dict:
        return {"n": COUNTS[variation], "color": "red"}

    @classmethod
    def objects_xml(cls) -> str:
        return "".join(box_body(f"block{i}", HALF) for i in range(N_BLOCKS))

    def reset(self, scene, rng, variation):
        self.n = COUNTS[variation]
        colors = list(rng.choice(COLOR_NAMES, N_BLOCKS, replace=False))
        for i, p in enumerate(sample_positions(rng, N_BLOCKS, 0.1)):
            scene.set_free_body(f"block{i}", [p[0], p[1], self.on_table(HALF)], z_quat(rng.uniform(-np.pi, np.pi)))
            scene.set_geom_rgba(f"block{i}_geom", COLORS[colors[i]])
        return {"n": self.n, "color": colors[0]}

    def expert(self, scene):
        return self._moves(scene, self._expert_order(scene))

    def equivalent_experts(self, scene):
        """The same moves with every other choice and order of the n - 1 blocks (any non-base block stacks)."""
        own = tuple(self._expert_order(scene))
        return [self._moves(scene, list(order)) for order in permutations(range(1, N_BLOCKS), self.n - 1)
                if order != own]

    def _expert_order(self, scene) -> list[int]:
        """Body indices of the blocks the expert moves, in order: nearest the base first, an order the policy
        can see (an index order would be a random choice among identical-looking candidates)."""
        base = scene.body_pose("block0")[0]
        by_distance = sorted(range(1, N_BLOCKS),
                             key=lambda i: float(np.linalg.norm((scene.body_pose(f"block{i}")[0] - base)[:2])))
        return by_distance[: self.n - 1]

    def _moves(self, scene, order: list[int]) -> list:
        """Pick and place keyposes moving the blocks ``order`` (body indices) onto the base, in that order; the
        lift, the approach above the base and the retreat rise one block height per block already stacked."""
        base, base_quat = scene.body_pose("block0")
        place_yaw = grasp_yaw(yaw_of(base_quat))
        out = []
        for k, i in enumerate(order, start=1):
            pos, quat = scene.body_pose(f"block{i}")
            out += pick_keyposes(pos, grasp_yaw(yaw_of(quat)), lift=0.12 + 2 * HALF * k)
            target = base + [0, 0, 2 * HALF * k + 0.004]
            out += place_keyposes(target, place_yaw, approach=0.06, retreat=0.06)
        return out

    def success(self, scene) -> bool:
        base = scene.body_pose("block0")[0]
        stacked = 0
        for k in range(1, N_BLOCKS):
            p = scene.body_pose(f"block{k}")[0]
            level = (p[2] - base[2]) / (2 * HALF)
            if np.linalg.norm((p - base)[:2]) < 0.02 and abs(level - round(level)) < 0.2 and round(level) >= 1:
                stacked += 1
        return stacked >= self.n - 1 and scene.finger_opening() > 0.05
