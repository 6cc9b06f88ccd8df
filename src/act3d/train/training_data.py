"""What training reads: the data checked against the config, the deterministic train / validation split,
the workspace bounds, and a collated batch turned into model inputs."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from act3d.data.augment import AugmentConfig
from act3d.data.bounds import WorkspaceBounds, compute_bounds
from act3d.data.dataset import KeyposeDataset
from act3d.data.schema import sim_render_quality
from act3d.data.store import DemoReader
from act3d.model import Act3D, Act3DInputs, Targets
from act3d.train.config import ConfigError, TrainConfig


@dataclass
class TrainData:
    """Datasets and the item indices used for training and validation (indices into each dataset)."""

    train: KeyposeDataset
    train_indices: list[int]
    val: KeyposeDataset | None
    val_indices: list[int]
    bounds: WorkspaceBounds


def _open_files(config: TrainConfig, name: str) -> list[DemoReader]:
    """A reader of each file in ``data.<name>`` (paths or val_paths), every demo checked (the reader's one check
    of a stored demo: a file ``act3d data validate`` rejects raises DataError here, before any work) and matched
    against the config's cameras and image size. The readers are shared by the bounds and the datasets, so
    each demo is checked once."""
    d = config.data
    H, W = d.image_size
    readers = []
    for i, path in enumerate(getattr(d, name)):
        if not Path(path).is_file():
            raise ConfigError(f"data.{name}[{i}]={path!r}: no such file")
        reader = DemoReader(path)
        readers.append(reader)
        for view in reader:
            missing = [c for c in d.cameras if c not in view.cameras]
            if missing:
                raise ConfigError(f"data.cameras: {view.where} has no camera {missing} (has {view.cameras})")
            for cam in d.cameras:
                if view.image_size(cam) != (H, W):
                    h, w = view.image_size(cam)
                    raise ConfigError(
                        f"data.image_size={[H, W]}: {view.where} camera {cam!r} images are {h}x{w} "
                        f"(set data.image_size=[{h}, {w}] or re-import the data at {H}x{W})"
                    )
    return readers


def _check_bounds(config: TrainConfig, readers: list[DemoReader]) -> WorkspaceBounds:
    """Explicit model bounds must contain every training end-effector position."""
    m = config.model
    tight = compute_bounds(readers, margin=0.0)
    lower, upper = np.array(m.workspace_lower), np.array(m.workspace_upper)
    if np.any(tight.lower < lower):
        raise ConfigError(f"model.workspace_lower={list(m.workspace_lower)}: excludes training positions down to "
                          f"{tight.lower.round(4).tolist()} (or set data.auto_bounds=true)")
    if np.any(tight.upper > upper):
        raise ConfigError(f"model.workspace_upper={list(m.workspace_upper)}: excludes training positions up to "
                          f"{tight.upper.round(4).tolist()} (or set data.auto_bounds=true)")
    return WorkspaceBounds(lower, upper)


def _render_quality(readers: list[DemoReader]) -> str | None:
    """The simulator's render preset of the simulator-recorded demos among ``readers`` (``None`` if
    there are none). An evaluation renders with one preset, so demos of two presets raise ConfigError."""
    seen: dict[str, str] = {}  # preset -> the first demo that has it
    for reader in readers:
        for view in reader:
            quality = sim_render_quality(view.metadata)
            if quality is not None:
                seen.setdefault(quality, view.where)
    if len(seen) > 1:
        raise ConfigError("data.paths: the simulator demos were rendered with different render qualities ("
                          + "; ".join(f"{q!r}: {where}" for q, where in seen.items())
                          + "); train on demos of one render quality (act3d sim demos --render-quality)")
    return next(iter(seen), None)


def _held_out(global_demo: int, fraction: float) -> bool:
    """Every 1/fraction-th demo (by index over all training files) is held out."""
    return math.floor((global_demo + 1) * fraction) > math.floor(global_demo * fraction)


def prepare_data(config: TrainConfig) -> TrainData:
    """Check the data against ``config`` (raising :class:`ConfigError` naming the field), resolve the workspace
    bounds into ``config.model`` (and cameras, image size and the simulator demos' render quality into
    ``model.extra``), build the datasets and the deterministic train / validation split. Mutates ``config``."""
    config.validate()
    d, m = config.data, config.model
    if not d.paths:
        raise ConfigError("data.paths: no training demo file given")
    readers, val_readers = _open_files(config, "paths"), _open_files(config, "val_paths")
    if d.auto_bounds:
        bounds = compute_bounds(readers, margin=d.bounds_margin)
        m.workspace_lower = tuple(float(v) for v in bounds.lower)
        m.workspace_upper = tuple(float(v) for v in bounds.upper)
    else:
        bounds = _check_bounds(config, readers)
    m.validate()
    m.extra.update(cameras=list(d.cameras), image_size=list(d.image_size), workspace_bounds=bounds.to_dict())
    quality = _render_quality(readers + val_readers)
    if quality is not None:
        m.extra["render_quality"] = quality
    augment = None
    if d.augment:
        center = tuple(float(v) for v in bounds.center) if d.max_yaw > 0 else None
        scale = tuple(d.scale_range) if d.scale_range is not None else None
        augment = AugmentConfig(scale_range=scale, max_yaw=d.max_yaw, yaw_center=center)
    train = KeyposeDataset(readers, d.cameras, augment, d.keyposes_per_item, config.seed, d.in_memory)
    offsets = np.cumsum([0] + [len(r) for r in train.readers])
    train_indices, val_indices, val = list(range(len(train))), [], None
    if d.val_fraction > 0:
        demo_of = [offsets[train.episodes[e].reader] + train.episodes[e].demo for e, _ in train.items]
        val_indices = [i for i, g in enumerate(demo_of) if _held_out(int(g), d.val_fraction)]
        train_indices = [i for i, g in enumerate(demo_of) if not _held_out(int(g), d.val_fraction)]
        if not train_indices or not val_indices:
            raise ConfigError(f"data.val_fraction={d.val_fraction}: leaves {len(train_indices)} training and "
                              f"{len(val_indices)} validation samples from {offsets[-1]} demos")
        val = train if augment is None else KeyposeDataset(readers, d.cameras, None, d.keyposes_per_item,
                                                           config.seed, d.in_memory)
    elif d.val_paths:
        val = KeyposeDataset(val_readers, d.cameras, None, d.keyposes_per_item, config.seed, d.in_memory)
        val_indices = list(range(len(val)))
    return TrainData(train, train_indices, val, val_indices, bounds)


def batch_to_model(model: Act3D, batch: dict, device: torch.device):
    """A collated batch -> (Act3DInputs, Targets, backbone_features or None) on ``device``."""
    tokens, mask = model.encode_instructions(batch["instruction"])
    inputs = Act3DInputs(batch["rgb"], batch["xyz"], batch["valid"], batch["ee_position"], batch["ee_quat"],
                         batch["gripper_open"], tokens, mask).to(device)
    targets = Targets(*(batch[k].to(device) for k in ("target_position", "target_quat", "target_gripper_open",
                                                      "target_ignore_collisions")))
    features = batch.get("backbone_features")
    if features is not None:
        # float32 and channels_last like the backbone's own outputs (the fine-token gather is far faster so),
        # in one copy per level
        features = [f.flatten(0, 1).to(device, torch.float32, memory_format=torch.channels_last) for f in features]
    return inputs, targets, features
