"""RLBench's put_groceries_in_cupboard (PerAct's suite): groceries stand on the table beside a
cupboard; put the named one in the cupboard. Success: the item rests on the cupboard's floor, inside
its walls, and the gripper is open (nothing is held).

Variations (9, RLBench's count and order, one per grocery item). The items are robosuite's shipped
models (meshes and textures read from the installed robosuite package; nothing is downloaded) where
one fits, MuJoCo boxes otherwise; each is named for what it looks like:

==================  ==================  =====================================================
RLBench's item      named here          model
==================  ==================  =====================================================
crackers            cereal              robosuite's cereal box (a printed cardboard box)
chocolate jello     chocolate jello     brown box, 7 x 5 x 3.5 cm
strawberry jello    strawberry jello    the same box in pink
soup                soup                robosuite's can (red and white label)
tuna                tuna                robosuite's can squashed to a flat tin, brushed steel
spam                bread               robosuite's loaf of bread (a loaf, as a spam tin is)
coffee              coffee              robosuite's can, wider and taller, dark brown
mustard             mustard             robosuite's bottle in yellow
sugar               milk                robosuite's milk carton (an upright carton, as a sugar box is)
==================  ==================  =====================================================

Shapes, sizes and colours differ, so the items are told apart from RGB-D (the two jellos by colour).

Adapted from RLBench: RLBench puts all nine items out on the table. Here the named item and two
others (drawn per episode) stand on the table, 15 cm apart, and the rest wait out of view on the
floor behind the room's wall: with all nine out, the Panda's hand (21 cm along the fingers' opening)
could not reach down between them. The cupboard stands on one side of the table (side drawn per
episode), turned to face the robot base, the items on the other side. It is open towards the robot
and also at the top: with a roof (tried at 40 and 50 cm) the Panda's forearm hit the roof or a side
wall, or no path in was found, when the hand reached in through the front, so the item is lowered
onto the shelf from above, the hand along the cupboard's width (28 cm inside). Items are grasped from above (round
ones with the fingers along the cupboard's depth, boxes across their thinnest side) and turned while
carried.

8 keyposes: pick (4: above, down, close, lift) + place (4: above the shelf, down, open, up).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from act3d.geometry import quat_to_matrix
from act3d.sim.tasks.base import (
    TABLE_TOP_Z,
    ChoiceTask,
    fold_angle,
    pick_keyposes,
    place_keyposes,
    rot_z,
    sample_positions,
    yaw_of,
    z_quat,
)
from act3d.sim.world.scene import ROBOT_BASE_IN_ROBOSUITE

#: robosuite's object models (meshes under ``meshes/``, textures under ``../textures/``).
ASSETS = Path(importlib.util.find_spec("robosuite").submodule_search_locations[0]) / "models" / "assets"


@dataclass(frozen=True)
class Grocery:
    """One item. ``bottom`` / ``top``: z (metres) of its lowest and highest point in its body frame;
    ``round``: any grasp yaw works (else the fingers close across the body's y axis, its thinnest)."""

    name: str
    geom: str  # the MJCF ``<geom>`` attributes, without name
    bottom: float
    top: float
    round: bool = False

    @property
    def grasp_z(self) -> float:
        """Body-frame z of the grasp point: 2.2 cm below the top (the hand's body, 2.6 cm above the
        grasp point, clears the top), at least 2 cm above the bottom (the fingertips, 1.2 cm below
        it, clear the table)."""
        return max(self.top - 0.022, self.bottom + 0.02)


def _mesh(mesh: str, material: str) -> str:
    return f'type="mesh" mesh="groceries_{mesh}" material="groceries_{material}"'


GROCERIES = (
    Grocery("cereal", _mesh("cereal", "cereal"), -0.06, 0.06),
    Grocery("chocolate jello", 'type="box" size="0.035 0.025 0.0175" rgba="0.36 0.2 0.1 1"', -0.0175, 0.0175),
    Grocery("strawberry jello", 'type="box" size="0.035 0.025 0.0175" rgba="0.95 0.35 0.55 1"', -0.0175, 0.0175),
    Grocery("soup", _mesh("can", "soup"), -0.0403, 0.0397, round=True),
    Grocery("tuna", _mesh("tuna", "tuna"), -0.0181, 0.0179, round=True),
    Grocery("bread", _mesh("bread", "bread"), -0.0291, 0.0309),
    Grocery("coffee", _mesh("coffee", "coffee"), -0.0524, 0.0516, round=True),
    Grocery("mustard", _mesh("bottle", "mustard"), -0.0519, 0.0761, round=True),
    Grocery("milk", _mesh("milk", "milk"), -0.0542, 0.0738),
)
NAMES = tuple(g.name for g in GROCERIES)

#: mesh name -> robosuite mesh file and scale (x y z).
MESHES = {
    "cereal": ("cereal.msh", "0.8 1.2 0.8"), "can": ("can.msh", "1 1 1"), "tuna": ("can.msh", "1.15 1.15 0.45"),
    "coffee": ("can.msh", "1.15 1.15 1.3"), "bread": ("bread.stl", "1 1 1"), "bottle": ("bottle.stl", "0.8 0.8 0.8"),
    "milk": ("milk.msh", "1 1 0.8"),
}
#: material name -> (robosuite texture file or None, extra material attributes).
MATERIALS = {
    "cereal": ("cereal.png", 'texrepeat="1 1"'), "soup": ("soda.png", 'texrepeat="5 5" texuniform="true"'),
    "tuna": ("steel-brushed.png", 'texrepeat="3 3" texuniform="true"'),
    "bread": ("bread.png", 'texrepeat="15 15" texuniform="true"'), "coffee": (None, 'rgba="0.3 0.17 0.08 1"'),
    "mustard": (None, 'rgba="0.95 0.78 0.1 1"'), "milk": ("ceramic.png", 'texrepeat="1 1" texuniform="true"'),
}

N_ON_TABLE = 3  # the named item and two others
SPACING = 0.15  # metres between items: the hand (21 cm along the fingers' opening) clears the others

# The cupboard, in its own frame: x from the open front to the back, origin on the table below the
# middle of its shelf. Metres.
INNER = (0.09, 0.14, 0.16)  # half depth, half width and height of the space inside
WALL = 0.006  # half thickness of the walls
SHELF_TOP = 0.02  # height of the shelf (a slab on the table)
DROP = 0.01  # released this far above the shelf
LIFT = 0.17  # the lifted item's bottom clears the walls (on the way, and lowered in from above)

#: the items not in an episode stand on the floor behind the room's left wall (y = 3 m), out of view
STOWED_Y = 3.5
FLOOR_Z = -ROBOT_BASE_IN_ROBOSUITE[2]


def _assets_xml() -> str:
    meshes = "".join(
        f'<mesh name="groceries_{n}" file="{ASSETS / "objects" / "meshes" / f}" scale="{s}"/>'
        for n, (f, s) in MESHES.items()
    )
    textures = "".join(
        f'<texture name="groceries_{n}" type="2d" file="{ASSETS / "textures" / t}"/>'
        for n, (t, _) in MATERIALS.items() if t is not None
    )
    materials = "".join(
        f'<material name="groceries_{n}" {attrs}' + ("" if t is None else f' texture="groceries_{n}"') + "/>"
        for n, (t, attrs) in MATERIALS.items()
    )
    return f"<asset>{meshes}{textures}{materials}</asset>"


def _item_body(i: int, g: Grocery) -> str:
    return (
        f'<body name="item{i}" pos="0 0 -1"><freejoint/><geom name="item{i}_geom" {g.geom} mass="0.1" '
        f'friction="1 0.005 0.0001" condim="4"/></body>'
    )


def _cupboard_xml() -> str:
    d, w, h = INNER
    top = SHELF_TOP + h
    walls = [
        ("shelf", (0, 0, SHELF_TOP / 2), (d + 2 * WALL, w + 2 * WALL, SHELF_TOP / 2)),
        ("back", (d + WALL, 0, top / 2), (WALL, w + 2 * WALL, top / 2)),
        ("left", (0, w + WALL, top / 2), (d, WALL, top / 2)),
        ("right", (0, -w - WALL, top / 2), (d, WALL, top / 2)),
    ]
    geoms = "".join(
        f'<geom name="cupboard_{n}" type="box" pos="{p[0]} {p[1]} {p[2]}" size="{s[0]} {s[1]} {s[2]}" '
        f'rgba="0.82 0.7 0.52 1"/>'
        for n, p, s in walls
    )
    return f'<body name="cupboard" pos="0 0 -1">{geoms}</body>'


class PutGroceriesInCupboard(ChoiceTask):
    name = "put_groceries_in_cupboard"
    templates = (
        "place the {item} in the cupboard", "pick up the {item} and put it inside the cupboard",
        "store the {item} in the cupboard", "move the {item} onto the cupboard shelf",
    )
    argument = "item"
    choices = NAMES

    @classmethod
    def objects_xml(cls) -> str:
        items = "".join(_item_body(i, g) for i, g in enumerate(GROCERIES))
        return _assets_xml() + _cupboard_xml() + items

    def reset(self, scene, rng, variation):
        others = [i for i in range(len(GROCERIES)) if i != variation]
        self.on_table = [variation] + [int(i) for i in rng.choice(others, N_ON_TABLE - 1, replace=False)]
        self.item = variation
        side = rng.choice([-1.0, 1.0])  # the cupboard's side of the table (+1: the robot's left)
        cupboard = np.array([rng.uniform(0.57, 0.62), side * rng.uniform(0.24, 0.28), TABLE_TOP_Z])
        facing = np.arctan2(cupboard[1], cupboard[0]) + rng.uniform(-0.1, 0.1)  # its back away from the base
        scene.set_fixed_body("cupboard", cupboard, z_quat(facing))
        # the items keep SPACING from the cupboard's corners and the middles of its sides
        half = np.array([INNER[0] + 2 * WALL, INNER[1] + 2 * WALL, 0.0])
        outline = [cupboard + rot_z(facing) @ (half * [x, y, 0]) for x in (-1, 0, 1) for y in (-1, 0, 1) if x or y]
        region = ((0.38, 0.66), tuple(sorted((side * -0.27, side * 0.04))))
        spots = iter(sample_positions(rng, N_ON_TABLE, SPACING, region=region, avoid=outline))
        stowed = 0
        for i, g in enumerate(GROCERIES):
            if i in self.on_table:
                xy, z = next(spots), TABLE_TOP_Z - g.bottom
            else:
                xy, z = (-0.5 + 0.25 * stowed, STOWED_Y), FLOOR_Z - g.bottom
                stowed += 1
            scene.set_free_body(f"item{i}", [xy[0], xy[1], z], z_quat(rng.uniform(-np.pi, np.pi)))
        return self.variation_args(variation)

    def expert(self, scene):
        g = GROCERIES[self.item]
        pos, quat = scene.body_pose(f"item{self.item}")
        origin, cupboard_quat = scene.body_pose("cupboard")
        place_yaw = fold_angle(yaw_of(cupboard_quat), np.pi)  # the hand along the cupboard's width
        # a round item is grasped with the fingers along the cupboard's depth, a box across its body's y
        grasp_yaw = fold_angle(place_yaw + np.pi / 2 if g.round else yaw_of(quat), np.pi)
        grasp = pos + [0.0, 0.0, g.grasp_z]
        inside = origin + [0.0, 0.0, SHELF_TOP + DROP + (g.grasp_z - g.bottom)]
        return pick_keyposes(grasp, grasp_yaw, lift=LIFT) + place_keyposes(inside, place_yaw, approach=LIFT,
                                                                           retreat=0.12)

    def success(self, scene) -> bool:
        g = GROCERIES[self.item]
        origin, cupboard_quat = scene.body_pose("cupboard")
        local = quat_to_matrix(cupboard_quat).T @ (scene.body_pose(f"item{self.item}")[0] - origin)
        inside = abs(local[0]) < INNER[0] and abs(local[1]) < INNER[1]
        on_shelf = local[2] < SHELF_TOP - g.bottom + 0.01
        return bool(inside and on_shelf and scene.finger_opening() > 0.05)
