"""Reading and writing demonstration files: one HDF5 file per dataset, robomimic-like layout.

    data/                       attrs: format = "act3d-demos", format_version; optional JSON text attributes
                                (``recording``: the run of ``act3d sim demos`` that wrote the last demos)
      demo_<i>/                 one demonstration; every key is listed in act3d.data.schema.KEYS
        obs/<camera>_rgb ...    images gzip-compressed, one chunk per frame

Crash safety. A demo is written under ``data/_incomplete_demo_<i>``, renamed to ``demo_<i>`` when
complete (with the file's JSON attributes that go with it, :meth:`DemoWriter.append`'s ``info``), then the file
is flushed. Until that flush nothing already on disk is touched: the
writer disables HDF5's metadata-cache evictions (metadata reaches the disk only at a flush) and
creates files with the ``"none"`` file-space strategy (freed space is never reused, so new data
cannot overwrite bytes the last flushed state refers to). A writer killed mid-demo leaves a file
that opens and holds every demo completed before; readers ignore incomplete groups and the next
writer deletes them. HDF5 has no journal, so a kill *during* the final flush (milliseconds) is not
covered.

Hostile or broken files: :class:`DemoReader` checks each demo on its first access with the one check of a
stored demo (:func:`act3d.data.file_check.check_stored_demo`, also behind ``act3d data validate``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from act3d.data.file_check import (
    DEMO_RE,
    INCOMPLETE_PREFIX,
    DemoInfo,
    check_format,
    check_stored_demo,
    demo_names,
    entry_problems,
    open_h5,
    refuse,
)
from act3d.data.schema import (
    CAMERA_FIELDS,
    FORMAT_NAME,
    FORMAT_VERSION,
    INDEX_FIELDS,
    STEP_FIELDS,
    CameraFrames,
    DataError,
    Demo,
    camera_key,
    check_demo,
)
from act3d.types import CameraObservation

IMAGE_COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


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
            self._file = open_h5(self.path, "r+")
            try:
                self._data = check_format(self._file, self.path)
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
        names = demo_names(self._data)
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
        return len(demo_names(self._data))

    def info(self, name: str):
        """The file's JSON attribute ``name`` (e.g. ``recording``), parsed; None when it has none."""
        return json_attribute(self._data, name, self.path)

    def set_info(self, info: dict) -> None:
        """Set JSON attributes of the file (name -> JSON-able value) and flush."""
        for key, text in _info_texts(info).items():
            self._data.attrs[key] = text
        self._file.flush()

    def append(self, demo: Demo, info: dict | None = None) -> int:
        """Validate and write ``demo``; returns its index i (stored as ``data/demo_<i>``). ``info``: JSON
        attributes of the file (as :meth:`set_info`) set with the demo: the flush that makes the demo part of
        the file writes them too, so a file never holds the one without the other.

        Raises :class:`DataError` naming the file and demo when the demo is invalid; nothing is
        written then, and a failure mid-write removes the partial group.
        """
        index = self._next
        name = f"demo_{index}"
        demo = check_demo(demo, f"{self.path}: {name} (task {demo.task!r})")
        tmp = INCOMPLETE_PREFIX + name
        texts = _info_texts(info or {})  # not JSON-able: refused before anything is written
        try:
            _write_group(self._data.create_group(tmp), demo)
            self._data.move(tmp, name)
            for key, text in texts.items():
                self._data.attrs[key] = text
        except BaseException:
            if tmp in self._data:
                del self._data[tmp]
            raise
        self._file.flush()
        self._next += 1
        return index


def _info_texts(info: dict) -> dict[str, str]:
    texts = {}
    for key, value in info.items():
        if key in ("format", "format_version"):
            raise ValueError(f"info: {key!r} is the file format's own attribute")
        texts[key] = json.dumps(value)
    return texts


def json_attribute(data: h5py.Group, name: str, path: Path):
    """Attribute ``name`` of a demo file's ``data`` group, parsed from its JSON text; None when absent.
    :class:`DataError` naming the file and attribute when it is not JSON text."""
    if name not in data.attrs:
        return None
    value = data.attrs[name]
    try:
        return json.loads(value.decode() if isinstance(value, bytes) else value)
    except (TypeError, ValueError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: data.attrs[{name!r}]: not JSON text ({err})") from None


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
        self._names, problems = entry_problems(self._data(), self.path)
        if problems:
            self.close()
        refuse(problems, self.path)

    def _data(self) -> h5py.Group:
        if self._file is None or self._pid != os.getpid():
            f = open_h5(self.path, "r")
            try:
                data = check_format(f, self.path)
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
            refuse(problems, self.path)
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

    def info(self, name: str):
        """The file's JSON attribute ``name`` (e.g. ``recording``), parsed; None when it has none."""
        return json_attribute(self._data(), name, self.path)
