"""RLBench's put_money_in_safe (PerAct's suite): a safe with three shelves (bottom, middle, top)
stands on the table with its door swung open; a stack of banknotes lies on the table in front of
it. Put the money on the named shelf. Success: the money rests on that shelf, inside the safe, and
the gripper is open (RLBench: the money is in the shelf's detector and nothing is grasped).

As in RLBench's demo, the stack is grasped with the hand pitched (here ``PITCH`` below horizontal,
the fingers closing across its width), so it stays level in the hand; the hand then turns to the
safe's yaw and slides it into the shelf from the front, keeping that pitch (the Panda cannot point
its hand level this low).

Adapted from RLBench: the safe faces the robot (yaw within +-0.25 rad instead of RLBench's quarter
turn), and the money's long side is turned outwards by 0.45-0.9 rad from straight ahead (RLBench: any
yaw in a quarter turn): the pitched hand cannot point straight forward this low. The door is a static
panel swung open on its hinge; the bottom shelf stands 9 cm above the table (the pitched hand cannot
reach straight ahead lower), the shelves are 11 cm apart (room for the pitched hand above the money)
and the safe is low enough for the forearm to pass over its roof. 8 keyposes: pick (4), in
front of the shelf, in (ignore_collisions), open (ignore_collisions), back out.
"""

from __future__ import annotations

import numpy as np

from act3d.geometry import quat_to_matrix
from act3d.sim.tasks.base import TABLE_TOP_Z, ChoiceTask, keypose, pitched_quat, yaw_of, z_quat

SHELVES = ("bottom", "middle", "top")
SHELF_TOP = (0.09, 0.2, 0.31)  # shelf surfaces above the table, metres
ROOF = 0.42  # underside of the safe's roof above the table
DEPTH, WIDTH = 0.2, 0.14  # the safe's outer depth and half width; its front is at x = 0 in its frame
WALL = 0.01  # wall and shelf thickness
DOOR_OPEN = 2.6  # radians the door has swung out about its hinge (the safe's front right corner)
MONEY = (0.06, 0.03, 0.015)  # half sizes of the stack of notes: long side, width, thickness
PITCH = 0.7  # radians below horizontal of the hand's approach
GRASP_BACK = 0.045  # the grasp is this far from the money's centre towards its near end (the palm clears it)
INSIDE = 0.075  # the money's centre this far behind the safe's front edge when placed
LIFT = 0.012  # the money is carried in and let go this high above the shelf (its far end droops a little)
IN_FRONT = 0.12  # the hand's path into the shelf starts this far in front of where it lets go


class PutMoneyInSafe(ChoiceTask):
    name = "put_money_in_safe"
    templates = (
        "put the money away in the safe on the {shelf} shelf",
        "leave the money on the {shelf} shelf of the safe",
        "place the stack of banknotes on the {shelf} shelf of the safe",
    )
    argument = "shelf"
    choices = SHELVES
    noun = "shelf"

    @classmethod
    def objects_xml(cls) -> str:
        grey, dark = 'rgba="0.35 0.37 0.4 1"', 'rgba="0.25 0.27 0.3 1"'
        d, h = DEPTH / 2, (ROOF + WALL) / 2
        shelves = "".join(
            f'<body name="shelf{i}" pos="{d} 0 {z - WALL / 2}"><geom name="shelf{i}_board" type="box" '
            f'size="{d - WALL} {WIDTH - WALL} {WALL / 2 if i else z / 2}" pos="0 0 {0 if i else (WALL - z) / 2}" '
            f'{dark}/></body>'
            for i, z in enumerate(SHELF_TOP)
        )
        walls = (
            f'<geom name="safe_back" type="box" pos="{DEPTH - WALL / 2} 0 {h}" size="{WALL / 2} {WIDTH} {h}" {grey}/>'
            f'<geom name="safe_left" type="box" pos="{d} {WIDTH - WALL / 2} {h}" size="{d} {WALL / 2} {h}" {grey}/>'
            f'<geom name="safe_right" type="box" pos="{d} {-WIDTH + WALL / 2} {h}" size="{d} {WALL / 2} {h}" {grey}/>'
            f'<geom name="safe_roof" type="box" pos="{d} 0 {ROOF + WALL / 2}" size="{d} {WIDTH} {WALL / 2}" {grey}/>'
        )
        door = (
            f'<body name="safe_door" pos="0 {-WIDTH} 0" euler="0 0 {DOOR_OPEN}">'
            f'<geom name="safe_door_panel" type="box" pos="{-WALL / 2} {WIDTH} {h}" size="{WALL / 2} {WIDTH} {h}" '
            f'{grey}/><geom name="safe_door_dial" type="cylinder" pos="{-WALL - 0.005} {1.4 * WIDTH} {h}" '
            f'euler="0 1.5708 0" size="0.025 0.005" rgba="0.7 0.7 0.72 1"/></body>'
        )
        safe = f'<body name="safe" pos="0 0 -1">{walls}{shelves}{door}</body>'
        mx, my, mz = MONEY
        money = (
            f'<body name="money" pos="0 0 -1"><freejoint/><geom name="money_geom" type="box" size="{mx} {my} {mz}" '
            f'mass="0.02" rgba="0.45 0.65 0.4 1" friction="1 0.005 0.0001" condim="4"/>'
            f'<geom name="money_band" type="box" size="0.008 {my + 0.001} {mz + 0.001}" rgba="0.9 0.85 0.6 1" '
            f'contype="0" conaffinity="0" mass="0.001"/></body>'
        )
        return safe + money

    def reset(self, scene, rng, variation):
        self.shelf = variation
        safe_yaw = rng.uniform(-0.25, 0.25)
        scene.set_fixed_body("safe", [rng.uniform(0.62, 0.66), rng.uniform(-0.06, 0.06), TABLE_TOP_Z],
                             z_quat(safe_yaw))
        money = [rng.uniform(0.46, 0.52), rng.uniform(-0.15, 0.15), TABLE_TOP_Z + MONEY[2]]
        # its long side turned outwards, away from straight ahead: the Panda cannot point its pitched hand
        # straight forward this low
        scene.set_free_body("money", money, z_quat(np.sign(money[1]) * rng.uniform(0.45, 0.9)))
        return self.variation_args(variation)

    def _safe_frame(self, scene, point) -> np.ndarray:
        """``point`` (3,) in the safe's frame (x into the safe from its front, z up from the table)."""
        p, q = scene.body_pose("safe")
        return quat_to_matrix(q).T @ (np.asarray(point) - p)

    def expert(self, scene):
        money, money_quat = scene.body_pose("money")
        safe, safe_quat = scene.body_pose("safe")
        safe_yaw = yaw_of(safe_quat)
        # the stack is the same turned half way round: approach along its long side, away from the robot
        money_yaw = yaw_of(money_quat)
        if np.cos(money_yaw - safe_yaw) < 0:
            money_yaw += np.pi
        grasp_q, place_q = pitched_quat(money_yaw, PITCH), pitched_quat(safe_yaw, PITCH)
        grasp = money - GRASP_BACK * np.array([np.cos(money_yaw), np.sin(money_yaw), 0.0])
        R = quat_to_matrix(safe_quat)
        inward = R[:, 0]
        place = safe + R @ [INSIDE - GRASP_BACK, 0.0, SHELF_TOP[self.shelf] + MONEY[2] + LIFT]
        return [
            keypose(grasp + [0, 0, 0.08], grasp_q, True),
            keypose(grasp, grasp_q, True),
            keypose(grasp, grasp_q, False),
            keypose(grasp + [0, 0, 0.12], grasp_q, False),
            keypose(place - IN_FRONT * inward, place_q, False),
            keypose(place, place_q, False, ignore_collisions=True),
            keypose(place, place_q, True, ignore_collisions=True),
            keypose(place - IN_FRONT * inward, place_q, True),
        ]

    def success(self, scene) -> bool:
        local = self._safe_frame(scene, scene.body_pose("money")[0])
        inside = WALL < local[0] < DEPTH - WALL and abs(local[1]) < WIDTH - WALL
        resting = abs(local[2] - SHELF_TOP[self.shelf] - MONEY[2]) < 0.01
        return bool(inside and resting and scene.finger_opening() > 0.05)
