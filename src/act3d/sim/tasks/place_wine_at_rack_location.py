"""RLBench's place_wine_at_rack_location (PerAct's suite): a wine bottle lies on the table and a
wine rack with three slots (left, middle, right, seen from the robot) stands behind it; put the
bottle in the named slot. Success: the bottle rests in that slot and the gripper is open (RLBench:
the bottle is detected in the slot and nothing is grasped).

Adapted from RLBench, whose bottle stands upright and is carried into a wall-style rack (the Panda at
table height points its hand down reliably, but not level): here the bottle (two capsules, body and
neck) lies on its side across the table in front of the rack, neck to the left or right, is grasped
from above across its body, turned while carried until it lies along the slots, and lowered into the
named slot's cradle. A cradle is two saddles (a crossbar between two posts, 6 mm clearance either
side) under the bottle's body, one either side of the fingers; the bottle fits neck first or last.

Keyposes (8): above the bottle, down, close, lift 12 cm; 10 cm above the slot, down into it and open
(both ignoring collisions), up 10 cm."""

from __future__ import annotations

import numpy as np

from act3d.geometry import quat_to_matrix
from act3d.sim.tasks.base import (
    TABLE_TOP_Z,
    ChoiceTask,
    grasp_yaw,
    pick_keyposes,
    place_keyposes,
    yaw_of,
    z_quat,
)

SLOTS = ("middle", "left", "right")  # RLBench's variation order
SLOT_Y = {"middle": 0.0, "left": 0.1, "right": -0.1}  # slot centres along the rack (rack frame, +y = robot's left)
BODY_R, BODY_L = 0.025, 0.055  # bottle body: capsule radius and half length (metres)
NECK_R, NECK_L = 0.011, 0.03  # neck: capsule radius and half length
PLATE = (0.065, 0.145, 0.005)  # half sizes of the rack's base plate
SADDLE_X = 0.05  # saddles' offset from a slot's centre along the bottle
SADDLE_T = 0.008  # half thickness of a saddle (along the bottle)
BAR_H = 0.005  # half height of a saddle's crossbar
POST_W = 0.005  # half width of a post
REST_Z = 2 * PLATE[2] + 2 * BAR_H + BODY_R  # bottle centre above the table when in a slot
POST_Y = BODY_R + 0.006 + POST_W  # posts' offset from a slot's centre (6 mm clearance each side)


def _bottle_xml() -> str:
    neck_from, neck_to = BODY_L + BODY_R * 0.6, BODY_L + BODY_R * 0.6 + 2 * NECK_L
    grip = 'friction="1 0.005 0.0001" condim="4"'
    return (
        f'<body name="wine_bottle" pos="0 0 -1"><freejoint/>'
        f'<geom name="bottle_body" type="capsule" fromto="{-BODY_L} 0 0 {BODY_L} 0 0" size="{BODY_R}" mass="0.08" '
        f'rgba="0.2 0.45 0.2 1" {grip}/>'
        f'<geom name="bottle_neck" type="capsule" fromto="{neck_from:.4f} 0 0 {neck_to:.4f} 0 0" size="{NECK_R}" '
        f'mass="0.01" rgba="0.2 0.45 0.2 1" {grip}/></body>'
    )


def _rack_xml() -> str:
    wood = 'rgba="0.55 0.35 0.2 1"'
    saddles = []
    for s, y in SLOT_Y.items():
        for end, x in (("front", -SADDLE_X), ("back", SADDLE_X)):
            z_bar = 2 * PLATE[2] + BAR_H
            z_post = 2 * PLATE[2] + BODY_R + BAR_H
            saddles.append(
                f'<geom name="rack_{s}_{end}_bar" type="box" pos="{x} {y} {z_bar}" '
                f'size="{SADDLE_T} {POST_Y} {BAR_H}" {wood}/>'
                + "".join(
                    f'<geom name="rack_{s}_{end}_post{k}" type="box" pos="{x} {y + side * POST_Y:.4f} {z_post}" '
                    f'size="{SADDLE_T} {POST_W} {BODY_R + BAR_H}" {wood}/>'
                    for k, side in enumerate((-1, 1))
                )
            )
    return (
        f'<body name="rack" pos="0 0 -1"><geom name="rack_plate" type="box" pos="0 0 {PLATE[2]}" '
        f'size="{PLATE[0]} {PLATE[1]} {PLATE[2]}" {wood}/>{"".join(saddles)}</body>'
    )


class PlaceWineAtRackLocation(ChoiceTask):
    name = "place_wine_at_rack_location"
    templates = (
        "put the wine bottle in the {location} of the rack", "place the wine on the {location} slot of the rack",
        "lay the bottle in the {location} part of the wine rack", "store the wine in the {location} of the rack",
        "pick up the bottle and rest it in the {location} section of the rack",
    )
    argument = "location"
    choices = SLOTS

    @classmethod
    def objects_xml(cls) -> str:
        return _rack_xml() + _bottle_xml()

    def reset(self, scene, rng, variation):
        self.slot = SLOTS[variation]
        rack = np.array([rng.uniform(0.62, 0.65), rng.uniform(-0.04, 0.04), TABLE_TOP_Z])
        scene.set_fixed_body("rack", rack, z_quat(rng.uniform(-0.25, 0.25)))
        # lying across in front of the rack (4 cm or more from its plate), neck to the left or right
        yaw = np.pi / 2 + rng.uniform(-0.35, 0.35) + np.pi * int(rng.integers(2))
        bottle = [rng.uniform(0.4, 0.44), rng.uniform(-0.08, 0.08), TABLE_TOP_Z + BODY_R]
        scene.set_free_body("wine_bottle", bottle, z_quat(yaw))
        return self.variation_args(variation)

    def _slot(self, scene) -> tuple[np.ndarray, float]:
        """The named slot's centre (3,) with the bottle resting in it, and the rack's yaw."""
        p, q = scene.body_pose("rack")
        centre = p + quat_to_matrix(q) @ [0.0, SLOT_Y[self.slot], REST_Z]
        return centre, yaw_of(q)

    def expert(self, scene):
        bottle, quat = scene.body_pose("wine_bottle")
        bottle_yaw = yaw_of(quat)
        g = grasp_yaw(bottle_yaw + np.pi / 2, symmetry=np.pi)  # fingers close across the body
        slot, rack_yaw = self._slot(scene)
        # carried, the bottle turns with the gripper; it fits a slot neck first or last, so the fingers
        # close across the slot at the yaw nearest zero
        place_yaw = grasp_yaw(rack_yaw + np.pi / 2, symmetry=np.pi)
        down = slot + [0, 0, 0.004]
        return pick_keyposes(bottle, g, lift=0.12) + place_keyposes(down, place_yaw, approach=0.1, retreat=0.1,
                                                                    ignore_collisions=True)

    def success(self, scene) -> bool:
        bottle = scene.body_pose("wine_bottle")[0]
        slot, rack_yaw = self._slot(scene)
        local = quat_to_matrix(z_quat(rack_yaw)).T @ (bottle - slot)
        in_slot = abs(local[0]) < 0.03 and abs(local[1]) < 0.015 and abs(local[2]) < 0.01
        return bool(in_slot and scene.finger_opening() > BODY_R * 2 + 0.01)
