"""What one demonstration is, in memory and on disk, and the checks that keep it honest.

A :class:`Demo` holds T control steps of proprioception and F stored image frames per camera
(``frame_indices`` says which control step each stored frame belongs to). Conventions are those of
:mod:`act3d.geometry`: metres, xyzw quaternions, ``T_world_camera`` extrinsics in OpenCV camera axes,
depth float32 metres with 0 / non-finite = invalid.

On disk (see :mod:`act3d.data.store`) one HDF5 file holds ``data/demo_<i>`` groups; :data:`KEYS` is
the table of every key in a demo group, and :func:`key_table_markdown` renders it for the README.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from act3d import geometry
from act3d.errors import DataError

FORMAT_NAME = "act3d-demos"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Key:
    """One entry of a demo group: ``path`` (``{cam}`` = camera name), symbolic ``shape``, dtype, unit."""

    path: str
    shape: tuple[str, ...]
    dtype: str
    unit: str
    description: str
    kind: str = "dataset"  # "dataset" or "attr"


# Symbols: T control steps, F stored frames, K keyposes, J joints, H x W image size.
KEYS: tuple[Key, ...] = (
    Key("task", (), "str", "-", "task name", "attr"),
    Key("variation", (), "int", "-", "variation id", "attr"),
    Key("instructions", (), "JSON list[str]", "-", "one or more language instructions", "attr"),
    Key("cameras", (), "JSON list[str]", "-", "camera names, in storage order", "attr"),
    Key("metadata", (), "JSON dict", "-", "free-form: seed, success, source, ...", "attr"),
    Key("obs/ee_position", ("T", "3"), "float64", "m", "end-effector position, world frame"),
    Key("obs/ee_quat", ("T", "4"), "float64", "xyzw", "end-effector orientation, unit quaternion"),
    Key("obs/gripper_open", ("T",), "float32", "1/0", "1 = open, 0 = closed"),
    Key("obs/joint_positions", ("T", "J"), "float64", "rad", "arm joint positions"),
    Key("obs/joint_velocities", ("T", "J"), "float64", "rad/s", "arm joint velocities"),
    Key("obs/ignore_collisions", ("T",), "float32", "1/0", "1 = planner may accept contacts"),
    Key("frame_indices", ("F",), "int64", "step", "control step of each stored frame, increasing"),
    Key("keypose_indices", ("K",), "int64", "step", "control steps that are keyposes, increasing"),
    Key("obs/{cam}_rgb", ("F", "H", "W", "3"), "uint8", "-", "colour image (gzip)"),
    Key("obs/{cam}_depth", ("F", "H", "W"), "float32", "m", "z-depth; 0 / non-finite = invalid (gzip)"),
    Key("obs/{cam}_intrinsics", ("F", "3", "3"), "float64", "px", "pinhole K"),
    Key("obs/{cam}_extrinsics", ("F", "4", "4"), "float64", "m", "T_world_camera, OpenCV axes"),
)

# Demo attribute name -> on-disk dataset path, for the per-step arrays and the index arrays.
STEP_FIELDS = {
    "ee_position": "obs/ee_position",
    "ee_quat": "obs/ee_quat",
    "gripper_open": "obs/gripper_open",
    "joint_positions": "obs/joint_positions",
    "joint_velocities": "obs/joint_velocities",
    "ignore_collisions": "obs/ignore_collisions",
}
INDEX_FIELDS = {"frame_indices": "frame_indices", "keypose_indices": "keypose_indices"}
CAMERA_FIELDS = ("rgb", "depth", "intrinsics", "extrinsics")


def camera_key(camera: str, name: str) -> str:
    """On-disk path of one camera array, e.g. ``obs/front_rgb``."""
    return f"obs/{camera}_{name}"


def key_spec(path: str) -> Key:
    """The :data:`KEYS` entry for a (templated) path such as ``obs/{cam}_rgb``."""
    for k in KEYS:
        if k.path == path:
            return k
    raise KeyError(path)


def key_table_markdown() -> str:
    """Markdown table of every key in a ``data/demo_<i>`` group (for the README)."""
    rows = ["| key | kind | shape | dtype | unit | meaning |", "|---|---|---|---|---|---|"]
    for k in KEYS:
        shape = "(" + ", ".join(k.shape) + ("," if len(k.shape) == 1 else "") + ")" if k.shape else "-"
        rows.append(f"| `{k.path}` | {k.kind} | {shape} | {k.dtype} | {k.unit} | {k.description} |")
    return "\n".join(rows)


@dataclass
class CameraFrames:
    """The F stored frames of one camera.

    rgb: (F, H, W, 3) uint8. depth: (F, H, W) float32 metres. intrinsics: (F, 3, 3) float64 pixels.
    extrinsics: (F, 4, 4) float64 T_world_camera (camera-to-world, OpenCV axes).
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    extrinsics: np.ndarray


@dataclass
class Demo:
    """One demonstration: T control steps, F stored frames per camera, K keyposes.

    Per step: ee_position (T, 3) float64 m; ee_quat (T, 4) float64 xyzw; gripper_open (T,) float32
    (1 open, 0 closed); joint_positions / joint_velocities (T, J) float64; ignore_collisions (T,)
    float32. frame_indices (F,) int64: control step of each stored frame, strictly increasing.
    cameras: name -> :class:`CameraFrames`. keypose_indices (K,) int64 control steps.
    metadata: JSON-serialisable extras (seed, success, source, ...).
    """

    task: str
    variation: int
    instructions: list[str]
    ee_position: np.ndarray
    ee_quat: np.ndarray
    gripper_open: np.ndarray
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    ignore_collisions: np.ndarray
    frame_indices: np.ndarray
    cameras: dict[str, CameraFrames]
    keypose_indices: np.ndarray
    metadata: dict = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return int(np.shape(self.ee_position)[0]) if np.ndim(self.ee_position) else 0

    @property
    def num_frames(self) -> int:
        return int(np.shape(self.frame_indices)[0]) if np.ndim(self.frame_indices) else 0


# ----------------------------------------------------------------------------------------------
# Coercion (lossless-enough casts at the writer's door) and validation
# ----------------------------------------------------------------------------------------------


def _dtype_of(path: str) -> np.dtype:
    return np.dtype(key_spec(path).dtype)


def _coerce(value, dtype: np.dtype, where: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == dtype:
        return arr
    numeric_ok = arr.dtype.kind in "biuf" and dtype.kind in "iuf"
    if not numeric_ok or (dtype.kind in "iu" and arr.dtype.kind == "f"):
        raise DataError(f"{where}: dtype {arr.dtype} cannot be converted to {dtype}")
    return arr.astype(dtype)


def coerce_demo(demo: Demo) -> Demo:
    """A copy of ``demo`` with every array cast to its on-disk dtype (float32 -> float64, bool ->
    float32, int32 -> int64, ...). Casts that lose meaning (float -> integer, e.g. float RGB) raise
    :class:`DataError`; shapes are left for :func:`validate_demo` to judge."""
    arrays = {
        name: _coerce(getattr(demo, name), _dtype_of(path), name)
        for name, path in {**STEP_FIELDS, **INDEX_FIELDS}.items()
    }
    cameras = {}
    for cam, frames in demo.cameras.items():
        cast = {
            name: _coerce(getattr(frames, name), _dtype_of(f"obs/{{cam}}_{name}"), f"{cam}_{name}")
            for name in CAMERA_FIELDS
        }
        cameras[cam] = CameraFrames(**cast)
    return Demo(
        task=demo.task,
        variation=demo.variation,
        instructions=list(demo.instructions),
        cameras=cameras,
        metadata=dict(demo.metadata),
        **arrays,
    )


def _check_array(problems: list[str], name: str, arr, dtype: str, shape: tuple) -> bool:
    """Append a message when ``arr`` has the wrong dtype or shape (``None`` = any size). True if ok."""
    arr = np.asarray(arr)
    ok = True
    if arr.dtype != np.dtype(dtype):
        problems.append(f"{name}: dtype {arr.dtype}, expected {dtype}")
        ok = False
    if arr.ndim != len(shape) or any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=False)
    ):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        problems.append(f"{name}: shape {arr.shape}, expected {want}")
        ok = False
    return ok


def _check_finite(problems: list[str], name: str, arr) -> None:
    bad = ~np.isfinite(np.asarray(arr, dtype=np.float64))
    if bad.any():
        problems.append(f"{name}: {int(bad.sum())} non-finite value(s)")


def _check_indices(problems: list[str], name: str, idx: np.ndarray, T: int, allow_empty: bool) -> None:
    if idx.size == 0:
        if not allow_empty:
            problems.append(f"{name}: empty")
        return
    if np.any(np.diff(idx) <= 0):
        problems.append(f"{name}: not strictly increasing")
    if idx.min() < 0 or idx.max() >= T:
        problems.append(f"{name}: values must lie in [0, {T - 1}], got [{idx.min()}, {idx.max()}]")


def validate_demo(demo: Demo) -> list[str]:
    """Every problem with ``demo`` as one clear message each (empty list = valid).

    Checks dtypes and shapes, consistent step / frame / joint counts, finite values (depth may hold
    non-finite = invalid), unit quaternions, rigid extrinsics, sane intrinsics, increasing in-range
    frame and keypose indices, non-empty task and instructions.
    """
    problems: list[str] = []
    if not isinstance(demo.task, str) or not demo.task:
        problems.append("task: must be a non-empty string")
    if not isinstance(demo.variation, int | np.integer) or isinstance(demo.variation, bool):
        problems.append(f"variation: must be an int, got {type(demo.variation).__name__}")
    instr = demo.instructions
    if not isinstance(instr, list | tuple) or not instr or not all(isinstance(s, str) and s for s in instr):
        problems.append("instructions: must be a non-empty list of non-empty strings")
    try:
        json.dumps(demo.metadata)
    except (TypeError, ValueError) as err:
        problems.append(f"metadata: not JSON-serialisable ({err})")

    T = demo.num_steps
    if T == 0:
        problems.append("ee_position: demo has zero control steps")
    J = np.shape(demo.joint_positions)[-1] if np.ndim(demo.joint_positions) == 2 else None
    step_shapes = {
        "ee_position": (T, 3),
        "ee_quat": (T, 4),
        "gripper_open": (T,),
        "joint_positions": (T, J),
        "joint_velocities": (T, J),
        "ignore_collisions": (T,),
    }
    for name, shape in step_shapes.items():
        path = STEP_FIELDS[name]
        arr = getattr(demo, name)
        if _check_array(problems, name, arr, key_spec(path).dtype, shape):
            _check_finite(problems, name, arr)
    if np.shape(demo.ee_quat) == (T, 4) and T and np.all(np.isfinite(demo.ee_quat)):
        norms = np.linalg.norm(np.asarray(demo.ee_quat, dtype=np.float64), axis=-1)
        bad = np.flatnonzero(np.abs(norms - 1) > 1e-3)
        if bad.size:
            problems.append(
                f"ee_quat: {bad.size} non-unit quaternion(s), first at step {bad[0]} "
                f"(norm {norms[bad[0]]:.4f})"
            )

    F = demo.num_frames
    if _check_array(problems, "frame_indices", demo.frame_indices, "int64", (None,)):
        _check_indices(problems, "frame_indices", np.asarray(demo.frame_indices), T, allow_empty=True)
    if F == 0:
        problems.append("frame_indices: demo has zero stored frames")
    if _check_array(problems, "keypose_indices", demo.keypose_indices, "int64", (None,)):
        _check_indices(problems, "keypose_indices", np.asarray(demo.keypose_indices), T, allow_empty=False)

    if not demo.cameras:
        problems.append("cameras: no camera")
    for cam, frames in demo.cameras.items():
        problems += _validate_camera(cam, frames, F)
    return problems


def _validate_camera(cam: str, frames: CameraFrames, F: int) -> list[str]:
    problems: list[str] = []
    if not cam or not cam.replace("_", "").isalnum():
        problems.append(f"camera name {cam!r}: use letters, digits and underscores")
    rgb_shape = np.shape(frames.rgb)
    H, W = (rgb_shape[1], rgb_shape[2]) if len(rgb_shape) == 4 else (None, None)
    counts = {name: np.shape(getattr(frames, name))[:1] for name in CAMERA_FIELDS}
    if any(c != (F,) for c in counts.values()):
        listing = ", ".join(f"{n}={c[0] if c else '-'}" for n, c in counts.items())
        problems.append(f"{cam}: mismatched frame counts ({listing}), frame_indices has {F}")
    _check_array(problems, f"{cam}_rgb", frames.rgb, "uint8", (None, H, W, 3))
    _check_array(problems, f"{cam}_depth", frames.depth, "float32", (None, H, W))
    if _check_array(problems, f"{cam}_intrinsics", frames.intrinsics, "float64", (None, 3, 3)):
        K = np.asarray(frames.intrinsics)
        if not np.all(np.isfinite(K)):
            _check_finite(problems, f"{cam}_intrinsics", K)
        elif K.size and (
            np.any(K[:, 0, 0] <= 0) or np.any(K[:, 1, 1] <= 0) or not np.allclose(K[:, 2], [0, 0, 1])
        ):
            problems.append(f"{cam}_intrinsics: need fx > 0, fy > 0 and last row [0, 0, 1]")
    if _check_array(problems, f"{cam}_extrinsics", frames.extrinsics, "float64", (None, 4, 4)):
        T_wc = np.asarray(frames.extrinsics)
        bad = [j for j in range(T_wc.shape[0]) if not geometry.is_rigid_transform(T_wc[j])]
        if bad:
            problems.append(f"{cam}_extrinsics: {len(bad)} non-rigid transform(s), first at frame {bad[0]}")
    return problems


def check_demo(demo: Demo, where: str) -> Demo:
    """:func:`coerce_demo` then :func:`validate_demo`; raise one :class:`DataError` listing every
    problem, prefixed by ``where`` (e.g. the file and the demo it would become)."""
    try:
        demo = coerce_demo(demo)
    except DataError as err:
        raise DataError(f"{where}: {err}") from None
    problems = validate_demo(demo)
    if problems:
        raise DataError(f"{where}: invalid demo:\n  - " + "\n  - ".join(problems))
    return demo
