"""RLBench's insert_onto_square_peg (PerAct's suite): three square spokes stand in a row on a base,
one of the named colour and two of other colours; pick up the square ring by one side and lower it
over the named spoke. The ring is turned while carried so that its hole lines up with the spoke
(18 mm clearance, room for the inner finger). 8 keyposes: pick (4) + place (4)."""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    PALETTE20_NAMES,
    TABLE_TOP_Z,
    WORKSPACE,
    ColourTask,
    distractor_colours,
    fold_angle,
    keypose,
    palette_rgba,
    rot_z,
    sample_positions,
    top_down_quat,
    yaw_of,
    z_quat,
)
from act3d.sim.tasks.put_nut_on_peg import PEG_R, T, nut_xml

N_SPOKES = 3
SPACING = 0.1  # metres between spokes along the base
BASE = (0.04, 0.16, 0.008)  # half sizes of the spokes' base
PEG_H = 0.0175  # half height of a spoke: its top stays below the hand when the ring is down
OUTER, HOLE = 0.045, 0.03  # the ring's outer and hole half widths: the inner finger fits beside the spoke
WALL_MID = (OUTER + HOLE) / 2  # ring centre to the middle of one of its sides


class InsertOntoSquarePeg(ColourTask):
    name = "insert_onto_square_peg"
    templates = (
        "put the ring on the {color} spoke", "slide the ring onto the {color} spoke",
        "place the square ring onto the {color} peg",
    )
    colour_of = "spoke"
    palette = PALETTE20_NAMES

    @classmethod
    def objects_xml(cls) -> str:
        spokes = "".join(
            f'<body name="spoke{i}" pos="0 {(i - 1) * SPACING} {2 * BASE[2] + PEG_H}"><geom name="spoke{i}_geom" '
            f'type="box" size="{PEG_R} {PEG_R} {PEG_H}" rgba="1 0 0 1"/></body>'
            for i in range(N_SPOKES)
        )
        base = (
            f'<body name="spokes" pos="0 0 -1"><geom name="spokes_base" type="box" pos="0 0 {BASE[2]}" '
            f'size="{BASE[0]} {BASE[1]} {BASE[2]}" rgba="0.45 0.35 0.25 1"/>{spokes}</body>'
        )
        return base + nut_xml("ring", round_=False, handle=False, outer=OUTER, hole=HOLE)

    def reset(self, scene, rng, variation):
        named = self.palette[variation]
        self.spoke = int(rng.integers(N_SPOKES))
        others = iter(distractor_colours(rng, named, N_SPOKES - 1))
        for i in range(N_SPOKES):
            scene.set_geom_rgba(f"spoke{i}_geom", palette_rgba(named if i == self.spoke else next(others)))
        base = np.array([rng.uniform(0.6, 0.66), rng.uniform(-0.06, 0.06), TABLE_TOP_Z])
        scene.set_fixed_body("spokes", base, z_quat(rng.uniform(-0.3, 0.3)))
        ring = sample_positions(rng, 1, 0.0, region=((0.4, 0.48), WORKSPACE[1]))[0]
        scene.set_free_body("ring", [ring[0], ring[1], TABLE_TOP_Z + T], z_quat(rng.uniform(-np.pi, np.pi)))
        return self.variation_args(variation)

    def _spoke(self, scene) -> tuple[np.ndarray, float]:
        """The named spoke's centre (3,) and the base's yaw."""
        return scene.body_pose(f"spoke{self.spoke}")[0], yaw_of(scene.body_pose("spokes")[1])

    def expert(self, scene):
        ring, quat = scene.body_pose("ring")
        ring_yaw = yaw_of(quat)
        # grasp the side whose outward direction is nearest +-y: the fingers then close across it at a
        # gripper yaw within 45 degrees of zero
        side = ring_yaw + np.pi / 2 * int(np.argmax([abs(np.sin(ring_yaw + np.pi / 2 * k)) for k in range(4)]))
        g = fold_angle(side - np.pi / 2, np.pi)
        grasp = np.r_[ring[:2] + WALL_MID * np.array([np.cos(side), np.sin(side)]), TABLE_TOP_Z + 0.016]
        spoke, spoke_yaw = self._spoke(scene)
        # carried, the ring turns with the gripper: a turn by d lines its hole up with the spoke when
        # ring_yaw + d = spoke_yaw (mod 90 degrees); take the smallest such turn
        d = fold_angle(spoke_yaw - ring_yaw, np.pi / 2)
        offset = (rot_z(d) @ (grasp - ring))[:2]
        # lowered to 6 mm above its grasp height over the base: the fingertips stay clear of the base
        over = np.r_[spoke[:2] + offset, grasp[2] + 2 * BASE[2] + 0.006]
        q, q_place = top_down_quat(g), top_down_quat(g + d)
        clear = 2 * PEG_H + 0.03
        return [
            keypose(grasp + [0, 0, 0.1], q, True),
            keypose(grasp, q, True),
            keypose(grasp, q, False),
            keypose(grasp + [0, 0, 0.1], q, False),
            keypose(over + [0, 0, clear], q_place, False),
            keypose(over, q_place, False, ignore_collisions=True),
            keypose(over, q_place, True, ignore_collisions=True),
            keypose(over + [0, 0, clear], q_place, True),
        ]

    def success(self, scene) -> bool:
        ring = scene.body_pose("ring")[0]
        spoke, _ = self._spoke(scene)
        return bool(np.linalg.norm((ring - spoke)[:2]) < HOLE - PEG_R and ring[2] < spoke[2])
