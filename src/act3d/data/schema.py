"""What one demonstration is, in memory and on disk, and the checks that keep it honest.

A :class:`Demo` holds T control steps of proprioception and F stored image frames per camera
(``frame_indices`` says which control step each stored frame belongs to). Conventions are those of
:mod:`act3d.geometry`: metres, xyzw quaternions, ``T_world_camera`` extrinsics in OpenCV camera axes,
depth float32 metres with 0 / non-finite = invalid.

On disk (see :mod:`act3d.data.store`) one HDF5 file holds ``data/demo_<i>`` groups; :data:`KEYS` is
the table of every key in a demo group, and :func:`key_table_markdown` renders it for the documentation
(docs/data.md holds it; tests/test_data_store.py checks that).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from act3d import geometry
from act3d.errors import DataError

FORMAT_NAME = "act3d-demos"
FORMAT_VERSION = 1
#: ``metadata["source"]`` of demos recorded in the simulator. Such demos name the renderer preset of their
#: images in ``metadata["render_quality"]`` (:mod:`act3d.sim.world.render_quality`); those recorded before the
#: presets existed have none and were rendered with ``full``.
SIM_SOURCE = "act3d.sim"
SIM_RENDER_QUALITY_BEFORE_PRESETS = "full"


def sim_render_quality(metadata: dict) -> str | None:
    """The render preset of a simulator demo's images, from its ``metadata``; ``None`` for a demo from
    elsewhere (a robot, RLBench)."""
    if metadata.get("source") != SIM_SOURCE:
        return None
    return metadata.get("render_quality", SIM_RENDER_QUALITY_BEFORE_PRESETS)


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
    """Markdown table of every key in a ``data/demo_<i>`` group (as docs/data.md shows it)."""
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


def _same_dtype(have, want) -> bool:
    """Same kind and item size, byte order aside (a big-endian float64 is a float64); never a structured one."""
    have, want = np.dtype(have), np.dtype(want)
    return have.fields is None and have.subdtype is None and (have.kind, have.itemsize) == (want.kind, want.itemsize)


def _check_array(problems: list[str], name: str, dtype, shape: tuple, want_dtype: str, want_shape: tuple) -> None:
    """Append a message when ``dtype`` / ``shape`` differ from the wanted ones (``None`` = any size)."""
    if not _same_dtype(dtype, want_dtype):
        problems.append(f"{name}: dtype {dtype}, expected {want_dtype}")
    if len(shape) != len(want_shape) or any(s is not None and s != a for s, a in zip(want_shape, shape, strict=False)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in want_shape) + ")"
        problems.append(f"{name}: shape {tuple(shape)}, expected {want}")


class ArrayField(NamedTuple):
    """One array of a demo: ``key`` on disk (``obs/front_rgb``), ``name`` in messages (the key's last part,
    ``front_rgb``), its :data:`KEYS` entry, and where it lives in a :class:`Demo` (``camera`` or None, ``attr``)."""

    key: str
    name: str
    spec: Key
    camera: str | None
    attr: str


def array_fields(cameras: Sequence[str]) -> list[ArrayField]:
    """Every array of a demo with these cameras, in :data:`KEYS` order."""
    fields = []
    for k in KEYS:
        if k.kind != "dataset":
            continue
        if "{cam}" not in k.path:
            fields.append(ArrayField(k.path, k.path.rsplit("/", 1)[-1], k, None, k.path.rsplit("/", 1)[-1]))
            continue
        attr = k.path.split("{cam}_", 1)[1]
        fields += [ArrayField(camera_key(c, attr), f"{c}_{attr}", k, c, attr) for c in cameras]
    return fields


def valid_camera_name(name) -> bool:
    return isinstance(name, str) and bool(name) and name.replace("_", "").isalnum()


def _camera_problems(cameras) -> list[str]:
    if not isinstance(cameras, list | tuple) or not all(isinstance(c, str) for c in cameras):
        return ["cameras: must be a list of camera names"]
    if not cameras:
        return ["cameras: no camera"]
    problems = [f"camera name {c!r}: use letters, digits and underscores" for c in cameras if not valid_camera_name(c)]
    return problems + [f"cameras: {c!r} listed {n} times" for c, n in Counter(cameras).items() if n > 1]


def _metadata_problem(value) -> str | None:
    if not isinstance(value, dict):
        return f"must be a dict, got {type(value).__name__}"
    try:
        json.dumps(value)
    except (TypeError, ValueError, RecursionError) as err:
        return f"not JSON-serialisable ({err})"
    return None


def _task_problem(value) -> str | None:
    return None if isinstance(value, str) and value else "must be a non-empty string"


def _variation_problem(value) -> str | None:
    if isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_):
        return None
    return f"must be an int, got {type(value).__name__}"


def _instructions_problem(value) -> str | None:
    if isinstance(value, list | tuple) and value and all(isinstance(s, str) and s for s in value):
        return None
    return "must be a non-empty list of non-empty strings"


_ATTRIBUTE_RULES = {
    "task": _task_problem,
    "variation": _variation_problem,
    "instructions": _instructions_problem,
    "metadata": _metadata_problem,
}


def attribute_problems(values: Mapping[str, object]) -> list[str]:
    """One message per bad demo attribute in ``values`` (task, variation, instructions, cameras, metadata ->
    value, as in :class:`Demo`; ``cameras`` a list of names). Attributes absent from ``values`` are not judged."""
    problems = []
    for name, value in values.items():
        if name == "cameras":
            problems += _camera_problems(value)
        elif why := _ATTRIBUTE_RULES[name](value):
            problems.append(f"{name}: {why}")
    return problems


def layout_problems(meta: Mapping[str, tuple], cameras: Sequence[str]) -> tuple[list[str], int | None]:
    """Dtype and shape problems of a demo's arrays, judged from ``meta`` (field name -> (dtype, shape)) alone,
    so a stored demo is judged before any of its values is read. Fields absent from ``meta`` are not judged
    (the caller reports them). Returns the problems and T, the number of control steps (None if unknown)."""
    problems: list[str] = []

    def size(field: str, axis: int, ndim: int) -> int | None:
        m = meta.get(field)
        return int(m[1][axis]) if m is not None and len(m[1]) == ndim else None

    def first(*values):
        return next((v for v in values if v is not None), None)

    steps = [f for f in STEP_FIELDS if f in meta]
    T = (int(meta[steps[0]][1][0]) if meta[steps[0]][1] else 0) if steps else None
    if T == 0:
        problems.append(f"{steps[0]}: demo has zero control steps")
    F = (int(meta["frame_indices"][1][0]) if meta["frame_indices"][1] else 0) if "frame_indices" in meta else None
    if F == 0:
        problems.append("frame_indices: demo has zero stored frames")
    sizes = {"T": T, "J": first(size("joint_positions", 1, 2), size("joint_velocities", 1, 2)), "F": None, "K": None}
    for f in array_fields(cameras):
        if f.name not in meta:
            continue
        if f.camera is not None:  # H, W: this camera's rgb (else depth) image size
            rgb, depth = f"{f.camera}_rgb", f"{f.camera}_depth"
            sizes["H"] = first(size(rgb, 1, 4), size(depth, 1, 3))
            sizes["W"] = first(size(rgb, 2, 4), size(depth, 2, 3))
        dtype, shape = meta[f.name]
        want = tuple(int(s) if s.isdigit() else sizes[s] for s in f.spec.shape)
        _check_array(problems, f.name, dtype, shape, f.spec.dtype, want)
    for name in INDEX_FIELDS:  # each entry is a distinct control step (also bounds what a scan reads)
        n = size(name, 0, 1)
        if n is not None and T is not None and n > T:
            problems.append(f"{name}: {n} entries for {T} control steps")
    for cam in cameras:
        counts = {n: meta[f"{cam}_{n}"][1][:1] for n in CAMERA_FIELDS if f"{cam}_{n}" in meta}
        if F is not None and any(c != (F,) for c in counts.values()):
            listing = ", ".join(f"{n}={c[0] if c else '-'}" for n, c in counts.items())
            problems.append(f"{cam}: mismatched frame counts ({listing}), frame_indices has {F}")
    return problems, T


VALUE_RULES = {
    **{key: "finite" for key in STEP_FIELDS.values()},
    "obs/ee_quat": "quat",
    "frame_indices": "indices",
    "keypose_indices": "nonempty indices",
    "obs/{cam}_intrinsics": "intrinsics",
    "obs/{cam}_extrinsics": "extrinsics",
}  # by KEYS path; rgb: any value; depth: 0 / non-finite = invalid pixel


class ValueScan:
    """The value rules of one array (:data:`VALUE_RULES`: finite values, unit quaternions, fx, fy > 0, rigid
    extrinsics, strictly increasing indices in [0, T - 1]), applied to consecutive blocks of its rows, so that a
    stored array is checked without being read whole: :meth:`update` with each block in order, then :meth:`problems`.
    """

    def __init__(self, name: str, rule: str, num_steps: int | None = None):
        self.name, self.rule, self.num_steps = name, rule, num_steps
        self.rows = 0  # rows seen so far
        self.nonfinite = 0
        self.bad = 0  # finite rows that break the rule
        self.first: tuple[int, float] | None = None  # (row, norm) of the first bad row
        self.low = self.high = self.last = None  # indices: range and last value seen
        self.unordered = False

    def update(self, block) -> None:
        block = np.asarray(block)
        if block.dtype.kind not in "biuf":
            return  # a non-numeric array is judged by its dtype alone
        x = block.astype(np.float64, copy=False)
        finite = np.isfinite(x)
        self.nonfinite += int(finite.size - np.count_nonzero(finite))
        if "indices" in self.rule:
            self._indices(block[finite] if block.ndim == 1 else block[:0])
        else:
            self._rows(x, finite)
        self.rows += block.shape[0] if block.ndim else 1

    def _indices(self, v: np.ndarray) -> None:
        if not v.size:
            return
        if np.any(v[1:] <= v[:-1]) or (self.last is not None and v[0] <= self.last):
            self.unordered = True
        lo, hi = v.min(), v.max()
        self.low = lo if self.low is None else min(self.low, lo)
        self.high = hi if self.high is None else max(self.high, hi)
        self.last = v[-1]

    def _rows(self, x: np.ndarray, finite: np.ndarray) -> None:
        norm = None
        if self.rule == "quat" and x.shape[1:] == (4,):
            norm = np.linalg.norm(np.where(finite, x, 0.0), axis=-1)
            bad = finite.all(-1) & (np.abs(norm - 1) > 1e-3)
        elif self.rule == "intrinsics" and x.shape[1:] == (3, 3):
            sane = (x[:, 0, 0] > 0) & (x[:, 1, 1] > 0) & np.isclose(x[:, 2], [0, 0, 1]).all(-1)
            bad = finite.all((1, 2)) & ~sane
        elif self.rule == "extrinsics" and x.shape[1:] == (4, 4):
            ok = finite.all((1, 2))
            bad = np.zeros(len(x), bool)
            if not geometry.is_rigid_transform(x[ok]):  # one call in the usual case: every frame rigid
                bad[ok] = [not geometry.is_rigid_transform(m) for m in x[ok]]
        else:
            return
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            if self.first is None:
                self.first = (self.rows + j, float(norm[j]) if norm is not None else 0.0)
            self.bad += int(np.count_nonzero(bad))

    def problems(self) -> list[str]:
        n, out = self.name, []
        if self.nonfinite:
            out.append(f"{n}: {self.nonfinite} non-finite value(s)")
        if "indices" in self.rule:
            if self.rows == 0 and self.rule == "nonempty indices":
                out.append(f"{n}: empty")
            if self.unordered:
                out.append(f"{n}: not strictly increasing")
            T = self.num_steps
            if self.low is not None and T is not None and (self.low < 0 or self.high >= T):
                out.append(f"{n}: values must lie in [0, {T - 1}], got [{self.low}, {self.high}]")
        elif self.bad:
            row, norm = self.first
            out.append({
                "quat": f"{n}: {self.bad} non-unit quaternion(s), first at step {row} (norm {norm:.4f})",
                "intrinsics": f"{n}: need fx > 0, fy > 0 and last row [0, 0, 1] ({self.bad} frame(s), first at "
                f"frame {row})",
                "extrinsics": f"{n}: {self.bad} non-rigid transform(s), first at frame {row}",
            }[self.rule])
        return out


def value_scan(array: ArrayField, num_steps: int | None) -> ValueScan | None:
    """A fresh :class:`ValueScan` for ``array``, or None when its values are not judged (rgb, depth)."""
    rule = VALUE_RULES.get(array.spec.path)
    return None if rule is None else ValueScan(array.name, rule, num_steps)


def validate_demo(demo: Demo) -> list[str]:
    """Every problem with ``demo`` as one clear message each (empty list = valid).

    Checks dtypes and shapes, consistent step / frame / joint counts, finite values (depth may hold
    non-finite = invalid), unit quaternions, rigid extrinsics, sane intrinsics, increasing in-range
    frame and keypose indices, non-empty task and instructions. The same rules judge a stored demo
    (:func:`act3d.data.file_check.validate_file`).
    """
    cameras = list(demo.cameras)
    problems = attribute_problems({"task": demo.task, "variation": demo.variation, "instructions": demo.instructions,
                                   "cameras": cameras, "metadata": demo.metadata})
    fields = array_fields(cameras)
    arrays = {f.name: np.asarray(getattr(demo.cameras[f.camera] if f.camera else demo, f.attr)) for f in fields}
    layout, T = layout_problems({name: (a.dtype, a.shape) for name, a in arrays.items()}, cameras)
    problems += layout
    for f in fields:
        scan = value_scan(f, T)
        if scan is not None:
            scan.update(arrays[f.name])
            problems += scan.problems()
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
