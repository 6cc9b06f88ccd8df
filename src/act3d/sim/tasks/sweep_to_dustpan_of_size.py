"""RLBench's sweep_to_dustpan_of_size (PerAct's suite): a broom, five dirt particles and two dustpans,
a tall one and a short one, on the table; sweep the dirt into the dustpan of the named size.
Variations (2, RLBench's): the tall or the short dustpan. Success (RLBench's: every particle inside
the named dustpan's success volume): every particle's centre lies over that dustpan's floor, between
its walls.

Built from primitives: the broom is a handle (grasped from above, across) with a flat head at one
end; the dirt is five 16 mm cubes (5 g each; they slide, they do not roll); a dustpan is a shallow
ramp up to a 4 mm floor walled at the back and sides (the tall one: 7 cm walls and an upright
handle; the short one: 2.5 cm walls and a stub of a handle at the back).

Adapted from RLBench, whose scene gives each dustpan a fixed place (one sweep path per size): here
the dirt starts in one compact cluster and the two dustpans stand on its far side, 0.8 rad either
side of a random heading, each facing it, the tall one's side drawn per episode, so that one
straight sweep along the named dustpan's axis, inside the arm's reach, brings all the dirt in. The
broom lies to one side, its head ahead and a little outwards.

Keyposes (7): above the handle, down, close, lift (a top-down pick); over the start of the sweep
with the broom turned to the dustpan's axis, its head behind the dirt; down, the broom 8 mm above
the table; the sweep along the axis until the head's face is 4 cm past the ramp's top
(ignore_collisions, as on RLBench's sweeping waypoints)."""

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
    sample_positions,
    top_down_quat,
    yaw_of,
    z_quat,
)

SIZES = ("tall", "short")
N_DIRT = 5
DIRT_HALF = 0.008  # half size of a dirt cube, metres
DIRT_SPACING = 0.024  # least distance between two particles' centres (more than a cube's diagonal)
CLUSTER = 0.035  # particles' centres lie within this of the cluster's centre (along x and y)

# the broom, in its frame: x along the handle towards the head, z up from the table
HANDLE = (0.11, 0.008, 0.012)  # half sizes of the handle (centred on the body's origin in x and y)
HEAD = (0.012, 0.06, 0.016)  # half sizes of the head (its wide face across the sweep)
HEAD_X = HANDLE[0] + HEAD[0]  # the head's centre
GRASP_X = -0.01  # where the fingers close on the handle
GRASP_Z = 0.020  # grip site above the table when grasping (the handle's top is at 0.024)
CLEARANCE = 0.008  # the broom is held this far above the table while sweeping

# a dustpan, in its frame: x from the foot of its ramp into the pan, z up from the table
RAMP = 0.03  # length of the ramp
LIP = 0.004  # height of the floor (the ramp's top)
DEPTH = 0.09  # length of the floor
INNER = 0.08  # half width inside the walls
WALL = 0.004  # half thickness of a wall
WALL_H = {"tall": 0.07, "short": 0.025}  # wall heights
SPREAD = 0.8  # the dustpans' axes are this far (radians) either side of the heading
MOUTH = 0.11  # from the cluster's centre to a ramp's foot

GAP = 0.01  # between the head and the nearest particle at the start of the sweep
PUSH_IN = 0.04  # the sweep ends with the head's face this far past the ramp's top
LIFT = 0.1  # the broom is carried this high
#: the broom's head and the dustpans set the friction of their contacts (their priority is higher than the
#: dirt's): the dirt slides along the head and up the ramp instead of wedging under the head
SLIPPERY = 'friction="0.2 0.005 0.0001" priority="1"'


def _broom_xml() -> str:
    hx, hy, hz = HANDLE
    bx, by, bz = HEAD
    return (
        f'<body name="broom" pos="0 0 -1"><freejoint/>'
        f'<geom name="broom_handle" type="box" pos="0 0 {hz}" size="{hx} {hy} {hz}" mass="0.03" '
        f'rgba="0.55 0.35 0.15 1" friction="1 0.005 0.0001" condim="4"/>'
        f'<geom name="broom_head" type="box" pos="{HEAD_X} 0 {bz}" size="{bx} {by} {bz}" mass="0.015" '
        f'rgba="0.85 0.7 0.3 1" {SLIPPERY}/></body>'
    )


def _dustpan_xml(size: str) -> str:
    slope = np.arctan2(LIP, RAMP)
    t = 0.002  # half thickness of the ramp's plate
    # a plate whose top face rises from the table at x = 0 to the floor at x = RAMP
    ramp_c = np.array([RAMP / 2, 0.0, LIP / 2]) - t * np.array([-np.sin(slope), 0.0, np.cos(slope)])
    ramp_quat = f"{np.cos(-slope / 2):.6f} 0 {np.sin(-slope / 2):.6f} 0"
    h = WALL_H[size]
    back = RAMP + DEPTH + WALL
    rgba = f'rgba="0.25 0.45 0.7 1" {SLIPPERY}'
    geoms = [
        f'<geom name="dustpan_{size}_ramp" type="box" pos="{ramp_c[0]:.5f} 0 {ramp_c[2]:.5f}" quat="{ramp_quat}" '
        f'size="{RAMP / 2 / np.cos(slope):.5f} {INNER} {t}" {rgba}/>',
        f'<geom name="dustpan_{size}_floor" type="box" pos="{RAMP + DEPTH / 2} 0 {LIP / 2}" '
        f'size="{DEPTH / 2} {INNER} {LIP / 2}" {rgba}/>',
        f'<geom name="dustpan_{size}_back" type="box" pos="{back} 0 {h / 2}" size="{WALL} {INNER + 2 * WALL} {h / 2}" '
        f'{rgba}/>',
    ] + [
        f'<geom name="dustpan_{size}_side{i}" type="box" pos="{RAMP + DEPTH / 2} {s * (INNER + WALL)} {h / 2}" '
        f'size="{DEPTH / 2} {WALL} {h / 2}" {rgba}/>'
        for i, s in enumerate((-1, 1))
    ]
    if size == "tall":  # an upright handle behind the back wall
        geoms.append(f'<geom name="dustpan_tall_handle" type="cylinder" pos="{back + WALL + 0.008} 0 0.1" '
                     f'size="0.008 0.1" {rgba}/>')
    else:  # a stub of a handle sticking out backwards
        geoms.append(f'<geom name="dustpan_short_handle" type="cylinder" pos="{back + WALL + 0.03} 0 0.012" '
                     f'size="0.008 0.03" euler="0 {np.pi / 2:.5f} 0" {rgba}/>')
    return f'<body name="dustpan_{size}" pos="0 0 -1">{"".join(geoms)}</body>'


class SweepToDustpanOfSize(ChoiceTask):
    name = "sweep_to_dustpan_of_size"
    templates = (
        "sweep the dirt into the {size} dustpan",
        "brush the dirt onto the {size} dustpan",
        "pick up the broom and push the dirt into the {size} dustpan",
        "clear the dirt off the table into the {size} pan",
    )
    argument = "size"
    choices = SIZES

    @classmethod
    def objects_xml(cls) -> str:
        dirt = "".join(box_body(f"dirt{i}", DIRT_HALF, rgba=(0.35, 0.25, 0.15, 1), mass=0.005) for i in range(N_DIRT))
        return _broom_xml() + "".join(_dustpan_xml(s) for s in SIZES) + dirt

    def reset(self, scene, rng, variation):
        self.size = SIZES[variation]
        centre = np.array([rng.uniform(0.47, 0.53), rng.uniform(-0.04, 0.04)])
        heading = rng.uniform(-0.15, 0.15)
        tall_side = rng.choice([-1.0, 1.0])
        for size, side in (("tall", tall_side), ("short", -tall_side)):
            axis = heading + side * SPREAD
            foot = centre + MOUTH * np.array([np.cos(axis), np.sin(axis)])
            scene.set_fixed_body(f"dustpan_{size}", [foot[0], foot[1], TABLE_TOP_Z], z_quat(axis))
        region = ((centre[0] - CLUSTER, centre[0] + CLUSTER), (centre[1] - CLUSTER, centre[1] + CLUSTER))
        for i, p in enumerate(sample_positions(rng, N_DIRT, DIRT_SPACING, region=region)):
            scene.set_free_body(f"dirt{i}", [p[0], p[1], self.on_table(DIRT_HALF)], z_quat(rng.uniform(-np.pi, np.pi)))
        side = rng.choice([-1.0, 1.0])  # the broom's side; its head points ahead and a little outwards
        broom = [rng.uniform(0.30, 0.35), side * rng.uniform(0.18, 0.21), TABLE_TOP_Z]
        scene.set_free_body("broom", broom, z_quat(side * rng.uniform(-0.05, 0.3)))
        return self.variation_args(variation)

    def _in_pan(self, scene, point: np.ndarray) -> np.ndarray:
        """``point`` (3,) in the named dustpan's frame (x from its ramp's foot into the pan)."""
        p, q = scene.body_pose(f"dustpan_{self.size}")
        return quat_to_matrix(q).T @ (np.asarray(point) - p)

    def expert(self, scene):
        broom, broom_quat = scene.body_pose("broom")
        handle_yaw = yaw_of(broom_quat)
        along = np.array([np.cos(handle_yaw), np.sin(handle_yaw), 0.0])
        grasp = np.r_[(broom + GRASP_X * along)[:2], TABLE_TOP_Z + GRASP_Z]
        grasp_yaw = fold_angle(handle_yaw, np.pi)  # fingers close across the handle
        pan, pan_quat = scene.body_pose(f"dustpan_{self.size}")
        axis = yaw_of(pan_quat)
        sweep_yaw = grasp_yaw + fold_angle(axis - handle_yaw, 2 * np.pi)  # the head towards the dustpan
        d = np.array([np.cos(axis), np.sin(axis), 0.0])
        rearmost = min(self._in_pan(scene, scene.body_pose(f"dirt{i}")[0])[0] for i in range(N_DIRT))
        head_start = rearmost - np.sqrt(2) * DIRT_HALF - GAP - HEAD[0]  # head centres along the axis
        head_end = RAMP + PUSH_IN - HEAD[0]
        to_grip = HEAD_X - GRASP_X  # from the grip back to the head's centre
        z = TABLE_TOP_Z + GRASP_Z + CLEARANCE
        start = np.r_[pan[:2], z] + (head_start - to_grip) * d
        end = np.r_[pan[:2], z] + (head_end - to_grip) * d
        q = top_down_quat(sweep_yaw)
        return pick_keyposes(grasp, grasp_yaw, approach=LIFT, lift=LIFT) + [
            keypose(start + [0, 0, 0.06], q, False),
            keypose(start, q, False),
            keypose(end, q, False, ignore_collisions=True),
        ]

    def success(self, scene) -> bool:
        for i in range(N_DIRT):
            x, y, z = self._in_pan(scene, scene.body_pose(f"dirt{i}")[0])
            if not (RAMP <= x <= RAMP + DEPTH and abs(y) <= INNER and z <= WALL_H[self.size]):
                return False
        return True
