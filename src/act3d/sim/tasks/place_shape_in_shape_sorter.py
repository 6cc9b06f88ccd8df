"""RLBench's place_shape_in_shape_sorter (PerAct's suite): five shapes (cube, cylinder, triangular
prism, star, moon) lie on the table in front of a shape sorter; pick up the named one and drop it
through its hole in the sorter's top. Success (RLBench: the shape is detected inside the sorter):
the named shape lies inside the sorter, wholly below its top plate.

The sorter is a hollow box (no floor: the table is its floor) at a random position and yaw; its top
is a plate of boxes around five holes (the cylinder's in the middle, the others at the corners),
each the outline of its shape grown by :data:`CLEARANCE`. The plate is cut into strips; each strip's
boxes leave free everything of the grown outlines the strip crosses, so a hole is never smaller
than its outline. Shapes are 4 cm tall: the cube and cylinder are primitives, the star is two
squares (one turned 45 degrees), the moon five boxes along an arc, thick in the middle, and the
prism an inline convex mesh (a triangle is no union of primitives; the model turns on MuJoCo's
multi-point convex collisions so that it rests flat). As on a toy sorter, a hole stops the larger
shapes (the cube does not pass the round hole) but not every smaller one (the cylinder passes the
square hole); success asks for the named shape only.

Adapted from RLBench: the shapes are grasped from above and turned while carried so that each fits
its hole (the hole's yaw modulo the shape's symmetry); the shape is lowered until it is 1 cm through
the plate, then let go, and falls into the sorter (RLBench's demo drops it from above its hole too).
The layout is redrawn until the open fingers around the named shape clear the other shapes and the
sorter (RLBench's shapes lie 5 cm apart; the Panda's open fingers span 13 cm).

8 keyposes: pick (above, down, close, lift) + place (above the hole, down into it, open, retreat);
the last three ignore collisions (the shape touches the hole's sides).
"""

from __future__ import annotations

import numpy as np

from act3d.sim.tasks.base import (
    TABLE_TOP_Z,
    ChoiceTask,
    fold_angle,
    keypose,
    pick_keyposes,
    rot_z,
    sample_positions,
    top_down_quat,
    yaw_of,
    z_quat,
)

SHAPES = ("cube", "cylinder", "triangular prism", "star", "moon")
SHAPE_H = 0.02  # half height of every shape, metres
CUBE = 0.02  # half side
CYLINDER_R = 0.02
PRISM_R = 0.03  # circumradius of the prism's triangle (a corner along +x)
STAR = 0.014  # half side of the star's two squares
MOON_R = 0.02  # radius of the moon's centre line; it bulges towards -x
MOON_ANGLES = np.deg2rad([-72.0, -36.0, 0.0, 36.0, 72.0])  # its boxes, from -x (degrees about z)
MOON_THICK = (0.004, 0.006, 0.008, 0.006, 0.004)  # their radial half thickness
MOON_LEN = 0.0068  # their half length along the arc (its mouth is wider than a finger)
#: rotation about z that leaves each shape's outline unchanged (0: any)
SYMMETRY = {"cube": np.pi / 2, "cylinder": 0.0, "triangular prism": 2 * np.pi / 3, "star": np.pi / 4,
            "moon": 2 * np.pi}
#: grasp point in the shape's frame (x, y): the fingers close along the shape's x axis, across it
GRASP = {"cube": (0.0, 0.0), "cylinder": (0.0, 0.0), "triangular prism": (PRISM_R / 4, 0.0), "star": (0.0, 0.0),
         "moon": (-MOON_R, 0.0)}
OPEN_FINGER = 0.054  # an open finger's centre from the grip site, metres
SHAPE_R = 0.03  # no shape reaches farther from its centre
FINGER_CLEAR = SHAPE_R + 0.02  # open fingers' centres at least this far from other shapes' centres
GRASP_DOWN = 0.01  # grip site this far below a shape's top (a shape let go is then 1 cm through the plate)

PLATE_HALF = 0.095  # half side of the sorter's square top
PLATE_T = 0.005  # half thickness of the plate
SORTER_H = 0.065  # height of the sorter's top above the table (below the hand grasping a shape)
WALL = 0.006  # half thickness of its side walls
#: each hole's centre (x, y) and yaw in the sorter's frame: where the shape's frame is when it fits
HOLES = {"cube": (0.05, 0.05, 0.0), "cylinder": (0.0, 0.0, 0.0), "triangular prism": (0.05, -0.05, np.pi),
         "star": (-0.05, 0.05, 0.0), "moon": (-0.05, -0.05, np.pi)}
CLEARANCE = 0.004  # a hole's outline lies this far outside its shape's
STRIP = 0.004  # width of the plate's strips (along the sorter's x)
RASTER = 0.0005  # sampling step when cutting the strips, metres
RELEASE_UP = 0.012  # grip site above the plate's top when the shape is let go (the fingertips stay clear)


def _name(shape: str) -> str:
    return shape.replace(" ", "_")


def _moon_boxes() -> list[tuple[float, float, float, float, float]]:
    """(x, y, yaw, half length along x, half length along y) of the moon's boxes."""
    return [(-MOON_R * np.cos(a), -MOON_R * np.sin(a), a, half_thickness, MOON_LEN)
            for a, half_thickness in zip(MOON_ANGLES, MOON_THICK, strict=True)]


def _prism_corners() -> np.ndarray:
    a = np.arange(3) * 2 * np.pi / 3
    return PRISM_R * np.stack([np.cos(a), np.sin(a)], axis=1)


def _open_fingers(shape: str, position: np.ndarray, yaw: float) -> np.ndarray:
    """Centres (2, 2) of the open fingers over ``shape`` lying at ``position`` (2,) and ``yaw``."""
    grasp = position + rot_z(yaw)[:2, :2] @ GRASP[shape]
    axis = np.array([np.cos(yaw), np.sin(yaw)])
    return np.stack([grasp + OPEN_FINGER * axis, grasp - OPEN_FINGER * axis])


def _outline_distance(shape: str, p: np.ndarray) -> np.ndarray:
    """Distance (metres, 0 inside) of points ``p`` (..., 2) in the shape's frame to its outline."""

    def box(p, x, y, yaw, hx, hy):
        local = (p - [x, y]) @ rot_z(yaw)[:2, :2]  # rows are R^T p
        return np.linalg.norm(np.maximum(np.abs(local) - [hx, hy], 0.0), axis=-1)

    if shape == "cube":
        return box(p, 0, 0, 0, CUBE, CUBE)
    if shape == "cylinder":
        return np.maximum(np.linalg.norm(p, axis=-1) - CYLINDER_R, 0.0)
    if shape == "star":
        return np.minimum(box(p, 0, 0, 0, STAR, STAR), box(p, 0, 0, np.pi / 4, STAR, STAR))
    if shape == "moon":
        return np.min([box(p, *b) for b in _moon_boxes()], axis=0)
    # the prism: 0 inside its triangle, else the distance to the nearest edge
    corners = _prism_corners()
    inside = np.ones(p.shape[:-1], dtype=bool)
    nearest = np.full(p.shape[:-1], np.inf)
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        t = np.clip(((p - a) @ (b - a)) / np.dot(b - a, b - a), 0.0, 1.0)
        nearest = np.minimum(nearest, np.linalg.norm(p - (a + t[..., None] * (b - a)), axis=-1))
        inside &= (p - a) @ [b[1] - a[1], a[0] - b[0]] <= 0  # not beyond the edge (corners counter-clockwise)
    return np.where(inside, 0.0, nearest)


def _plate_boxes() -> list[tuple[float, float, float, float]]:
    """The plate as boxes (centre x, centre y, half x, half y) in the sorter's frame: strips along x,
    each with boxes on the free stretches between the holes it crosses; identical neighbouring strips
    are merged."""
    ys = np.arange(-PLATE_HALF, PLATE_HALF + RASTER / 2, RASTER)
    edges = np.arange(-PLATE_HALF, PLATE_HALF + STRIP / 2, STRIP)
    strips = []
    for x0, x1 in zip(edges[:-1], edges[1:], strict=True):
        xs = np.arange(x0, x1 + RASTER / 2, RASTER)
        grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
        open_ = np.zeros(len(ys), dtype=bool)
        for shape, (x, y, yaw) in HOLES.items():
            in_shape_frame = (grid - [x, y]) @ rot_z(yaw)[:2, :2]  # rows are R^T p
            open_ |= np.any(_outline_distance(shape, in_shape_frame) <= CLEARANCE, axis=0)
        # each solid stretch between open samples is a box, half a sample short of them
        runs, start = [], None
        for i, o in enumerate(np.r_[open_, True]):
            if not o and start is None:
                start = i
            elif o and start is not None:
                lo = ys[start] if start == 0 else ys[start] + RASTER / 2
                hi = ys[i - 1] if i == len(ys) else ys[i - 1] - RASTER / 2
                if hi > lo:
                    runs.append((lo, hi))
                start = None
        if strips and strips[-1][2] == runs:
            strips[-1][1] = x1
        else:
            strips.append([x0, x1, runs])
    return [((x0 + x1) / 2, (lo + hi) / 2, (x1 - x0) / 2, (hi - lo) / 2) for x0, x1, runs in strips for lo, hi in runs]


def _shape_xml(shape: str) -> str:
    n = _name(shape)
    common = 'rgba="0.5 0.5 0.5 1" mass="0.03" friction="1 0.005 0.0001" condim="4"'
    if shape == "cube":
        geoms = f'<geom name="{n}_g0" type="box" size="{CUBE} {CUBE} {SHAPE_H}" {common}/>'
    elif shape == "cylinder":
        geoms = f'<geom name="{n}_g0" type="cylinder" size="{CYLINDER_R} {SHAPE_H}" {common}/>'
    elif shape == "triangular prism":
        geoms = f'<geom name="{n}_g0" type="mesh" mesh="prism_mesh" {common}/>'
    elif shape == "star":
        geoms = "".join(f'<geom name="{n}_g{k}" type="box" size="{STAR} {STAR} {SHAPE_H}" euler="0 0 {a}" {common}/>'
                        for k, a in enumerate((0.0, np.pi / 4)))
    else:
        geoms = "".join(
            f'<geom name="{n}_g{k}" type="box" pos="{x:.5f} {y:.5f} 0" size="{hx} {hy} {SHAPE_H}" euler="0 0 {a:.5f}" '
            f'{common}/>'
            for k, (x, y, a, hx, hy) in enumerate(_moon_boxes())
        )
    return f'<body name="{n}" pos="0 0 -1"><freejoint/>{geoms}</body>'


def _sorter_xml() -> str:
    wood = 'rgba="0.85 0.7 0.45 1"'
    z = SORTER_H - PLATE_T
    plate = "".join(
        f'<geom name="sorter_plate{k}" type="box" pos="{x:.5f} {y:.5f} {z}" size="{hx:.5f} {hy:.5f} {PLATE_T}" {wood}/>'
        for k, (x, y, hx, hy) in enumerate(_plate_boxes())
    )
    wall_h = (SORTER_H - 2 * PLATE_T) / 2
    walls = "".join(
        f'<geom name="sorter_wall{k}" type="box" pos="{x} {y} {wall_h}" size="{hx} {hy} {wall_h}" {wood}/>'
        for k, (x, y, hx, hy) in enumerate((
            (PLATE_HALF - WALL, 0, WALL, PLATE_HALF), (-PLATE_HALF + WALL, 0, WALL, PLATE_HALF),
            (0, PLATE_HALF - WALL, PLATE_HALF - 2 * WALL, WALL), (0, -PLATE_HALF + WALL, PLATE_HALF - 2 * WALL, WALL),
        ))
    )
    return f'<body name="sorter" pos="0 0 -1">{plate}{walls}</body>'


def _prism_asset() -> str:
    """The prism's mesh, and MuJoCo's multi-point convex collisions: with one contact point a mesh's
    face resting on the table sinks into it."""
    corners = _prism_corners()
    vertices = " ".join(f"{x:.5f} {y:.5f} {z}" for z in (-SHAPE_H, SHAPE_H) for x, y in corners)
    return (f'<asset><mesh name="prism_mesh" vertex="{vertices}"/></asset>'
            '<option><flag multiccd="enable"/></option>')


class PlaceShapeInShapeSorter(ChoiceTask):
    name = "place_shape_in_shape_sorter"
    templates = (
        "drop the {shape} into the shape sorter", "lift the {shape} and let it fall into the sorter through its hole",
        "fit the {shape} through its hole in the shape sorter", "find the hole the {shape} fits and put it in",
    )
    argument = "shape"
    choices = SHAPES

    @classmethod
    def objects_xml(cls) -> str:
        return _prism_asset() + _sorter_xml() + "".join(_shape_xml(s) for s in SHAPES)

    def reset(self, scene, rng, variation):
        self.shape = SHAPES[variation]
        sorter = np.array([rng.uniform(0.62, 0.66), rng.uniform(-0.08, 0.08), TABLE_TOP_Z])
        sorter_yaw = rng.uniform(-0.3, 0.3)
        scene.set_fixed_body("sorter", sorter, z_quat(sorter_yaw))
        # redrawn until the open fingers around the named shape's grasp clear the other shapes and the sorter
        for _ in range(100):
            spots = sample_positions(rng, len(SHAPES), 0.08, region=((0.33, 0.45), (-0.22, 0.22)))
            yaws = rng.uniform(-np.pi, np.pi, len(SHAPES))
            fingers = _open_fingers(self.shape, spots[variation], yaws[variation])
            others = [p for k, p in enumerate(spots) if k != variation]
            in_sorter_frame = (fingers - sorter[:2]) @ rot_z(sorter_yaw)[:2, :2]
            if (all(np.linalg.norm(f - p) > FINGER_CLEAR for f in fingers for p in others)
                    and np.all(np.max(np.abs(in_sorter_frame), axis=1) > PLATE_HALF + FINGER_CLEAR - SHAPE_R)):
                break
        else:
            raise RuntimeError("no layout leaves room for the fingers")
        for shape, (x, y), yaw in zip(SHAPES, spots, yaws, strict=True):
            scene.set_free_body(_name(shape), [x, y, TABLE_TOP_Z + SHAPE_H], z_quat(yaw))
        return self.variation_args(variation)

    def _hole(self, scene) -> tuple[np.ndarray, float]:
        """The named shape's hole: centre (2,) on the table and yaw (radians)."""
        pos, quat = scene.body_pose("sorter")
        yaw = yaw_of(quat)
        x, y, hole_yaw = HOLES[self.shape]
        return pos[:2] + rot_z(yaw)[:2, :2] @ [x, y], yaw + hole_yaw

    def _yaws(self, shape_yaw: float, hole_yaw: float) -> tuple[float, float]:
        """Gripper yaw at the grasp and at the hole (radians): the fingers close along the shape's x
        axis (or the opposite way, the same grasp), and the turn between the two brings the shape to
        the hole's yaw modulo its symmetry; of these, the pair with the smaller largest |yaw|."""
        symmetry = SYMMETRY[self.shape]
        grasp0 = fold_angle(shape_yaw - np.pi / 2, np.pi)
        turn0 = 0.0 if symmetry == 0.0 else fold_angle(hole_yaw - shape_yaw, symmetry)
        step = symmetry or 2 * np.pi
        pairs = [(grasp0 + np.pi * i, grasp0 + np.pi * i + turn0 + step * j) for i in (-1, 0, 1) for j in (-1, 0, 1)]
        return min(pairs, key=lambda p: max(abs(p[0]), abs(p[1])))

    def expert(self, scene):
        pos, quat = scene.body_pose(_name(self.shape))
        shape_yaw = yaw_of(quat)
        hole, hole_yaw = self._hole(scene)
        g, f = self._yaws(shape_yaw, hole_yaw)
        grasp_offset = rot_z(shape_yaw)[:2, :2] @ GRASP[self.shape]
        grasp = np.r_[pos[:2] + grasp_offset, TABLE_TOP_Z + 2 * SHAPE_H - GRASP_DOWN]
        # carried, the shape turns with the hand by f - g about the grip site
        release = np.r_[hole + rot_z(f - g)[:2, :2] @ grasp_offset, TABLE_TOP_Z + SORTER_H + RELEASE_UP]
        q_hole = top_down_quat(f)
        return [
            *pick_keyposes(grasp, g, approach=0.1, lift=0.15),
            keypose(release + [0, 0, 0.07], q_hole, False),
            keypose(release, q_hole, False, ignore_collisions=True),
            keypose(release, q_hole, True, ignore_collisions=True),
            keypose(release + [0, 0, 0.08], q_hole, True, ignore_collisions=True),
        ]

    def success(self, scene) -> bool:
        pos = scene.body_pose(_name(self.shape))[0]
        sorter, quat = scene.body_pose("sorter")
        local = rot_z(yaw_of(quat)).T @ (pos - sorter)
        inside = np.all(np.abs(local[:2]) < PLATE_HALF - 2 * WALL)
        return bool(inside and local[2] < SORTER_H - 2 * PLATE_T - SHAPE_H)
