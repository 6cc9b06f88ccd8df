"""Tiny demo files and training configs for the training, config and checkpoint tests (CPU, seconds)."""

from __future__ import annotations

import shutil
from pathlib import Path

from fixtures_data import make_demo

from act3d.data.store import DemoWriter
from act3d.train.checkpoint import list_checkpoints
from act3d.train.config import TrainConfig, load_train_config

SIZE = 64
CAMERAS = ("front", "left")


def write_demos(path: Path, n: int = 4, task: str = "lift_box", size: int = SIZE) -> Path:
    """``n`` synthetic demos (5 keyposes each, 64x64, cameras front and left) in one file."""
    with DemoWriter(path) as w:
        for i in range(n):
            w.append(make_demo(task=task, variation=i % 2, size=size, cameras=CAMERAS, seed=i))
    return path


def tiny_config(paths, out: Path, *overrides: str) -> TrainConfig:
    """A few-second training config: raw-RGB backbone, no language, C=24, 90 ghost points."""
    paths = [str(p) for p in ([paths] if isinstance(paths, str | Path) else paths)]
    base = [
        f"data.paths={','.join(paths)}", f"data.cameras={','.join(CAMERAS)}", f"data.image_size=[{SIZE},{SIZE}]",
        "data.augment=false", "model.backbone=none", "model.language=none", "model.embedding_dim=24",
        "model.num_heads=2", "model.num_ghost_points_train=90", "model.num_ghost_points_eval=300",
        "optim.batch_size=4", "optim.steps=4", "optim.lr=1e-3", "log.every=2", "log.val_every=1000",
        "checkpoint.every=2", "checkpoint.keep_last=0", f"output_dir={out}",
    ]
    return load_train_config(None, base + list(overrides))


def interrupt_after(out: Path, step: int) -> None:
    """Leave ``out`` as a run killed right after writing checkpoint ``step``: later checkpoints gone."""
    for later in list_checkpoints(out):
        if int(later.name) > step:
            shutil.rmtree(later)
    (out / "checkpoints" / "last").unlink()
