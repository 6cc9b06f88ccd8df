"""RLBench's put_item_in_drawer (PerAct's suite): a cabinet with three drawers (bottom, middle,
top) and a block lying on the cabinet's top; open the named drawer, pick the block and put it in
that drawer. Success: the block lies inside the named drawer (within its tray, below the top of
its walls; RLBench's proximity sensor inside the drawer) and the gripper has let go of it.

The cabinet is open_drawer's (:func:`~act3d.sim.tasks.open_drawer.cabinet_xml`), its drawers made
open-top trays with walls; the handle grasp is open_drawer's.

Adapted from RLBench: the block lies near the cabinet top's front edge (the robot's side), where the
Panda reaches it top-down over the opened drawer; the drawer is pulled ``PULL`` (18 cm, most of its
depth), so that the block is dropped top-down into the part of the tray outside the cabinet, in
front of the handle of the drawer above; the drawers have dry friction (``FRICTIONLOSS``), so that
an opened drawer stays put when the gripper lets go or the block lands in it. The cabinet stands a
little nearer the robot than open_drawer's, turned by up to RLBench's pi/8, and placed so that the
drawer's axis is at least ``MIN_OFF_RADIAL`` off the line from the robot's base to the pulled-out
handle (along that line, low and near the base, the hand cannot hold the handle).

Keyposes (14): pre-grasp at the pull's end, grasp the handle (open, close), pull to the grasp point
minus ``PULL`` along the drawer's inward axis (ignore_collisions), let go, back off along the
approach axis, pick the block (4), place it over the drawer (4: above, down, open, up).
"""

from __future__ import annotations

import numpy as np

from act3d.geometry import quat_to_matrix
from act3d.sim.tasks.base import (
    TABLE_TOP_Z,
    ChoiceTask,
    box_body,
    fold_angle,
    keypose,
    pick_keyposes,
    place_keyposes,
    yaw_of,
    z_quat,
)
from act3d.sim.tasks.open_drawer import (
    DEPTH,
    FLOOR_T,
    FLOOR_Z,
    HEIGHT,
    NAMES,
    TRAY_WALL_T,
    WIDTH,
    cabinet_xml,
    handle_grasp,
)

ITEM_HALF = 0.02  # the block's half size, metres
# radians: the least angle between the drawer's axis and the line from the robot's base to the pulled-out
# handle (along that line, low and near the base, the Panda cannot point its hand)
MIN_OFF_RADIAL = 0.25
PULL = 0.18  # metres the drawer is pulled out (of its 0.2 m travel)
FRICTIONLOSS = 2.0  # newtons of dry friction on a drawer's slide
WALL_TOP = 0.03  # a tray's walls reach this far above the drawer's centre, metres
BACK_OFF = 0.06  # after letting go of the handle, back off this far along the approach axis, metres
DROP_X = -0.05  # where the block is dropped, along the drawer's axis in its frame (metres; front is -x)
DROP_GAP = 0.01  # the block's bottom this far above the tray's floor when let go, metres
TOP_Z = 2 * HEIGHT + 0.005  # the cabinet's top above the table, metres


class PutItemInDrawer(ChoiceTask):
    name = "put_item_in_drawer"
    templates = (
        "put the item in the {drawer} drawer", "put the block away in the {drawer} drawer",
        "open the {drawer} drawer and put the block inside it", "leave the block in the {drawer} drawer",
    )
    argument = "drawer"
    choices = NAMES
    noun = "drawer"

    @classmethod
    def objects_xml(cls) -> str:
        cabinet = cabinet_xml(frictionloss=FRICTIONLOSS, tray_wall_top=WALL_TOP)
        return cabinet + box_body("item", ITEM_HALF, rgba=(0.15, 0.45, 0.85, 1))

    def reset(self, scene, rng, variation):
        self.drawer = variation
        while True:  # redrawn until the pulled-out handle is reachable (MIN_OFF_RADIAL)
            pos = np.array([rng.uniform(0.74, 0.78), rng.uniform(-0.08, 0.08), TABLE_TOP_Z])
            yaw = rng.uniform(-np.pi / 8, np.pi / 8)
            scene.set_fixed_body("cabinet", pos, z_quat(yaw))
            scene.forward()
            handle, inward, _, _ = handle_grasp(scene, variation)
            pulled = handle - PULL * inward
            if abs(fold_angle(yaw - np.arctan2(pulled[1], pulled[0]), 2 * np.pi)) >= MIN_OFF_RADIAL:
                break
        local = np.array([rng.uniform(-0.085, -0.065), rng.uniform(-0.07, 0.07), TOP_Z + ITEM_HALF])
        item = pos + quat_to_matrix(z_quat(yaw)) @ local
        scene.set_free_body("item", item, z_quat(yaw + rng.uniform(-np.pi / 4, np.pi / 4)))
        return self.variation_args(variation)

    def _drawer_frame(self, scene, drawer: int):
        """The drawer's body position (3,) and the cabinet's rotation (3, 3), now."""
        return scene.body_pose(f"drawer{drawer}")[0], quat_to_matrix(scene.body_pose("cabinet")[1])

    def expert(self, scene):
        p, inward, approach, q = handle_grasp(scene, self.drawer)
        grasp = p + 0.003 * approach
        pulled = grasp - PULL * inward
        cabinet_yaw = yaw_of(scene.body_pose("cabinet")[1])
        item, item_quat = scene.body_pose("item")
        # close across the block with the yaw nearest the cabinet's: the least wrist turn before placing
        pick_yaw = cabinet_yaw + fold_angle(yaw_of(item_quat) - cabinet_yaw, np.pi / 2)
        origin, R = self._drawer_frame(scene, self.drawer)
        drop = origin - PULL * inward + R @ [DROP_X, 0.0, FLOOR_Z + FLOOR_T + DROP_GAP + ITEM_HALF]
        return [
            keypose(pulled, q, True),
            keypose(grasp, q, True),
            keypose(grasp, q, False),
            keypose(pulled, q, False, ignore_collisions=True),
            keypose(pulled, q, True),
            keypose(pulled - BACK_OFF * approach, q, True),
            *pick_keyposes(item, pick_yaw, approach=0.06, lift=0.05),
            *place_keyposes(drop, cabinet_yaw, approach=0.1, retreat=0.1),
        ]

    def success(self, scene) -> bool:
        origin, R = self._drawer_frame(scene, self.drawer)
        x, y, z = R.T @ (scene.body_pose("item")[0] - origin)
        inside = abs(x) < DEPTH - 0.01 - 2 * TRAY_WALL_T and abs(y) < WIDTH - 0.02 - 2 * TRAY_WALL_T
        return bool(inside and FLOOR_Z < z < WALL_TOP and scene.finger_opening() > 0.05)
