"""The one training configuration: model, data, optimisation, logging and checkpoints in one dataclass.

A run is described by a named config file (``configs/<name>.json`` or ``.toml``, or any path) merged
over the defaults below, plus command-line overrides ``section.field=value`` (value parsed as JSON,
else taken as a string; every list field also takes a comma-separated string, ``data.cameras=front,wrist``,
``model.ball_diameters=0.16,0.04``):

    config = load_train_config("cpu-quickstart", ["optim.lr=3e-4", "model.embedding_dim=120"])

Unknown keys and wrong types are rejected by name (:class:`ConfigError`, by :mod:`act3d.typed_config`)
while loading, ranges by :meth:`TrainConfig.validate`; checks that
need the data files (existence, cameras, image size, workspace bounds) run in :mod:`act3d.train`
before any work starts.
"""

from __future__ import annotations

import copy
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from act3d import typed_config
from act3d.model.config import Act3DConfig, ConfigError
from act3d.model.precision import BF16_MODES
from act3d.typed_config import STRICT, CommaList

SCHEDULES = ("constant", "cosine")
DEVICES = ("auto", "cpu", "cuda")


@dataclass
class DataConfig:
    """Demo files and how samples are drawn from them.

    paths: training demo files (.hdf5). val_paths: held-out demo files; or, when empty, val_fraction
    of the training files' demos is held out (every 1/val_fraction-th demo, by index: deterministic).
    cameras: camera names in model order. image_size: [H, W] pixels; the stored images must have it.
    augment: random rescale-crop with scale_range (one scale, as the public code; null = none); max_yaw radians
    about the workspace centre (0 = off). keyposes_per_item: None = one keypose per sample; n = up to n consecutive
    keyposes of one episode per sample (as the reference batches).
    sample_by: "keypose" = every training item equally often; "episode" = every demo equally often (a random
    item of it each time), so tasks with few keyposes per demo are not under-trained in a multi-task mix.
    auto_bounds: true = workspace box from the training data (+ bounds_margin metres), written into
    model.workspace_lower/upper; false = model.workspace_lower/upper as given (checked against the data).
    feature_cache: precompute the frozen backbone's maps once per stored frame (needs no rescale-crop, i.e.
    augment=false or scale_range=null: a yaw rotation keeps the images; a frozen backbone and
    keyposes_per_item=None); cache_dir defaults to <output_dir>/feature_cache.
    in_memory: keep decoded frames (and feature-cache entries) in RAM after their first read: the same
    samples without the per-step gzip HDF5 reads; about 0.46 MB + 0.9 MB per stored frame for 4 cameras at
    128x128 (x4 at 256x256), per training process, so only for data that fits in memory.
    """

    __pydantic_config__ = STRICT

    paths: CommaList[list[str]] = field(default_factory=list)
    val_paths: CommaList[list[str]] = field(default_factory=list)
    val_fraction: float = 0.0
    cameras: CommaList[list[str]] = field(default_factory=lambda: ["front", "left_shoulder", "right_shoulder", "wrist"])
    image_size: CommaList[tuple[int, int]] = (256, 256)
    augment: bool = True
    scale_range: CommaList[tuple[float, float]] | None = (0.75, 1.25)
    max_yaw: float = 0.0
    keyposes_per_item: int | None = None
    sample_by: str = "keypose"
    auto_bounds: bool = True
    bounds_margin: float = 0.04
    feature_cache: bool = False
    cache_dir: str | None = None
    in_memory: bool = False
    num_workers: int = 0


@dataclass
class OptimConfig:
    """AdamW (paper: lr 1e-4, weight decay 5e-4), per-process batch size, total steps.

    warmup_steps: linear warm-up from 0; schedule: "constant" or "cosine" (to 0 at ``steps``).
    restart_step: cosine only: the step from which the cosine runs (from ``lr`` down to 0 at ``steps``);
    0 = from the end of the warm-up. ``act3d train --resume --extend`` sets it to the resume step when a
    run is extended to more steps (the steps before it ran under the checkpoint's own schedule).
    grad_clip: max global gradient norm (0 = off). bf16: autocast in bfloat16 — "auto" = on for CUDA,
    off on CPU; "on" forces it on either device; "off" = float32.
    minutes: a wall-clock budget for the whole ``train`` call (feature cache, validations included): after the
    warm-up or a tenth of ``steps`` (the later) the run times itself and sets ``steps`` to what fits, at most
    the configured ``steps``; the cosine begins there (``restart_step`` is set to it); it decides again at each
    later regular validation (the cosine's start moved so the rate goes on from where it is); after the decision
    the budget is a deadline too: steps that slow down stop the run early, inside it (:mod:`act3d.train.budget`).
    None = exactly ``steps``.
    """

    __pydantic_config__ = STRICT

    lr: float = 1e-4
    weight_decay: float = 5e-4
    batch_size: int = 16
    steps: int = 200_000
    warmup_steps: int = 0
    schedule: str = "constant"
    restart_step: int = 0
    grad_clip: float = 1.0
    bf16: str = "auto"
    minutes: float | None = None


@dataclass
class LogConfig:
    """Intervals in optimizer steps. TensorBoard logs go to <output_dir>/logs."""

    __pydantic_config__ = STRICT

    every: int = 50
    val_every: int = 1000


@dataclass
class CheckpointConfig:
    """Save every ``every`` steps and at the end; keep the newest ``keep_last`` (0 = keep all)."""

    __pydantic_config__ = STRICT

    every: int = 5000
    keep_last: int = 3


@dataclass
class TrainConfig(typed_config.TypedConfig):
    """Everything a training run depends on; saved as train_config.json in every checkpoint."""

    __pydantic_config__ = STRICT
    # options tried and not adopted (their runs: docs/results/); old checkpoints hold them switched off
    RETIRED = {**{f"model.{name}": value for name, value in Act3DConfig.RETIRED.items()},
               "data.task_weights": ({}, "act3d commit 4f6c380"), "data.keypose_focus": (None, "act3d commit 4f6c380")}

    model: Act3DConfig = field(default_factory=Act3DConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    log: LogConfig = field(default_factory=LogConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    seed: int = 0
    device: str = "auto"
    output_dir: str = "outputs/train"

    # --- serialisation ---
    def validate(self) -> None:
        """Checks that need no file; raises :class:`ConfigError` naming the field."""
        self.model.validate()
        d, o = self.data, self.optim
        if not d.cameras:
            raise ConfigError("data.cameras: needs at least one camera")
        if len(set(d.cameras)) != len(d.cameras):
            raise ConfigError(f"data.cameras={d.cameras}: names must be unique")
        if len(d.image_size) != 2 or any(s <= 0 or s % 32 for s in d.image_size):
            raise ConfigError(f"data.image_size={list(d.image_size)}: needs [H, W], positive multiples of 32")
        if not 0.0 <= d.val_fraction < 1.0:
            raise ConfigError(f"data.val_fraction={d.val_fraction}: must be in [0, 1)")
        if d.val_paths and d.val_fraction:
            raise ConfigError("data.val_fraction: set it or data.val_paths, not both")
        if d.scale_range is not None and not 0 < d.scale_range[0] <= d.scale_range[1]:
            raise ConfigError(f"data.scale_range={list(d.scale_range)}: needs 0 < min <= max")
        if d.max_yaw < 0:
            raise ConfigError(f"data.max_yaw={d.max_yaw}: must be >= 0")
        if d.keyposes_per_item is not None and d.keyposes_per_item < 1:
            raise ConfigError(f"data.keyposes_per_item={d.keyposes_per_item}: must be >= 1 or null")
        if d.sample_by not in ("keypose", "episode"):
            raise ConfigError(f"data.sample_by={d.sample_by!r}: must be 'keypose' or 'episode'")
        if d.bounds_margin < 0:
            raise ConfigError(f"data.bounds_margin={d.bounds_margin}: must be >= 0")
        if d.num_workers < 0:
            raise ConfigError(f"data.num_workers={d.num_workers}: must be >= 0")
        if d.feature_cache:
            if d.augment and d.scale_range is not None:
                raise ConfigError("data.feature_cache: needs data.augment=false or data.scale_range=null (rescale-crop "
                                  "changes the images, so the features; a yaw rotation alone keeps them)")
            if self.model.backbone == "none":
                raise ConfigError("data.feature_cache: model.backbone='none' is trainable, nothing to cache")
            if d.keyposes_per_item is not None:
                raise ConfigError("data.feature_cache: needs data.keyposes_per_item=null")
        for name in ("lr", "batch_size", "steps"):
            if getattr(o, name) <= 0:
                raise ConfigError(f"optim.{name}={getattr(o, name)}: must be > 0")
        for name in ("weight_decay", "warmup_steps", "grad_clip", "restart_step"):
            if getattr(o, name) < 0:
                raise ConfigError(f"optim.{name}={getattr(o, name)}: must be >= 0")
        if o.schedule not in SCHEDULES:
            raise ConfigError(f"optim.schedule={o.schedule!r}: must be one of {SCHEDULES}")
        if o.restart_step >= o.steps:
            raise ConfigError(f"optim.restart_step={o.restart_step}: must be below optim.steps={o.steps}")
        if o.minutes is not None:
            if not o.minutes > 0:
                raise ConfigError(f"optim.minutes={o.minutes}: must be > 0 (or null for exactly optim.steps)")
            from act3d.train.budget import decision_step

            decide = decision_step(o.warmup_steps, o.steps)
            if not 2 <= decide < o.steps:
                raise ConfigError(f"optim.minutes: the run decides its step count at step {decide} (the larger of "
                                  f"optim.warmup_steps={o.warmup_steps} and a tenth of optim.steps={o.steps}), "
                                  "which must be at least 2 and below optim.steps")
        if o.bf16 not in BF16_MODES:
            raise ConfigError(f"optim.bf16={o.bf16!r}: must be one of {BF16_MODES}")
        for name in ("every", "val_every"):
            if getattr(self.log, name) <= 0:
                raise ConfigError(f"log.{name}={getattr(self.log, name)}: must be > 0")
        if self.checkpoint.every <= 0:
            raise ConfigError(f"checkpoint.every={self.checkpoint.every}: must be > 0")
        if self.checkpoint.keep_last < 0:
            raise ConfigError(f"checkpoint.keep_last={self.checkpoint.keep_last}: must be >= 0")
        if self.device not in DEVICES:
            raise ConfigError(f"device={self.device!r}: must be one of {DEVICES}")


# ----------------------------------------------------------------------------------------------
# Loading: named file + overrides
# ----------------------------------------------------------------------------------------------


def find_config(name_or_path: str | Path) -> Path:
    """A config file by path, or by name in ./configs (your own), then the named configs shipped in the
    package (``act3d/configs/``); .json before .toml."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    folders = (Path.cwd() / "configs", Path(__file__).resolve().parents[1] / "configs")  # act3d/configs
    for folder in folders:
        for suffix in (".json", ".toml"):
            candidate = folder / f"{name_or_path}{suffix}"
            if candidate.is_file():
                return candidate
    known = sorted({p.stem for folder in folders for ext in ("json", "toml") for p in folder.glob(f"*.{ext}")})
    raise FileNotFoundError(f"config {str(name_or_path)!r}: no such file or named config (known: {known})")


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The raw dict of a JSON or TOML config file."""
    path = Path(path)
    try:
        if path.suffix == ".toml":
            return tomllib.loads(path.read_text())
        return json.loads(path.read_text())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: cannot parse ({err})") from err


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """A copy of ``raw`` with each ``dotted.key=value`` applied (value: JSON, else a string)."""
    raw = copy.deepcopy(raw)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r}: expected section.field=value")
        value = typed_config.parse_value(text)
        parts = key.strip().split(".")
        node = raw
        for i, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {item!r}: {'.'.join(parts[:i + 1])} is not a section")
            node = child
        node[parts[-1]] = value
    return raw


def load_train_config(name_or_path: str | Path | None, overrides: list[str] | None = None) -> TrainConfig:
    """Named config (or path; None = defaults) + overrides -> validated :class:`TrainConfig`.

    Explicit ``model.workspace_lower/upper`` without ``data.auto_bounds`` imply ``auto_bounds=false``.
    """
    raw = read_config_file(find_config(name_or_path)) if name_or_path is not None else {}
    raw = apply_overrides(raw, list(overrides or []))
    model, data = raw.get("model", {}), raw.get("data", {})
    if isinstance(model, dict) and isinstance(data, dict) and "auto_bounds" not in data:
        if "workspace_lower" in model or "workspace_upper" in model:
            raw.setdefault("data", {})["auto_bounds"] = False
    config = TrainConfig.from_dict(raw)
    config.validate()
    return config


def config_differences(a: TrainConfig, b: TrainConfig) -> list[str]:
    """Dotted names of the fields that differ (``model.extra`` ignored)."""
    da, db = _flatten(a.to_dict()), _flatten(b.to_dict())
    return sorted(k for k in set(da) | set(db) if not k.startswith("model.extra") and da.get(k) != db.get(k))


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and k != "extra":
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
