"""The one check of a stored demo file, from metadata first, then values in bounded blocks.

:func:`check_stored_demo` is run by :class:`act3d.data.store.DemoReader` on each demo's first access and by
:func:`validate_file` (``act3d data validate``, which also decodes every image): node kinds (soft, external
and user-defined links are refused, never followed), attributes, dtypes and shapes first, from metadata
only; then values in blocks of bounded size (:data:`READ_BLOCK_BYTES`), never a whole array at once, and
never an array whose declared shape has no data behind it. Every problem of every demo is one line
naming the file, demo and key.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from act3d.data.schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    INDEX_FIELDS,
    DataError,
    array_fields,
    attribute_problems,
    layout_problems,
    valid_camera_name,
    value_scan,
)

DEMO_RE = re.compile(r"^demo_(\d+)$")
INCOMPLETE_PREFIX = "_incomplete_"


def open_h5(path: Path, mode: str) -> h5py.File:
    try:
        return h5py.File(path, mode)
    except FileNotFoundError:
        raise
    except OSError as err:
        hint = "is it open for writing in another process? " if "lock" in str(err).lower() else ""
        raise DataError(
            f"{path}: cannot open as HDF5 ({hint}the file may be corrupt or truncated): {err}"
        ) from err


def demo_names(entries) -> list[str]:
    """Complete demo groups among the names ``entries`` (e.g. a ``data`` group), sorted by index."""
    names = [n for n in entries if DEMO_RE.match(n)]
    return sorted(names, key=lambda n: int(DEMO_RE.match(n).group(1)))


def check_format(f: h5py.File, path: Path) -> h5py.Group:
    """The ``data`` group of a demo file of a known format, else :class:`DataError`."""
    data, problems = format_problems(f, path)
    refuse(problems, path)
    return data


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


def format_problems(f: h5py.File, path: Path) -> tuple[h5py.Group | None, list[str]]:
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


def entry_problems(data: h5py.Group, path: Path) -> tuple[list[str], list[str]]:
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
    return demo_names(entries), problems


def refuse(problems: list[str], path: Path) -> None:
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


def validate_file(path: str | os.PathLike) -> list[str]:
    """Every problem of every demo in a demo file, one line each naming the file, demo and key (empty =
    valid): the checks :class:`DemoReader` makes (:func:`check_stored_demo`), plus decoding every image."""
    path = Path(path)
    if not path.exists():
        return [f"{path}: no such file"]
    try:
        f = open_h5(path, "r")
    except DataError as err:
        return [str(err)]
    with f:
        data, problems = format_problems(f, path)
        if data is None:
            return problems
        names, entries = entry_problems(data, path)
        problems += entries
        if not names:
            problems.append(f"{path}: holds no demo")
        for name in names:
            problems += check_stored_demo(data, name, f"{path}: {name}", images=True)[0]
    return problems
