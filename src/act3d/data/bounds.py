"""Workspace bounds: the box the ghost points are sampled in, computed from the training data.

Like the reference, per-task min / max of the gripper path, union over tasks, +/- a margin. We use
every control-step end-effector position (which contains every keypose and the interpolated path
between them, as actually executed). Store :meth:`WorkspaceBounds.to_dict` with the model config so
training and inference use the same box.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from act3d.data.schema import DataError
from act3d.data.store import DemoReader


@dataclass
class WorkspaceBounds:
    """Axis-aligned box in the world frame: lower (3,), upper (3,) metres.
    tasks: per-task boxes (with the same margin) when computed per task; the box is their union."""

    lower: np.ndarray
    upper: np.ndarray
    tasks: dict[str, WorkspaceBounds] = field(default_factory=dict)

    def __post_init__(self):
        self.lower = np.asarray(self.lower, dtype=np.float64).reshape(-1)
        self.upper = np.asarray(self.upper, dtype=np.float64).reshape(-1)
        if self.lower.shape != (3,) or self.upper.shape != (3,):
            raise DataError(
                f"WorkspaceBounds: lower / upper must be (3,), got {self.lower.shape}, {self.upper.shape}"
            )
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            raise DataError("WorkspaceBounds: lower / upper must be finite")
        if np.any(self.lower > self.upper):
            raise DataError(f"WorkspaceBounds: lower {self.lower} exceeds upper {self.upper}")

    @property
    def center(self) -> np.ndarray:
        return (self.lower + self.upper) / 2

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) points -> (...,) bool, inside the closed box."""
        p = np.asarray(points)
        return np.all((p >= self.lower) & (p <= self.upper), axis=-1)

    def to_dict(self) -> dict:
        """JSON-ready: {"lower": [3], "upper": [3], "tasks": {name: {...}}}."""
        out = {"lower": self.lower.tolist(), "upper": self.upper.tolist()}
        if self.tasks:
            out["tasks"] = {name: b.to_dict() for name, b in self.tasks.items()}
        return out

    @classmethod
    def from_dict(cls, d: dict) -> WorkspaceBounds:
        try:
            tasks = {name: cls.from_dict(t) for name, t in d.get("tasks", {}).items()}
            return cls(lower=d["lower"], upper=d["upper"], tasks=tasks)
        except (KeyError, TypeError, AttributeError) as err:
            raise DataError(f"WorkspaceBounds.from_dict: need 'lower' and 'upper' lists ({err!r})") from None


Source = DemoReader | str | os.PathLike


def _readers(source: Source | Iterable[Source]) -> list[DemoReader]:
    if isinstance(source, DemoReader | str | os.PathLike):
        source = [source]
    return [s if isinstance(s, DemoReader) else DemoReader(s) for s in source]


def compute_bounds(
    source: Source | Iterable[Source], margin: float = 0.04, per_task: bool = True
) -> WorkspaceBounds:
    """Bounds of every end-effector position in one or more demo files, grown by ``margin`` metres.

    Returns the union box; with ``per_task`` its ``tasks`` holds each task's own box.
    """
    if margin < 0:
        raise DataError(f"compute_bounds: margin must be >= 0, got {margin}")
    lo: dict[str, np.ndarray] = {}
    hi: dict[str, np.ndarray] = {}
    for reader in _readers(source):
        for view in reader:
            pos = np.asarray(view.step("ee_position"), dtype=np.float64)
            if pos.ndim != 2 or pos.shape[1] != 3 or not np.all(np.isfinite(pos)):
                raise DataError(f"{view.where}: ee_position must be finite (T, 3), got shape {pos.shape}")
            lo[view.task] = np.minimum(lo.get(view.task, np.inf), pos.min(0))
            hi[view.task] = np.maximum(hi.get(view.task, -np.inf), pos.max(0))
    if not lo:
        raise DataError("compute_bounds: no demos in the given files")
    tasks = {t: WorkspaceBounds(lo[t] - margin, hi[t] + margin) for t in sorted(lo)}
    union = WorkspaceBounds(
        np.min([b.lower for b in tasks.values()], 0),
        np.max([b.upper for b in tasks.values()], 0),
        tasks=tasks if per_task else {},
    )
    return union
