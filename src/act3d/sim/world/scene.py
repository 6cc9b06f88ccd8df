"""The table-top scene: robosuite's Panda (with its gripper and mount) and table, shifted so that
the MuJoCo world frame *is* the robot base frame, plus four cameras and a task's objects.

The model is compiled once per task; episodes only move objects and recolour geoms.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from functools import lru_cache

import mujoco
import numpy as np

from act3d.geometry import quat_wxyz_to_xyzw
from act3d.sim.world.cameras import DEFAULT_CAMERAS, CameraSpec, camera_xml
from act3d.sim.world.render_quality import (
    DEFAULT_RENDER_QUALITY,
    apply_to_model,
    decimate_visual_meshes,
    render_quality,
)

ARM_JOINTS = tuple(f"robot0_joint{i}" for i in range(1, 8))
ARM_ACTUATORS = tuple(f"robot0_torq_j{i}" for i in range(1, 8))
FINGER_JOINTS = ("gripper0_finger_joint1", "gripper0_finger_joint2")
FINGER_ACTUATORS = ("gripper0_gripper_finger_joint1", "gripper0_gripper_finger_joint2")
GRIP_SITE = "gripper0_grip_site"
#: robosuite's Panda rest configuration (radians).
HOME_QPOS = np.array([0.0, np.pi / 16.0, 0.0, -np.pi / 2.0 - np.pi / 3.0, 0.0, np.pi - 0.2, np.pi / 4])
#: finger actuator targets (metres): open, closed.
FINGER_OPEN = np.array([0.04, -0.04])
FINGER_CLOSED = np.array([0.0, 0.0])

TABLE_SIZE = (0.8, 1.0, 0.05)
#: geom group of robot collision meshes, not rendered.
HIDDEN_GEOM_GROUP = 3
#: where robosuite puts the Panda's base for this table (its mount sets the height).
ROBOT_BASE_IN_ROBOSUITE = np.array([-0.16 - TABLE_SIZE[0] / 2, 0.0, 0.912])
#: table top height and centre in the world (= robot base) frame, metres.
TABLE_TOP_Z = 0.8 - ROBOT_BASE_IN_ROBOSUITE[2]
TABLE_CENTER = np.array([-ROBOT_BASE_IN_ROBOSUITE[0], 0.0, TABLE_TOP_Z])


@lru_cache(maxsize=1)
def _robosuite_world_xml() -> str:
    """robosuite's Panda + mount + table as one MJCF string (absolute asset paths)."""
    logger = logging.getLogger("robosuite_logs")  # its import warns about optional extras we do not use
    logger.disabled = True
    try:
        import robosuite.macros as macros
    finally:
        logger.disabled = False

    macros.IMAGE_CONVENTION = "opencv"
    from robosuite.models.arenas import TableArena
    from robosuite.models.bases import robot_base_factory
    from robosuite.models.grippers import gripper_factory
    from robosuite.models.robots import Panda
    from robosuite.models.world import MujocoWorldBase

    world = MujocoWorldBase()
    robot = Panda()
    robot.add_gripper(gripper_factory("PandaGripper"))
    robot.add_base(robot_base_factory(robot.default_base))
    robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_SIZE[0]))  # z comes from the mount
    world.merge(TableArena(table_full_size=TABLE_SIZE, table_offset=(0, 0, 0.8)))
    world.merge(robot)
    return world.get_xml()


def build_model(
    objects_xml: str = "", cameras: tuple[CameraSpec, ...] = DEFAULT_CAMERAS, max_render_size: int = 512,
    quality: str = DEFAULT_RENDER_QUALITY,
) -> mujoco.MjModel:
    """Compile the scene with ``objects_xml``: ``<body>`` elements (world coordinates) go into the
    worldbody, anything else (e.g. a ``<contact>`` block of exclusions) at the top level. Cameras
    follow ``cameras``; ``max_render_size`` sizes the offscreen framebuffer (pixels); ``quality``
    names a :mod:`act3d.sim.world.render_quality` preset (it changes only what is drawn, never the physics)."""
    preset = render_quality(quality)
    root = ET.fromstring(_robosuite_world_xml())
    if preset.mesh_face_fraction is not None:
        decimate_visual_meshes(root, preset.mesh_face_fraction)
    worldbody = root.find("worldbody")
    shifted = ET.Element("body", name="robosuite_frame", pos=" ".join(str(-v) for v in ROBOT_BASE_IN_ROBOSUITE))
    for child in list(worldbody):
        worldbody.remove(child)
        if child.tag == "camera" or child.get("mocap") == "true":
            continue  # robosuite's own viewpoints and IK targets are not part of this benchmark
        shifted.append(child)
    worldbody.append(shifted)
    for spec in cameras:
        parent = worldbody if spec.parent is None else root.find(f".//body[@name='{spec.parent}']")
        if parent is None:
            raise ValueError(f"camera {spec.name!r}: parent body {spec.parent!r} not in the scene")
        parent.append(ET.fromstring(camera_xml(spec)))
    for eye_cam in root.findall(".//camera[@name='robot0_eye_in_hand']"):
        for body in root.iter("body"):
            if eye_cam in list(body):
                body.remove(eye_cam)
    extra = ET.fromstring(f"<extra>{objects_xml}</extra>")
    for child in extra:
        if child.tag == "body":
            worldbody.append(child)
        else:
            root.append(child)
    visual = root.find("visual")
    if visual is None:
        visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth=str(max_render_size), offheight=str(max_render_size))
    model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    # robosuite turns on air drag; with its gripper's oversized inertias that is a large torque on the
    # wrist which a joint controller would have to fight. No air here.
    model.opt.density = 0.0
    model.opt.viscosity = 0.0
    apply_to_model(model, preset)
    # robosuite draws its robot's collision meshes in group 0; task objects live there too (only
    # group 0 carries inertia), so move the robot's collision geoms to a hidden group.
    for g in range(model.ngeom):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g]) or ""
        if model.geom_group[g] == 0 and body.startswith(("robot0_", "gripper0_", "fixed_mount0_")):
            model.geom_group[g] = HIDDEN_GEOM_GROUP
    return model


@lru_cache(maxsize=1)
def robot_model() -> mujoco.MjModel:
    """The scene without objects (the robot on its table), compiled once: for kinematics alone, such as
    the planner's IK. Read-only; its joints are the arm's and the fingers'."""
    return build_model("")


def _ids(model, kind, names) -> np.ndarray:
    """Ids (n,) of the named objects of ``kind`` (a ``mujoco.mjtObj``); a missing name raises."""
    out = []
    for n in names:
        i = mujoco.mj_name2id(model, kind, n)
        if i < 0:
            raise ValueError(f"{n!r} not found in the model")
        out.append(i)
    return np.array(out)


def joint_ids(model: mujoco.MjModel, names) -> np.ndarray:
    """Ids (n,) of the named joints (index ``jnt_qposadr`` / ``jnt_range`` with them)."""
    return _ids(model, mujoco.mjtObj.mjOBJ_JOINT, names)


class Scene:
    """A compiled model with its MjData and the robot's indices.

    Arm state is (7,) radians; the end effector is robosuite's grip site (between the fingertips,
    z along the fingers).
    """

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)
        arm_joints = joint_ids(model, ARM_JOINTS)
        finger_joints = joint_ids(model, FINGER_JOINTS)
        self.arm_qpos = model.jnt_qposadr[arm_joints]
        self.arm_dof = model.jnt_dofadr[arm_joints]
        self.finger_qpos = model.jnt_qposadr[finger_joints]
        self.finger_dof = model.jnt_dofadr[finger_joints]
        self.arm_actuators = _ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, ARM_ACTUATORS)
        self.finger_actuators = _ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, FINGER_ACTUATORS)
        self.arm_limits = model.jnt_range[arm_joints].copy()
        self.grip_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
        robot_bodies = {
            b for b in range(model.nbody)
            if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "").startswith(("robot0_", "gripper0_"))
        }
        self.robot_geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in robot_bodies])
        self.gripper_geoms = np.array([
            g for g in self.robot_geoms
            if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g]) or "").startswith("gripper0_")
        ])
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION

    # -- state ----------------------------------------------------------------------------------
    def reset_robot(self, qpos: np.ndarray = HOME_QPOS) -> None:
        """Reset all dynamics, put the arm at ``qpos`` (7,), open the gripper."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.arm_qpos] = qpos
        self.data.qpos[self.finger_qpos] = FINGER_OPEN
        self.data.ctrl[self.finger_actuators] = FINGER_OPEN
        mujoco.mj_forward(self.model, self.data)

    def get_state(self) -> np.ndarray:
        """Flat simulator state (time, qpos, qvel, act, ctrl, ...) for :meth:`set_state`."""
        state = np.empty(mujoco.mj_stateSize(self.model, self._state_spec))
        mujoco.mj_getState(self.model, self.data, state, self._state_spec)
        return state

    def set_state(self, state: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, state, self._state_spec)
        mujoco.mj_forward(self.model, self.data)

    # -- robot ----------------------------------------------------------------------------------
    def arm_q(self) -> np.ndarray:
        return self.data.qpos[self.arm_qpos].copy()

    def arm_qd(self) -> np.ndarray:
        return self.data.qvel[self.arm_dof].copy()

    def ee_pose(self, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Grip-site position (3,) metres and orientation (4,) xyzw."""
        d = self.data if data is None else data
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[self.grip_site])
        return d.site_xpos[self.grip_site].copy(), quat_wxyz_to_xyzw(quat)

    def finger_opening(self) -> float:
        """Distance between the fingers, metres (0.08 fully open)."""
        q = self.data.qpos[self.finger_qpos]
        return float(q[0] - q[1])

    # -- objects --------------------------------------------------------------------------------
    def body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise ValueError(f"body {name!r} not in the scene")
        return i

    def subtree_geoms(self, body: str) -> list[int]:
        """Ids of the geoms of ``body`` and of every body below it."""
        m, root = self.model, self.body_id(body)
        geoms = []
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            while b not in (root, 0):
                b = int(m.body_parentid[b])
            if b == root:
                geoms.append(g)
        return geoms

    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and orientation (4,) xyzw of body ``name``."""
        b = self.data.body(name)
        return b.xpos.copy(), quat_wxyz_to_xyzw(b.xquat.copy())

    def set_free_body(self, name: str, position: np.ndarray, quat_xyzw: np.ndarray) -> None:
        """Place a body with a free joint (call :meth:`forward` afterwards)."""
        jnt = self.model.body_jntadr[self.body_id(name)]
        adr = self.model.jnt_qposadr[jnt]
        q = np.asarray(quat_xyzw, dtype=np.float64)
        self.data.qpos[adr:adr + 3] = position
        self.data.qpos[adr + 3:adr + 7] = [q[3], q[0], q[1], q[2]]
        self.data.qvel[self.model.jnt_dofadr[jnt]:self.model.jnt_dofadr[jnt] + 6] = 0.0

    def set_fixed_body(self, name: str, position: np.ndarray, quat_xyzw: np.ndarray) -> None:
        """Move a body without a free joint (e.g. a cabinet) by editing the model."""
        b = self.body_id(name)
        q = np.asarray(quat_xyzw, dtype=np.float64)
        self.model.body_pos[b] = position
        self.model.body_quat[b] = [q[3], q[0], q[1], q[2]]

    def set_geom_rgba(self, geom: str, rgba) -> None:
        self.model.geom_rgba[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, geom)] = rgba

    def joint_qpos(self, name: str) -> float:
        return float(self.data.joint(name).qpos[0])

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)
