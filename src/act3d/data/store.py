"""Reading and writing demonstration files: one HDF5 file per dataset, robomimic-like layout.

    data/                       attrs: format = "act3d-demos", format_version
      demo_<i>/                 one demonstration; every key is listed in act3d.data.schema.KEYS
        obs/<camera>_rgb ...    images gzip-compressed, one chunk per frame

Crash safety. A demo is written under ``data/_incomplete_demo_<i>``, renamed to ``demo_<i>`` when
complete, then the file is flushed. Until that flush nothing already on disk is touched: the
writer disables HDF5's metadata-cache evictions (metadata reaches the disk only at a flush) and
creates files with the ``"none"`` file-space strategy (freed space is never reused, so new data
cannot overwrite bytes the last flushed state refers to). A writer killed mid-demo leaves a file
that opens and holds every demo completed before; readers ignore incomplete groups and the next
writer deletes them. HDF5 has no journal, so a kill *during* the final flush (milliseconds) is not
covered.

Hostile or broken files. :func:`check_stored_demo` is the one check of a stored demo, run by
:class:`DemoReader` on each demo's first access and by :func:`validate_file`: node kinds (soft and external
links are refused, never followed), attributes, dtypes and shapes first, from metadata only; then values in
blocks of bounded size, never a whole array at once, and never an array whose declared shape has no data
behind it.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from act3d.data.schema import (
    CAMERA_FIELDS,
    FORMAT_NAME,
    FORMAT_VERSION,
    INDEX_FIELDS,
    STEP_FIELDS,
    CameraFrames,
    DataError,
    Demo,
    array_fields,
    attribute_problems,
    camera_key,
    check_demo,
    layout_problems,
    valid_camera_name,
    value_scan,
)
from act3d.types import CameraObservation

DEMO_RE = re.compile(r"^demo_(\d+)$")
INCOMPLETE_PREFIX = "_incomplete_"
IMAGE_COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


def _open_h5(path: Path, mode: str) -> h5py.File:
    try:
        return h5py.File(path, mode)
    except FileNotFoundError:
        raise
    except OSError as err:
        hint = "is it open for writing in another process? " if "lock" in str(err).lower() else ""
        raise DataError(
            f"{path}: cannot open as HDF5 ({hint}the file may be corrupt or truncated): {err}"
        ) from err


def _demo_names(entries) -> list[str]:
    """Complete demo groups among the names ``entries`` (e.g. a ``data`` group), sorted by index."""
    names = [n for n in entries if DEMO_RE.match(n)]
    return sorted(names, key=lambda n: int(DEMO_RE.match(n).group(1)))


def _check_format(f: h5py.File, path: Path) -> h5py.Group:
    """The ``data`` group of a demo file of a known format, else :class:`DataError`."""
    data, problems = _format_problems(f, path)
    _refuse(problems, path)
    return data


# ----------------------------------------------------------------------------------------------
# Writer
# ----------------------------------------------------------------------------------------------


class DemoWriter:
    """Appends demos to a file (created if missing) without rewriting what is there.

    Use as a context manager; :meth:`append` validates a demo, writes it and returns its index.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if self.path.exists():
            self._file = _open_h5(self.path, "r+")
            try:
                self._data = _check_format(self._file, self.path)
            except DataError:
                self._file.close()
                raise
            for name in [n for n in self._data.keys() if n.startswith(INCOMPLETE_PREFIX)]:
                del self._data[name]  # left by a writer that was killed mid-demo
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = h5py.File(self.path, "w-", fs_strategy="none", fs_persist=False)
            self._data = self._file.create_group("data")
            self._data.attrs["format"] = FORMAT_NAME
            self._data.attrs["format_version"] = FORMAT_VERSION
        self._disable_metadata_evictions()
        self._file.flush()
        names = _demo_names(self._data)
        self._next = int(DEMO_RE.match(names[-1]).group(1)) + 1 if names else 0

    def _disable_metadata_evictions(self) -> None:
        cfg = self._file.id.get_mdc_config()
        cfg.evictions_enabled = False
        cfg.incr_mode = cfg.decr_mode = cfg.flash_incr_mode = 0  # all "off": required without evictions
        self._file.id.set_mdc_config(cfg)

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._file.id.valid:
            self._file.close()

    def __len__(self) -> int:
        return len(_demo_names(self._data))

    def append(self, demo: Demo) -> int:
        """Validate and write ``demo``; returns its index i (stored as ``data/demo_<i>``).

        Raises :class:`DataError` naming the file and demo when the demo is invalid; nothing is
        written then, and a failure mid-write removes the partial group.
        """
        index = self._next
        name = f"demo_{index}"
        demo = check_demo(demo, f"{self.path}: {name} (task {demo.task!r})")
        tmp = INCOMPLETE_PREFIX + name
        try:
            _write_group(self._data.create_group(tmp), demo)
            self._data.move(tmp, name)
        except BaseException:
            if tmp in self._data:
                del self._data[tmp]
            raise
        self._file.flush()
        self._next += 1
        return index


def _write_group(g: h5py.Group, demo: Demo) -> None:
    g.attrs["task"] = demo.task
    g.attrs["variation"] = int(demo.variation)
    g.attrs["instructions"] = json.dumps(list(demo.instructions))
    g.attrs["cameras"] = json.dumps(list(demo.cameras))
    g.attrs["metadata"] = json.dumps(demo.metadata)
    for attr, key in {**STEP_FIELDS, **INDEX_FIELDS}.items():
        g.create_dataset(key, data=getattr(demo, attr))
    for cam, frames in demo.cameras.items():
        for field in CAMERA_FIELDS:
            arr = getattr(frames, field)
            if field in ("rgb", "depth"):
                g.create_dataset(
                    camera_key(cam, field), data=arr, chunks=(1,) + arr.shape[1:], **IMAGE_COMPRESSION
                )
            else:
                g.create_dataset(camera_key(cam, field), data=arr)


# ----------------------------------------------------------------------------------------------
# The one check of a stored demo: structure from metadata first, then values in bounded blocks
# ----------------------------------------------------------------------------------------------

LINKS_REFUSED = "links are refused, not followed"
READ_BLOCK_BYTES = 8 << 20  # a value check reads at most about this much at a time
MAX_CHUNK_BYTES = 256 << 20  # a larger HDF5 chunk is refused: decoding one would need that much memory
_H5_ERRORS = (OSError, RuntimeError, KeyError)  # what h5py raises on damaged structures
_ATTR_ERRORS = (*_H5_ERRORS, TypeError, ValueError)  # ... and on attribute types it cannot decode


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _kind(obj) -> str:
    kinds = ((h5py.Group, "group"), (h5py.Dataset, "dataset"), (h5py.Datatype, "named datatype"))
    return next((name for cls, name in kinds if obj is cls or isinstance(obj, cls)), type(obj).__name__)


def _member(group: h5py.Group, name: str, kind: type) -> tuple[h5py.HLObject | None, str | None]:
    """``group[name]`` when it is a hard-linked ``kind`` (h5py.Group / h5py.Dataset), else (None, why);
    why is "missing" when there is no such member. Soft and external links are named, never followed.
    (h5py's low-level calls: a third of the high-level ones' cost, and each demo has ~25 members.)"""
    key, links = name.encode(), group.id.links
    try:
        if not links.exists(key):
            return None, "missing"
        link = links.get_info(key).type
        if link == h5py.h5l.TYPE_SOFT:
            return None, f"soft link to {links.get_val(key).decode(errors='replace')!r} ({LINKS_REFUSED})"
        if link == h5py.h5l.TYPE_EXTERNAL:
            file, target = (v.decode(errors="replace") for v in links.get_val(key))
            return None, f"external link to {target!r} in {file!r} ({LINKS_REFUSED})"
        if link != h5py.h5l.TYPE_HARD:
            return None, f"a user-defined link ({LINKS_REFUSED})"
        oid = h5py.h5o.open(group.id, key)
    except _H5_ERRORS as err:
        return None, f"cannot open ({_one_line(err)})"
    wrap = {h5py.h5g.GroupID: h5py.Group, h5py.h5d.DatasetID: h5py.Dataset, h5py.h5t.TypeID: h5py.Datatype}
    obj = next((cls(oid) for base, cls in wrap.items() if isinstance(oid, base)), oid)
    if not isinstance(obj, kind):
        return None, f"is a {_kind(obj)}, expected a {_kind(kind)}"
    return obj, None


def _attr(attrs: h5py.AttributeManager, name: str) -> tuple[object, str | None]:
    """Scalar attribute ``name`` as a Python value (text as str), else (None, why); why is "missing" when
    absent. The shape is checked before anything is read."""
    try:
        if name not in attrs:
            return None, "missing"
        shape = attrs.get_id(name).shape
        if shape != ():
            return None, "empty" if shape is None else f"must be a scalar, got an array of shape {shape}"
        value = attrs[name]
    except _ATTR_ERRORS as err:
        return None, f"unreadable ({_one_line(err)})"
    if isinstance(value, bytes | np.bytes_):
        try:
            return bytes(value).decode(), None
        except UnicodeDecodeError:
            return None, "not UTF-8 text"
    return (value.item() if isinstance(value, np.generic) else value), None


def _describe(value) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 40 else text[:37] + '...'}"


def _format_problems(f: h5py.File, path: Path) -> tuple[h5py.Group | None, list[str]]:
    """The ``data`` group and the problems of the file's format attributes. The group is None when the
    demos cannot be judged (no demo file, or a newer format)."""
    data, why = _member(f, "data", h5py.Group)
    if data is None:
        missing = why == "missing"
        return None, [f"{path}: no 'data' group; not an act3d demo file" if missing else f"{path}: data: {why}"]
    fmt, why = _attr(data.attrs, "format")
    if why or fmt != FORMAT_NAME:
        got = why if why else f"is {fmt!r}"
        return None, [f"{path}: data.attrs['format']: {got}, expected {FORMAT_NAME!r}"]
    version, why = _attr(data.attrs, "format_version")
    label = f"{path}: data.attrs['format_version']"
    if why:
        return data, [f"{label}: {why}"]
    if not isinstance(version, int) or isinstance(version, bool):
        return data, [f"{label}: must be an integer, got {_describe(version)}"]
    if version > FORMAT_VERSION:
        return None, [f"{path}: format_version {version} is newer than this library ({FORMAT_VERSION})"]
    if version < 1:
        return data, [f"{label}: {version} is not a format version (1 .. {FORMAT_VERSION})"]
    return data, []


def _entry_problems(data: h5py.Group, path: Path) -> tuple[list[str], list[str]]:
    """(complete demo names sorted by index, problems of the entries in ``data``)."""
    try:
        entries = list(data.keys())
    except _H5_ERRORS as err:
        return [], [f"{path}: data: cannot list its entries ({_one_line(err)})"]
    problems = [
        f"{path}: data/{name}: unexpected entry (demo groups are named demo_<i>)"
        for name in entries
        if not DEMO_RE.match(name) and not name.startswith(INCOMPLETE_PREFIX)
    ]
    return _demo_names(entries), problems


def _refuse(problems: list[str], path: Path) -> None:
    """Raise the first problem as a one-line :class:`DataError` (saying how many more there are)."""
    if problems:
        more = f" (and {len(problems) - 1} more: act3d data validate {path})" if len(problems) > 1 else ""
        raise DataError(problems[0] + more)


@dataclass(frozen=True)
class DemoInfo:
    """A stored demo's attributes, parsed and checked."""

    task: str
    variation: int
    instructions: list[str]
    cameras: list[str]
    metadata: dict


def _demo_attrs(g: h5py.Group, problems: list[str]) -> dict:
    """The demo attributes that could be read and parsed (name -> value); the others are problems."""
    values = {}
    for name in ("task", "variation", "instructions", "cameras", "metadata"):
        value, why = _attr(g.attrs, name)
        if why == "missing" and name == "metadata":
            value, why = "{}", None  # optional
        if why:
            problems.append(f"missing attribute {name!r}" if why == "missing" else f"{name}: {why}")
            continue
        if name not in ("task", "variation"):  # JSON text
            if not isinstance(value, str):
                problems.append(f"{name}: must be JSON text, got {_describe(value)}")
                continue
            try:
                value = json.loads(value)
            except (ValueError, RecursionError) as err:
                problems.append(f"{name}: not valid JSON ({_one_line(err)})")
                continue
        values[name] = value
    problems += attribute_problems(values)
    return values


def _storage_problem(ds: h5py.Dataset, dtype: np.dtype, shape: tuple[int, ...]) -> str | None:
    """Why ``ds`` (of ``dtype`` and ``shape``) cannot all be read from this file within bounded memory, or None."""
    try:
        plist = ds.id.get_create_plist()
        layout = plist.get_layout()
        if layout == h5py.h5d.VIRTUAL:
            return f"a virtual dataset (its data lies elsewhere; {LINKS_REFUSED})"
        if plist.get_external_count():
            files = [plist.get_external(i)[0].decode(errors="replace") for i in range(plist.get_external_count())]
            return f"stored in external file(s) {files} ({LINKS_REFUSED})"
        for i in range(plist.get_nfilters()):
            code, _, _, name = plist.get_filter(i)
            if not h5py.h5z.filter_avail(code):
                return f"compressed with filter {code} ({name.decode(errors='replace')}), not available here"
        item, size = dtype.itemsize, math.prod(shape)
        if layout == h5py.h5d.CHUNKED:
            chunks = plist.get_chunk()
            if math.prod(chunks) * item > MAX_CHUNK_BYTES:
                return f"chunks of {math.prod(chunks) * item >> 20} MiB (at most {MAX_CHUNK_BYTES >> 20} MiB)"
            total = math.prod(-(-s // c) for s, c in zip(shape, chunks, strict=True))
            stored = ds.id.get_num_chunks() if size else total  # an unwritten chunk holds no data
            if stored < total:
                return f"declares shape {shape} but stores {stored} of its {total} chunk(s)"
        elif layout == h5py.h5d.CONTIGUOUS and size and ds.id.get_storage_size() < size * item:
            return f"declares shape {shape} ({size * item} bytes) but stores {ds.id.get_storage_size()} bytes"
    except _ATTR_ERRORS as err:
        return f"cannot read its storage layout ({_one_line(err)})"
    return None


def _scan(ds: h5py.Dataset, dtype: np.dtype, shape: tuple[int, ...], name: str, scan) -> list[str]:
    """Read ``ds`` in blocks of whole rows (about READ_BLOCK_BYTES each, whole chunks along axis 0), feeding
    ``scan`` (a :class:`~act3d.data.schema.ValueScan`, or None to only check that every block decodes)."""
    if not shape:
        blocks = [()]
    else:
        step = max(1, READ_BLOCK_BYTES // max(dtype.itemsize * math.prod(shape[1:]), 1))
        chunks = ds.chunks
        if chunks:
            step = max(1, step // chunks[0]) * chunks[0]
        blocks = (slice(i, min(i + step, shape[0])) for i in range(0, shape[0], step))
    for index in blocks:
        try:
            block = ds[index]
        except _H5_ERRORS as err:
            where = f"rows {index.start}..{index.stop - 1}" if isinstance(index, slice) else "its value"
            return [f"{name}: cannot read {where} ({_one_line(err)})"]
        if scan is not None:
            scan.update(block)
    return scan.problems() if scan is not None else []


def check_stored_demo(
    data: h5py.Group, name: str, where: str, images: bool = False
) -> tuple[list[str], DemoInfo | None]:
    """Every problem of the demo ``data/<name>``, each one line starting with ``where`` (``<file>: <name>``),
    and its :class:`DemoInfo` (None when there are problems).

    First the structure, from metadata only: node kinds (links refused, not followed), attributes, dtypes and
    shapes (:func:`~act3d.data.schema.layout_problems`), and that each array's data is in this file (declared
    shapes with no data behind them are refused). Then the values (:data:`~act3d.data.schema.VALUE_RULES`) of
    every complete numeric array, read in bounded blocks: low-dimensional arrays only, unless ``images``, when
    every rgb and depth block is decoded too. One problem never hides another.
    """
    g, why = _member(data, name, h5py.Group)
    if g is None:
        return [f"{where}: {why}"], None
    problems: list[str] = []
    attrs = _demo_attrs(g, problems)
    listed = attrs.get("cameras")
    obs, why = _member(g, "obs", h5py.Group)
    if why:
        problems.append("missing key 'obs'" if why == "missing" else f"obs: {why}")
    if isinstance(listed, list) and all(isinstance(c, str) for c in listed):
        cameras = list(dict.fromkeys(c for c in listed if valid_camera_name(c)))
    else:  # judge the camera arrays that are there
        try:
            members = list(obs.keys()) if obs is not None else []
        except _H5_ERRORS:
            members = []
        cameras = [n[: -len("_rgb")] for n in members if n.endswith("_rgb") and valid_camera_name(n[: -len("_rgb")])]
    meta, stored = {}, {}
    for f in array_fields(cameras):
        parent = obs if f.key.startswith("obs/") else g
        if parent is None:
            continue
        ds, why = _member(parent, f.key.rsplit("/", 1)[-1], h5py.Dataset)
        if ds is None:
            problems.append(f"missing key {f.key!r}" if why == "missing" else f"{f.key}: {why}")
            continue
        try:
            dtype, shape = ds.dtype, ds.shape
        except _ATTR_ERRORS as err:
            problems.append(f"{f.key}: cannot read its type ({_one_line(err)})")
            continue
        if shape is None:
            problems.append(f"{f.key}: empty dataspace (no shape)")
            continue
        meta[f.name] = (dtype, shape)
        why = _storage_problem(ds, dtype, shape)
        if why:
            problems.append(f"{f.key}: {why}")
        elif dtype.kind in "biuf":
            stored[f] = ds
    layout, T = layout_problems(meta, cameras)
    problems += layout
    for f, ds in stored.items():
        dtype, shape = meta[f.name]
        if f.name in INDEX_FIELDS and T is not None and len(shape) == 1 and shape[0] > T:
            continue  # more entries than steps: reported by the layout, not worth reading
        scan = value_scan(f, T)
        if scan is not None or images:
            problems += _scan(ds, dtype, shape, f.name, scan)
    problems = [f"{where}: {p}" for p in problems]
    if problems:
        return problems, None
    return [], DemoInfo(attrs["task"], int(attrs["variation"]), list(attrs["instructions"]), list(attrs["cameras"]),
                        dict(attrs["metadata"]))


# ----------------------------------------------------------------------------------------------
# Reader
# ----------------------------------------------------------------------------------------------


class DemoView:
    """Lazy access to one stored demo (checked by :func:`check_stored_demo`): attributes come parsed in
    ``info``, arrays are read only when asked for."""

    def __init__(self, group: h5py.Group, where: str, info: DemoInfo):
        self._g = group
        self.where = where
        self.task = info.task
        self.variation = info.variation
        self.instructions = list(info.instructions)
        self.cameras = list(info.cameras)
        self.metadata = dict(info.metadata)

    def array(self, key: str, index=slice(None)) -> np.ndarray:
        """The stored array at ``key`` (e.g. ``obs/ee_position``), optionally indexed, as stored."""
        ds = self._g.get(key)
        if not isinstance(ds, h5py.Dataset):
            raise DataError(f"{self.where}: missing key {key!r}")
        try:
            return ds[index]
        except OSError as err:
            raise DataError(f"{self.where}: cannot read {key!r} (corrupt file?): {err}") from err

    def step(self, name: str) -> np.ndarray:
        """Per-control-step array by Demo field name (``ee_position``, ``gripper_open``, ...)."""
        return self.array(STEP_FIELDS[name])

    @property
    def num_steps(self) -> int:
        return int(self._shape(STEP_FIELDS["ee_position"])[0])

    @property
    def num_frames(self) -> int:
        return int(self._shape("frame_indices")[0])

    def image_size(self, camera: str) -> tuple[int, int]:
        """(H, W) of one camera's images."""
        return tuple(int(s) for s in self._shape(camera_key(camera, "rgb"))[1:3])

    def _shape(self, key: str) -> tuple[int, ...]:
        ds = self._g.get(key)
        if not isinstance(ds, h5py.Dataset):
            raise DataError(f"{self.where}: missing key {key!r}")
        return ds.shape

    @property
    def frame_indices(self) -> np.ndarray:
        return self.array("frame_indices")

    @property
    def keypose_indices(self) -> np.ndarray:
        return self.array("keypose_indices")

    def frame(self, camera: str, j: int) -> CameraObservation:
        """Stored frame ``j`` (0 <= j < F, not a control step) of one camera."""
        if camera not in self.cameras:
            raise DataError(f"{self.where}: no camera {camera!r} (has {self.cameras})")
        return CameraObservation(*(self.array(camera_key(camera, f), j) for f in CAMERA_FIELDS))

    def load(self) -> Demo:
        """The whole demo, arrays exactly as stored (no casts)."""
        cameras = {
            cam: CameraFrames(**{f: self.array(camera_key(cam, f)) for f in CAMERA_FIELDS})
            for cam in self.cameras
        }
        arrays = {attr: self.array(key) for attr, key in {**STEP_FIELDS, **INDEX_FIELDS}.items()}
        return Demo(
            task=self.task,
            variation=self.variation,
            instructions=self.instructions,
            cameras=cameras,
            metadata=self.metadata,
            **arrays,
        )


class DemoReader:
    """Read-only access to a demo file. ``len(reader)``, ``reader[i]`` -> :class:`DemoView` (lazy),
    ``reader.demo(i)`` -> :class:`Demo`. Safe to pass to DataLoader workers: the file is (re)opened
    in each process on first use.

    Opening checks the file's format and entries; the first access of each demo runs
    :func:`check_stored_demo` on it (structure, then the values of its low-dimensional arrays; images are
    not decoded) before anything else is read. A problem raises :class:`DataError` with the line
    :func:`validate_file` prints for it."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such demo file")
        self._file = None
        self._pid = None
        self._checked: dict[str, DemoInfo] = {}  # demo name -> its checked attributes
        self._names, problems = _entry_problems(self._data(), self.path)
        if problems:
            self.close()
        _refuse(problems, self.path)

    def _data(self) -> h5py.Group:
        if self._file is None or self._pid != os.getpid():
            f = _open_h5(self.path, "r")
            try:
                data = _check_format(f, self.path)
            except DataError:
                f.close()
                raise
            self._file, self._pid = f, os.getpid()
            return data
        return self._file["data"]

    def __getstate__(self):
        return {"path": self.path, "_names": self._names, "_checked": self._checked, "_file": None, "_pid": None}

    def __enter__(self) -> DemoReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._file is not None and self._pid == os.getpid() and self._file.id.valid:
            self._file.close()
        self._file = None

    def __len__(self) -> int:
        return len(self._names)

    @property
    def names(self) -> list[str]:
        """Group names of the complete demos, in index order."""
        return list(self._names)

    def __getitem__(self, i: int) -> DemoView:
        if not -len(self) <= i < len(self):
            raise IndexError(f"{self.path}: demo {i} out of range (file holds {len(self)})")
        name, data = self._names[i], self._data()
        where = f"{self.path}: {name}"
        info = self._checked.get(name)
        if info is None:
            problems, info = check_stored_demo(data, name, where)
            _refuse(problems, self.path)
            self._checked[name] = info
        return DemoView(data[name], where, info)

    def __iter__(self) -> Iterator[DemoView]:
        return (self[i] for i in range(len(self)))

    def demo(self, i: int) -> Demo:
        """Demo ``i`` fully loaded."""
        return self[i].load()

    def tasks(self) -> list[str]:
        """Sorted task names present in the file."""
        return sorted({view.task for view in self})


# ----------------------------------------------------------------------------------------------
# File validation
# ----------------------------------------------------------------------------------------------


def validate_file(path: str | os.PathLike) -> list[str]:
    """Every problem of every demo in a demo file, one line each naming the file, demo and key (empty =
    valid): the checks :class:`DemoReader` makes (:func:`check_stored_demo`), plus decoding every image."""
    path = Path(path)
    if not path.exists():
        return [f"{path}: no such file"]
    try:
        f = _open_h5(path, "r")
    except DataError as err:
        return [str(err)]
    with f:
        data, problems = _format_problems(f, path)
        if data is None:
            return problems
        names, entries = _entry_problems(data, path)
        problems += entries
        if not names:
            problems.append(f"{path}: holds no demo")
        for name in names:
            problems += check_stored_demo(data, name, f"{path}: {name}", images=True)[0]
    return problems
