"""The four RLBench-named RGB-D cameras: definitions, perturbation, and rendering into the
project's conventions (K in pixels, T_world_camera in OpenCV axes, depth in metres).

MuJoCo cameras look along their -z axis with y up; OpenCV cameras look along +z with y down, so
``R_opencv = R_mujoco @ diag(1, -1, -1)`` (the same matrix converts back).
"""

from __future__ import annotations

import atexit
import weakref
from dataclasses import dataclass, replace

# Mesa's software OpenGL (llvmpipe) and Triton (imported by torch._dynamo, e.g. when transformers loads
# a text encoder) each carry an LLVM; loading Triton's after an EGL context exists crashes the process.
# Loading it before MuJoCo, which every act3d renderer goes through here, makes any later import order safe
# (tests/test_sim_render_order.py).
try:
    import triton  # noqa: F401
except ImportError:
    pass

import mujoco  # noqa: E402
import numpy as np

from act3d.geometry import intrinsics_from_fovy, look_at
from act3d.types import CameraObservation

CAMERA_NAMES = ("front", "left_shoulder", "right_shoulder", "wrist")
FLIP_YZ = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraSpec:
    """One camera. ``eye``/``target`` (3,) metres in the parent body's frame; ``parent`` is ``None``
    for a fixed world camera or a MuJoCo body name (the wrist camera rides on the hand).
    ``fovy`` in degrees."""

    name: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fovy: float
    parent: str | None = None
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def pose_opencv(self) -> np.ndarray:
        """(4, 4) camera-to-parent transform, OpenCV axes."""
        return look_at(np.array(self.eye), np.array(self.target), np.array(self.up))


HAND_BODY = "gripper0_right_gripper"

#: RLBench-like viewpoints around the table (robot base at the origin, table top at z = -0.112).
DEFAULT_CAMERAS: tuple[CameraSpec, ...] = (
    CameraSpec("front", (1.45, 0.0, 0.45), (0.5, 0.0, -0.12), 45.0),
    CameraSpec("left_shoulder", (0.05, 0.55, 0.45), (0.55, 0.0, -0.12), 50.0),
    CameraSpec("right_shoulder", (0.05, -0.55, 0.45), (0.55, 0.0, -0.12), 50.0),
    # In the hand frame, z points along the fingers: look along z from above the palm.
    CameraSpec("wrist", (0.06, 0.0, 0.0), (0.06, 0.0, 1.0), 70.0, parent=HAND_BODY, up=(1.0, 0.0, 0.0)),
)


def camera_xml(spec: CameraSpec) -> str:
    """A ``<camera>`` element placing ``spec`` in MuJoCo's axes."""
    T = spec.pose_opencv()
    R = T[:3, :3] @ FLIP_YZ  # MuJoCo camera axes
    xyaxes = " ".join(f"{v:.6f}" for v in np.concatenate([R[:, 0], R[:, 1]]))
    pos = " ".join(f"{v:.6f}" for v in T[:3, 3])
    return f'<camera name="{spec.name}" mode="fixed" pos="{pos}" xyaxes="{xyaxes}" fovy="{spec.fovy}"/>'


def perturb_cameras(
    specs: tuple[CameraSpec, ...], rng: np.random.Generator, position_std: float = 0.05,
    target_std: float = 0.03, fixed_only: bool = True,
) -> tuple[CameraSpec, ...]:
    """Randomly moved copies of ``specs``: Gaussian offsets (metres) of the eye and look-at target.
    The wrist camera (rigidly mounted) is left alone unless ``fixed_only`` is False."""
    out = []
    for s in specs:
        if s.parent is not None and fixed_only:
            out.append(s)
            continue
        eye = np.array(s.eye) + rng.normal(0.0, position_std, 3)
        target = np.array(s.target) + rng.normal(0.0, target_std, 3)
        out.append(replace(s, eye=tuple(eye.tolist()), target=tuple(target.tolist())))
    return tuple(out)


#: x, y (metres) of the vertical axis that :func:`swing_cameras` turns the fixed cameras about: the workspace
#: centre (the default fixed cameras look at points within 5 cm of it)
SWING_AXIS_XY = (0.5, 0.0)


def swing_cameras(
    specs: tuple[CameraSpec, ...], rng: np.random.Generator, degrees: float, lift: float = 0.0,
    axis_xy: tuple[float, float] = SWING_AXIS_XY,
) -> tuple[CameraSpec, ...]:
    """Copies of ``specs`` with every fixed camera turned about the vertical axis through ``axis_xy`` by
    ``+degrees`` or ``-degrees`` (the sign drawn from ``rng``, one per camera, in order) and its eye raised by
    ``lift`` metres. Eye and look-at target turn together, so each camera keeps looking at the workspace.
    Cameras mounted on a body (the wrist camera) are left as they are."""
    out = []
    centre = np.array([axis_xy[0], axis_xy[1], 0.0])
    for s in specs:
        if s.parent is not None:
            out.append(s)
            continue
        a = np.deg2rad(degrees) * (1.0 if rng.random() < 0.5 else -1.0)
        turn = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        eye = turn @ (np.array(s.eye) - centre) + centre + np.array([0.0, 0.0, lift])
        target = turn @ (np.array(s.target) - centre) + centre
        out.append(replace(s, eye=tuple(eye.tolist()), target=tuple(target.tolist())))
    return tuple(out)


def set_camera_pose(model: mujoco.MjModel, spec: CameraSpec) -> None:
    """Move camera ``spec.name`` in a compiled model to ``spec``'s pose (relative to its parent)."""
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, spec.name)
    if cid < 0:
        raise ValueError(f"camera {spec.name!r} not in the model")
    T = spec.pose_opencv()
    R = T[:3, :3] @ FLIP_YZ
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, R.reshape(-1))
    model.cam_pos[cid] = T[:3, 3]
    model.cam_quat[cid] = quat
    model.cam_fovy[cid] = spec.fovy


def intrinsics(model: mujoco.MjModel, name: str, width: int, height: int) -> np.ndarray:
    """(3, 3) pinhole intrinsics of camera ``name`` at ``width`` x ``height`` pixels."""
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    return intrinsics_from_fovy(float(model.cam_fovy[cid]), width, height)


def extrinsics(data: mujoco.MjData, name: str) -> np.ndarray:
    """(4, 4) T_world_camera (camera-to-world, OpenCV axes) of camera ``name`` in the current state."""
    cam = data.camera(name)
    T = np.eye(4)
    T[:3, :3] = cam.xmat.reshape(3, 3) @ FLIP_YZ
    T[:3, 3] = cam.xpos
    return T


def zbuffer_to_depth(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """MuJoCo's reversed-Z depth buffer (``mjDEPTH_ZEROFAR``: 1 at the near plane, 0 at the far one)
    -> (H, W) float32 metres along the camera axis; the far plane (nothing hit) becomes 0 = invalid."""
    f, n = np.float32(far), np.float32(near)
    c = np.float32(-0.5) * (-(f + n) / (f - n)) - np.float32(0.5)  # OpenGL projection, reversed Z
    d = np.float32(-0.5) * (-(np.float32(2) * f * n) / (f - n))
    z = np.asarray(zbuffer, dtype=np.float64)
    with np.errstate(divide="ignore"):
        depth = (float(d) / (z + float(c))).astype(np.float32)
    depth[(z <= 0) | ~np.isfinite(depth) | (depth >= 0.999 * far)] = 0.0
    return depth


_LIVE: weakref.WeakSet = weakref.WeakSet()


def _close_all() -> None:
    for r in list(_LIVE):
        r.close()


class CameraRenderer:
    """Renders every camera of a model as :class:`CameraObservation` (rgb (H, W, 3) uint8,
    depth (H, W) float32 metres, K (3, 3), T_world_camera (4, 4)); one pass per camera reads both
    colour and depth. Robot collision meshes (geom group 3) and sites are not drawn."""

    def __init__(self, model: mujoco.MjModel, names=CAMERA_NAMES, width: int = 128, height: int = 128):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image size {width}x{height} exceeds the offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight} (build_model(max_render_size=...))"
            )
        self.model, self.names, self.width, self.height = model, tuple(names), width, height
        self._cam_ids = {}
        for n in self.names:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, n)
            if cid < 0:
                raise ValueError(f"camera {n!r} not in the model")
            self._cam_ids[n] = cid
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=10000)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = [1, 1, 1, 0, 0, 0]  # group 3: robot collision meshes
        self._option.sitegroup[:] = 0
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        if not _LIVE:
            # registered after MuJoCo's EGL set-up, so it runs first at exit: contexts are freed
            # before the display they belong to is terminated
            atexit.unregister(_close_all)
            atexit.register(_close_all)
        _LIVE.add(self)

    def render(self, data: mujoco.MjData) -> dict[str, CameraObservation]:
        """Render every camera at ``data``'s state (images upright, row 0 at the top)."""
        if self._ctx is None:
            raise RuntimeError("render called after close")
        self._gl.make_current()
        extent = self.model.stat.extent
        near, far = self.model.vis.map.znear * extent, self.model.vis.map.zfar * extent
        out = {}
        for name, cid in self._cam_ids.items():
            self._camera.fixedcamid = cid
            mujoco.mjv_updateScene(
                self.model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
            )
            mujoco.mjr_render(self._rect, self._scene, self._ctx)
            rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
            z = np.empty((self.height, self.width), dtype=np.float32)
            mujoco.mjr_readPixels(rgb, z, self._rect, self._ctx)
            out[name] = CameraObservation(
                rgb=np.ascontiguousarray(np.flipud(rgb)), depth=zbuffer_to_depth(np.flipud(z), near, far),
                intrinsics=intrinsics(self.model, name, self.width, self.height), extrinsics=extrinsics(data, name),
            )
        return out

    def close(self) -> None:
        if self._ctx is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
            self._gl.free()
