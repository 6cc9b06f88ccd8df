"""Storage for cached frozen-backbone features (the cache itself is built above ``data`` and
``model``, with training: this module never imports the model).

:func:`cache_key` fingerprints everything the features depend on: the data file's content (size,
modification time and every demo's name and frame count), the backbone name, the image resolution
and the camera list. :class:`FeatureCacheStore` keeps one directory per key; a changed input gives a
new key, hence an empty directory (the stale one is removed by :meth:`FeatureCacheStore.prune`).
Entries are safetensors files written atomically (temporary file, then rename).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from act3d.atomic import usual_modes
from act3d.data.schema import DataError
from act3d.data.store import DemoReader
from act3d.progress import progress_bar

_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")
_KEY_RE = re.compile(r"^[0-9a-f]{16}$")


def cache_key(
    data_path: str | os.PathLike,
    backbone_name: str,
    resolution: tuple[int, int] | int,
    cameras: Sequence[str],
) -> str:
    """16-hex-digit key; changes when the data file, the backbone, the resolution or the cameras change."""
    path = Path(data_path)
    stat = path.stat()
    with DemoReader(path) as reader:
        demos = [(name, view.num_frames) for name, view in zip(reader.names, reader, strict=True)]
    res = [resolution, resolution] if isinstance(resolution, int) else list(resolution)
    blob = json.dumps(
        {
            "file": str(path.resolve()),
            "size": stat.st_size,
            "mtime_ns": stat.st_mtime_ns,
            "demos": demos,
            "backbone": backbone_name,
            "resolution": res,
            "cameras": list(cameras),
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class FeatureCacheStore:
    """Tensors by entry name under ``root/<key>/<name>.safetensors``."""

    def __init__(self, root: str | os.PathLike, key: str):
        if not _KEY_RE.match(key):
            raise DataError(f"FeatureCacheStore: key {key!r} is not a cache_key() value (16 hex digits)")
        self.root = Path(root)
        self.key = key
        self.dir = self.root / key
        self.dir.mkdir(parents=True, exist_ok=True)

    def _path(self, name: str) -> Path:
        if not _NAME_RE.match(name):
            raise DataError(f"FeatureCacheStore: entry name {name!r} must be letters, digits, '_', '.', '-'")
        return self.dir / f"{name}.safetensors"

    def __contains__(self, name: str) -> bool:
        return self._path(name).exists()

    def put(self, name: str, tensors: dict[str, torch.Tensor]) -> None:
        """Write an entry atomically: a reader sees the old entry, or none, or the whole new one."""
        fd, tmp = tempfile.mkstemp(dir=self.dir, suffix=".tmp")
        os.close(fd)
        try:
            save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, tmp)
            usual_modes(tmp)
            os.replace(tmp, self._path(name))
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)

    def get(self, name: str) -> dict[str, torch.Tensor] | None:
        """The entry's tensors, or None when absent."""
        path = self._path(name)
        if not path.exists():
            return None
        try:
            return load_file(path)
        except Exception as err:  # safetensors raises its own error types
            raise DataError(f"{path}: unreadable feature-cache entry ({err}); delete it to rebuild") from err

    def build(
        self, names: Iterable[str], compute: Callable[[str], dict[str, torch.Tensor]], progress: bool = True
    ) -> int:
        """Compute and store every missing entry (``compute(name) -> tensors``); returns how many."""
        todo = [n for n in names if n not in self]
        for name in progress_bar(todo, desc="feature cache", unit="entry", disable=not progress):
            self.put(name, compute(name))
        return len(todo)

    def prune(self) -> list[str]:
        """Delete the directories of every other key under ``root`` (stale caches); returns their keys.
        Only directories named like a key are touched."""
        stale = [
            p for p in self.root.iterdir() if p.is_dir() and _KEY_RE.match(p.name) and p.name != self.key
        ]
        for p in stale:
            shutil.rmtree(p)
        return [p.name for p in stale]
