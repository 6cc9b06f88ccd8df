"""Open the named drawer (bottom / middle / top) of a cabinet placed at a random position and yaw:
a side grasp of the drawer's vertical handle (fingers closing horizontally, approaching pitched
down by ``PITCH``: the Panda cannot point its hand level this low and close), then pull along the
drawer's axis (articulated). 4 keyposes.

The cabinet (:func:`cabinet_xml`) and the handle grasp (:func:`handle_grasp`) are shared with
``put_item_in_drawer``, whose drawers are open-top trays."""

from __future__ import annotations

import numpy as np

from act3d.geometry import matrix_to_quat, quat_to_matrix
from act3d.sim.tasks.base import TABLE_TOP_Z, ChoiceTask, keypose, z_quat

NAMES = ("bottom", "middle", "top")
DEPTH, WIDTH, HEIGHT = 0.12, 0.14, 0.2  # cabinet half sizes
DRAWER_Z = (0.13, 0.23, 0.33)  # drawer centre heights above the table
HANDLE_OUT = 0.035  # handle axis in front of the drawer face
FLOOR_Z, FLOOR_T = -0.03, 0.003  # a drawer's floor: centre below the drawer's centre, half thickness
TRAY_WALL_T = 0.004  # half thickness of a tray drawer's side and back walls
OPENED = 0.1
PITCH = 0.7  # radians below horizontal of the approach direction
PULL = 0.13  # metres


def _drawer_xml(i: int, z: float, travel: float, frictionloss: float, tray_wall_top: float | None) -> str:
    """Drawer ``i`` centred ``z`` above the cabinet's base; see :func:`cabinet_xml`."""
    hx = -DEPTH - 0.01 - HANDLE_OUT
    friction = f' frictionloss="{frictionloss}"' if frictionloss else ""
    floor_collision = "" if tray_wall_top is not None else ' contype="0" conaffinity="0"'
    walls = ""
    if tray_wall_top is not None:
        half_h = (tray_wall_top - FLOOR_Z) / 2
        wz = FLOOR_Z + half_h
        side_y = WIDTH - 0.02 - TRAY_WALL_T
        walls = "".join(
            f'<geom name="drawer{i}_{n}" type="box" pos="{x:.4f} {y:.4f} {wz:.4f}" '
            f'size="{sx:.4f} {sy:.4f} {half_h:.4f}" rgba="0.7 0.55 0.38 1"/>'
            for n, x, y, sx, sy in (
                ("left", 0, side_y, DEPTH - 0.01, TRAY_WALL_T), ("right", 0, -side_y, DEPTH - 0.01, TRAY_WALL_T),
                ("back", DEPTH - 0.01 - TRAY_WALL_T, 0, TRAY_WALL_T, side_y),
            )
        )
    return (
        f'<body name="drawer{i}" pos="0 0 {z}">'
        f'<joint name="drawer{i}_joint" type="slide" axis="-1 0 0" range="0 {travel}" damping="5"{friction}/>'
        f'<geom name="drawer{i}_front" type="box" pos="{-DEPTH - 0.005} 0 0" size="0.005 {WIDTH - 0.01} 0.045" '
        f'rgba="0.75 0.6 0.4 1"/>'
        f'<geom name="drawer{i}_bottom" type="box" pos="0 0 {FLOOR_Z}" size="{DEPTH - 0.01} {WIDTH - 0.02} {FLOOR_T}" '
        f'rgba="0.6 0.45 0.3 1"{floor_collision}/>{walls}'
        f'<geom name="drawer{i}_handle" type="box" pos="{hx} 0 0" size="0.01 0.01 0.025" rgba="0.2 0.2 0.2 1" '
        f'friction="2 0.01 0.0001" condim="4"/>'
        f'<geom name="drawer{i}_post0" type="box" pos="{hx / 2 - DEPTH / 2 - 0.005} 0 0.02" '
        f'size="{(HANDLE_OUT + 0.01) / 2} 0.005 0.005" rgba="0.2 0.2 0.2 1"/>'
        f'<geom name="drawer{i}_post1" type="box" pos="{hx / 2 - DEPTH / 2 - 0.005} 0 -0.02" '
        f'size="{(HANDLE_OUT + 0.01) / 2} 0.005 0.005" rgba="0.2 0.2 0.2 1"/>'
        f"</body>"
    )


def cabinet_xml(travel: float = 0.2, frictionloss: float = 0.0, tray_wall_top: float | None = None) -> str:
    """MJCF of the cabinet body ``cabinet`` (a solid shell) with its three sliding drawers ``drawer0..2``
    (bottom to top; joints ``drawer<i>_joint``, opened along the cabinet's -x by up to ``travel``
    metres, with ``frictionloss`` newtons of dry friction). ``tray_wall_top`` None: a drawer is a
    front, a handle and a floor nothing collides with (open_drawer); a height (metres above the
    drawer's centre) makes it an open-top tray: a colliding floor and side and back walls up to that
    height, which holds an item where it sticks out of the shell."""
    drawers = "".join(_drawer_xml(i, z, travel, frictionloss, tray_wall_top) for i, z in enumerate(DRAWER_Z))
    cabinet = (
        f'<body name="cabinet" pos="0 0 -1">'
        f'<geom name="cabinet_shell" type="box" pos="0.005 0 {HEIGHT + 0.005}" size="{DEPTH} {WIDTH} {HEIGHT}" '
        f'rgba="0.55 0.4 0.3 1"/>{drawers}</body>'
    )
    excludes = "".join(f'<exclude body1="cabinet" body2="drawer{i}"/>' for i in range(len(NAMES)))
    return cabinet + f"<contact>{excludes}</contact>"


def handle_grasp(scene, drawer: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For drawer ``drawer``: the handle centre (3,), the drawer's inward axis (3,), the approach axis
    (3,; ``PITCH`` below horizontal along the inward axis) and the grasp quaternion (4,; fingers closing
    across the drawer)."""
    g = scene.data.geom(f"drawer{drawer}_handle")
    R_cab = quat_to_matrix(scene.body_pose("cabinet")[1])
    inward, across = R_cab[:, 0], R_cab[:, 1]
    approach = np.cos(PITCH) * inward - np.sin(PITCH) * np.array([0.0, 0.0, 1.0])
    R = np.stack([across, np.cross(approach, across), approach], axis=1)  # opening across, z along approach
    return g.xpos.copy(), inward, approach, matrix_to_quat(R)


class OpenDrawer(ChoiceTask):
    name = "open_drawer"
    templates = ("open the {drawer} drawer", "pull the {drawer} drawer open", "slide the {drawer} drawer out")
    argument = "drawer"
    choices = NAMES
    noun = "drawer"

    @classmethod
    def objects_xml(cls) -> str:
        return cabinet_xml()

    def reset(self, scene, rng, variation):
        self.drawer = variation
        pos = [rng.uniform(0.8, 0.86), rng.uniform(-0.15, 0.15), TABLE_TOP_Z]
        scene.set_fixed_body("cabinet", pos, z_quat(rng.uniform(-0.35, 0.35)))
        return self.variation_args(variation)

    def expert(self, scene):
        p, inward, approach, q = handle_grasp(scene, self.drawer)
        # pre-grasp where the pull will end: the approach is then the pull reversed, so the pull
        # stays on an arm configuration branch known to reach it
        return [
            keypose(p - PULL * inward, q, True),
            keypose(p + 0.003 * approach, q, True),
            keypose(p + 0.003 * approach, q, False),
            keypose(p - PULL * inward, q, False, ignore_collisions=True),
        ]

    def success(self, scene) -> bool:
        return bool(scene.joint_qpos(f"drawer{self.drawer}_joint") > OPENED)
