"""Writes that a reader sees whole or not at all: build beside the target, then rename into place."""

from __future__ import annotations

import os
import shutil
from pathlib import Path


def usual_modes(path: Path) -> None:
    """Give ``path`` (a file, or a folder and everything below it) the umask's usual modes.
    ``tempfile.mkdtemp`` / ``mkstemp`` and safetensors create private (0700 / 0600) entries, which
    would leave checkpoints unreadable to the other users of a shared disk."""
    umask = os.umask(0)  # reading the umask means setting it: put it straight back
    os.umask(umask)
    path = Path(path)
    entries = [path] + (sorted(path.rglob("*")) if path.is_dir() else [])
    for entry in entries:
        if not entry.is_symlink():
            entry.chmod((0o777 if entry.is_dir() else 0o666) & ~umask)


def replace_directory(tmp: Path, final: Path) -> None:
    """Move the finished folder ``tmp`` (on the same file system) to ``final``, replacing any folder
    already there; a reader of ``final`` sees the old folder or the new one, never a mix."""
    if final.exists():
        old = final.with_name(f".{final.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file beside it and a rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
