"""RLBench's stack_cups (PerAct's suite): three cups stand on the table, one of the named colour and
two of other colours; stack the other two into the named one. The cups are tapered, so an empty cup
nests inside another (:data:`NEST` higher). Each cup is picked by its rim from above (one finger
inside, one outside, the fingers closing along x on the rim's side facing the robot) and lowered into
the top of the stack without turning; the cup nearest the named one goes first. Success: both other
cups are nested in the named cup (one inside it, the other inside that one) and the gripper is open.
Adapted from RLBench: the cups are 16-sided tapered shells of boxes with an upright rim on top (flat
for the finger pads, and thicker than the wall so that the fingers squeeze it hard enough to hold the
cup level), light (26 g), all standing at yaw 0 as RLBench spawns them. 16 keyposes: pick (4) + place
(4) per cup.
"""

from __future__ import annotations

import numpy as np

from act3d.geometry import matrix_to_quat
from act3d.sim.tasks.base import (
    PALETTE20_NAMES,
    TABLE_TOP_Z,
    ColourTask,
    distractor_colours,
    palette_rgba,
    pick_keyposes,
    place_keyposes,
    rot_z,
    sample_positions,
)

N_CUPS = 3
SIDES = 16
BOTTOM_R, TOP_R = 0.028, 0.04  # outer face's distance from the axis at the base and at the top of the taper
TAPER_H, RIM_H = 0.057, 0.016  # heights of the tapered wall and of the upright rim on it
CUP_H = TAPER_H + RIM_H
WALL, RIM_W = 0.002, 0.003  # half thicknesses of the wall and of the rim (thicker: the fingers squeeze it harder)
BASE_T = 0.003  # half thickness of the cup's bottom
DENSITY = 300  # kg/m^3: a 26 g cup
SLOPE = (TOP_R - BOTTOM_R) / TAPER_H  # outward lean of the wall per metre of height
#: a cup nested in another stands this much higher (metres): its outer face meets the other's inner face,
#: and its rim (lower than this) stays above the other's
NEST = 2 * WALL * np.sqrt(1 + SLOPE**2) / SLOPE
#: the rim's inner face from the axis: where the wall's inner face reaches at the rim's top (and 0.5 mm more),
#: so a nested cup clears it
RIM_IN = TOP_R + SLOPE * RIM_H - 2 * WALL * np.sqrt(1 + SLOPE**2) + 0.0005
RIM_MID = RIM_IN + RIM_W
GRASP_DOWN = 0.009  # grip site below the top of the rim when grasping: the finger pads stay on the rim
GRASP_YAW = np.pi / 2  # fingers closing along x
CLEAR = 0.03  # a carried cup's base passes this far above the rims it moves over
_GEOM = f'friction="1 0.005 0.0001" condim="4" density="{DENSITY}"'


def shell_geoms(name: str, bottom_r: float, top_r: float, height: float, half_thickness: float = WALL,
                z0: float = 0.0, rgba: str = "1 1 1 1") -> str:
    """MJCF geoms ``name``<k> of a tapered open shell: :data:`SIDES` box walls of ``half_thickness``
    standing on z = ``z0``, whose outer faces lie ``bottom_r`` from the axis at z0 and ``top_r`` at
    ``height`` above it (metres)."""
    tilt = np.arctan((top_r - bottom_r) / height)
    half_slant = height / 2 / np.cos(tilt)
    half_width = (bottom_r + top_r) / 2 * np.tan(np.pi / SIDES)  # neighbouring faces meet at mid-height
    # box centre: the outer face's middle, moved by half_thickness along the face's inward normal
    radial = (bottom_r + top_r) / 2 - half_thickness * np.cos(tilt)
    z = z0 + height / 2 + half_thickness * np.sin(tilt)
    tilted = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]])
    out = []
    for k in range(SIDES):
        a = 2 * np.pi * k / SIDES
        x, y, zq, w = matrix_to_quat(rot_z(a) @ tilted)
        out.append(
            f'<geom name="{name}{k}" type="box" pos="{radial * np.cos(a):.5f} {radial * np.sin(a):.5f} {z:.5f}" '
            f'size="{half_thickness} {half_width:.5f} {half_slant:.5f}" quat="{w:.6f} {x:.6f} {y:.6f} {zq:.6f}" '
            f'rgba="{rgba}" {_GEOM}/>'
        )
    return "".join(out)


def cup_xml(name: str) -> str:
    """A free cup body ``name`` (origin at the centre of its base): a bottom disk ``name``_base, a
    tapered wall ``name``_wall<k> and an upright rim ``name``_rim<k>."""
    base = (f'<geom name="{name}_base" type="cylinder" pos="0 0 {BASE_T}" size="{BOTTOM_R - 2 * WALL} {BASE_T}" '
            f'rgba="1 1 1 1" {_GEOM}/>')
    wall = shell_geoms(f"{name}_wall", BOTTOM_R, TOP_R, TAPER_H)
    rim = shell_geoms(f"{name}_rim", RIM_IN + 2 * RIM_W, RIM_IN + 2 * RIM_W, RIM_H, RIM_W, TAPER_H)
    return f'<body name="{name}" pos="0 0 -1"><freejoint/>{base}{wall}{rim}</body>'


def colour_cup(scene, name: str, rgba) -> None:
    scene.set_geom_rgba(f"{name}_base", rgba)
    for k in range(SIDES):
        scene.set_geom_rgba(f"{name}_wall{k}", rgba)
        scene.set_geom_rgba(f"{name}_rim{k}", rgba)


def cup_keyposes(cup: np.ndarray, base: np.ndarray, clear_z: float) -> list:
    """Pick the cup standing at ``cup`` (3,) by its near rim and set it down, without turning, with
    its base at ``base`` (3,); carried with its base at ``clear_z`` (world z, metres). 8 keyposes."""
    rim = np.array([-RIM_MID, 0.0, CUP_H - GRASP_DOWN])  # the grasp point, from the cup's base
    grasp, down = cup + rim, base + rim + [0, 0, 0.003]
    lift = clear_z - cup[2]
    return (pick_keyposes(grasp, GRASP_YAW, approach=0.08, lift=lift)
            + place_keyposes(down, GRASP_YAW, approach=clear_z - base[2], retreat=0.06, ignore_collisions=True))


class StackCups(ColourTask):
    name = "stack_cups"
    templates = (
        "stack the other cups on top of the {color} cup", "put the remaining two cups into the {color} cup",
        "place the two other cups inside the {color} cup", "build a stack of cups on the {color} cup",
        "keep the {color} cup on the table and nest the other two in it",
    )
    colour_of = "cup"
    palette = PALETTE20_NAMES

    @classmethod
    def objects_xml(cls) -> str:
        return "".join(cup_xml(f"cup{i}") for i in range(N_CUPS))

    def reset(self, scene, rng, variation):
        named = self.palette[variation]
        self.base = int(rng.integers(N_CUPS))
        others = iter(distractor_colours(rng, named, N_CUPS - 1))
        for i, p in enumerate(sample_positions(rng, N_CUPS, 0.15, region=((0.44, 0.64), (-0.2, 0.2)))):
            scene.set_free_body(f"cup{i}", [p[0], p[1], TABLE_TOP_Z], [0, 0, 0, 1])
            colour_cup(scene, f"cup{i}", palette_rgba(named if i == self.base else next(others)))
        return self.variation_args(variation)

    def expert(self, scene):
        base = scene.body_pose(f"cup{self.base}")[0]
        cups = {i: scene.body_pose(f"cup{i}")[0] for i in range(N_CUPS) if i != self.base}
        # nearest to the named cup first: an order the policy can see
        order = sorted(cups, key=lambda i: float(np.linalg.norm((cups[i] - base)[:2])))
        out = []
        for level, i in enumerate(order, start=1):
            top_rim = base[2] + (level - 1) * NEST + CUP_H
            out += cup_keyposes(cups[i], base + [0, 0, level * NEST], top_rim + CLEAR)
        return out

    def success(self, scene) -> bool:
        base = scene.body_pose(f"cup{self.base}")[0]
        levels = []
        for i in range(N_CUPS):
            if i == self.base:
                continue
            p = scene.body_pose(f"cup{i}")[0]
            level = (p[2] - base[2]) / NEST
            if np.linalg.norm((p - base)[:2]) > 0.01 or abs(level - round(level)) > 0.3:
                return False
            levels.append(round(level))
        return sorted(levels) == [1, 2] and scene.finger_opening() > 0.05
