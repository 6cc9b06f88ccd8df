"""RLBench's stack_blocks (PerAct's suite): four blocks of the named colour and four distractors (two
each of two other colours) lie around a target square; stack N of the named colour's blocks on the
square. 60 variations, as in RLBench: variation ``v`` is colour ``PALETTE20_NAMES[v // 3]`` and
N = ``2 + v % 3`` (2, 3 or 4). Success: N blocks of the named colour stand on the square (within its
2 cm of alignment) and the gripper is open.

The expert moves the named colour's blocks nearest the square first (an order a policy can see;
the four are identical), aligning each with the square. 6 keyposes per block (12, 18 or 24: a stack of 4
fits the evaluation's 25-keypose budget): above it, down, close, lift, down onto the stack, open.
(act3d8's stacking task, on a named block, is :mod:`act3d.sim.tasks.stack_blocks_on_block`.)
"""

from __future__ import annotations

from itertools import permutations

import numpy as np

from act3d.sim.tasks.base import (
    PALETTE20_NAMES,
    TABLE_TOP_Z,
    Task,
    box_body,
    distractor_colours,
    grasp_yaw,
    palette_rgba,
    pick_keyposes,
    place_keyposes,
    sample_positions,
    yaw_of,
    z_quat,
)

HALF = 0.02  # block half size, metres
N_NAMED, N_DISTRACTORS = 4, 4
COUNTS = (2, 3, 4)
SQUARE_HALF = 0.035  # target square half size
ALIGNED = 0.02  # a stacked block's centre within this of the square's (metres, in the table plane)
REGION = ((0.38, 0.68), (-0.26, 0.26))
SPACING = 0.085  # minimum distance between blocks and the square at reset


class StackBlocks(Task):
    name = "stack_blocks"
    templates = (
        "stack {n} {color} blocks", "put {n} of the {color} cubes on top of each other",
        "build a tower of {n} {color} blocks on the square", "pick up {n} {color} blocks and stack them",
    )
    variations = tuple(f"{n} {c}" for c in PALETTE20_NAMES for n in COUNTS)
    expert_version = 3  # the name held act3d8's task (now stack_blocks_on_block) up to expert version 2

    @classmethod
    def variation_args(cls, variation: int) -> dict:
        return {"color": PALETTE20_NAMES[variation // len(COUNTS)], "n": COUNTS[variation % len(COUNTS)]}

    @classmethod
    def objects_xml(cls) -> str:
        square = (f'<body name="square" pos="0 0 -1"><geom name="square_geom" type="box" '
                  f'size="{SQUARE_HALF} {SQUARE_HALF} 0.001" contype="0" conaffinity="0" rgba="0.1 0.6 0.2 1"/></body>')
        return square + "".join(box_body(f"block{i}", HALF) for i in range(N_NAMED + N_DISTRACTORS))

    def reset(self, scene, rng, variation):
        args = self.variation_args(variation)
        self.n = args["n"]
        others = distractor_colours(rng, args["color"], 2)
        colours = [args["color"]] * N_NAMED + [others[i // 2] for i in range(N_DISTRACTORS)]
        square, *blocks = sample_positions(rng, 1 + N_NAMED + N_DISTRACTORS, SPACING, region=REGION)
        scene.set_fixed_body("square", [square[0], square[1], TABLE_TOP_Z + 0.001], z_quat(rng.uniform(-np.pi, np.pi)))
        for i, (p, c) in enumerate(zip(blocks, colours, strict=True)):
            scene.set_free_body(f"block{i}", [p[0], p[1], self.on_table(HALF)], z_quat(rng.uniform(-np.pi, np.pi)))
            scene.set_geom_rgba(f"block{i}_geom", palette_rgba(c))
        return args

    def expert(self, scene):
        return self._moves(scene, self._expert_order(scene))

    def equivalent_experts(self, scene):
        """The same moves with every other choice and order of n of the named colour's blocks."""
        own = tuple(self._expert_order(scene))
        return [self._moves(scene, list(order)) for order in permutations(range(N_NAMED), self.n) if order != own]

    def _expert_order(self, scene) -> list[int]:
        """Body indices of the named blocks the expert moves, in order: nearest the square first."""
        square = scene.body_pose("square")[0]
        by_distance = sorted(range(N_NAMED),
                             key=lambda i: float(np.linalg.norm((scene.body_pose(f"block{i}")[0] - square)[:2])))
        return by_distance[: self.n]

    def _moves(self, scene, order: list[int]) -> list:
        """Keyposes moving the named blocks ``order`` (body indices) onto the square, in that order."""
        square, square_quat = scene.body_pose("square")
        place_yaw = grasp_yaw(yaw_of(square_quat))
        out = []
        for level, i in enumerate(order):
            pos, quat = scene.body_pose(f"block{i}")
            out += pick_keyposes(pos, grasp_yaw(yaw_of(quat)), lift=0.12 + 2 * HALF * level)
            target = np.r_[square[:2], TABLE_TOP_Z + HALF + 2 * HALF * level + 0.004]
            # no approach above the stack, and no retreat until the next pick: 6 keyposes per block keep
            # a stack of 4 (24) within the evaluation's 25-keypose budget
            out += place_keyposes(target, place_yaw)[1:3]
        return out

    def success(self, scene) -> bool:
        square = scene.body_pose("square")[0]
        on = sum(np.linalg.norm((scene.body_pose(f"block{i}")[0] - square)[:2]) < ALIGNED for i in range(N_NAMED))
        return bool(on >= self.n and scene.finger_opening() > 0.05)
