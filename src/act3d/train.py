"""Act3D training: ``train(config) -> TrainResult`` (also behind ``act3d train`` and the quickstart).

Protocol (the Act3D paper and its public code): AdamW (lr 1e-4, weight decay 5e-4 on weight matrices, none on biases and
norms), optional linear warm-up then constant or cosine learning rate, gradient clipping, bf16
autocast (config ``optim.bf16``), fine stages anchored on the true position.

Reproducible and exactly resumable: model initialisation follows ``seed``; the sample order is a
seeded permutation per epoch and batch ``s`` of rank ``r`` is a pure function of (seed, s, r); the
dataset's own draws are functions of (seed, epoch, index); the ghost points of step ``s`` on rank
``r`` come from a generator re-seeded with (seed, r, s); the learning rate is a function of ``s``.
So N steps + ``resume`` + N steps gives the same losses and weights as 2N steps straight.

Multi-GPU / multi-node: run under ``torchrun`` (DDP; NCCL on CUDA, gloo on CPU). ``optim.batch_size``
is per process; each rank draws a disjoint share of every global batch.

Before any work (model, cache, output folder) the data are checked: files exist, cameras and image
size match, explicit workspace bounds contain every training position (:func:`prepare_data`).

Logged (TensorBoard, ``<output_dir>/logs``; means over ``log.every`` steps and over ranks):
``train/loss/<term>`` for every term of :func:`act3d_loss`, ``train/position_error_stage<s>`` (m;
fine stages are centred on the true position in training, so theirs measure precision within the
ball), ``train/rotation_error_deg``, ``train/gripper_accuracy``, ``train/lr``, ``train/samples_per_s``;
every ``log.val_every`` steps and at the end ``val/*``: the same errors on held-out demos in
evaluation mode (fine stages follow the predictions, the config's evaluation ghost-point count).
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.profiler import record_function
from tqdm import tqdm

from act3d.checkpoint import (
    checkpoints_dir,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    read_train_config,
    save_checkpoint,
)
from act3d.config import ConfigError, TrainConfig, apply_overrides, config_differences
from act3d.data.augment import AugmentConfig
from act3d.data.bounds import WorkspaceBounds, compute_bounds
from act3d.data.dataset import KeyposeDataset, collate
from act3d.data.store import DemoReader
from act3d.feature_cache_features import BackboneFeatureCache
from act3d.model import Act3D, Act3DInputs, Targets, act3d_loss, prediction_errors
from act3d.model.losses import WITHIN_2CM

# fields that may change between a run and its resumption (everything else must match the checkpoint)
RESUMABLE_CHANGES = ("optim.steps", "log.", "checkpoint.", "output_dir", "data.num_workers", "data.cache_dir",
                     "data.in_memory")


@dataclass
class TrainResult:
    """checkpoint: final checkpoint folder (``<out>/checkpoints/<step>``; its ``pretrained_model``
    loads with ``Act3D.from_pretrained`` / ``Act3DPolicy.from_checkpoint``). step: optimizer steps done.
    config: the resolved config (bounds, cameras, image size in ``model``). model: the trained model
    (on the training device, train mode). losses: total loss of every
    step this call ran (this rank). train_metrics / val_metrics: last logged averages (metres, degrees)."""

    checkpoint: Path | None
    step: int
    config: TrainConfig
    model: Act3D | None = None
    losses: list[float] = field(default_factory=list)
    train_metrics: dict[str, float] = field(default_factory=dict)
    val_metrics: dict[str, float] = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# Data: checks, split, bounds
# ----------------------------------------------------------------------------------------------


@dataclass
class TrainData:
    """Datasets and the item indices used for training and validation (indices into each dataset)."""

    train: KeyposeDataset
    train_indices: list[int]
    val: KeyposeDataset | None
    val_indices: list[int]
    bounds: WorkspaceBounds


def _check_files(config: TrainConfig) -> None:
    d = config.data
    if not d.paths:
        raise ConfigError("data.paths: no training demo file given")
    H, W = d.image_size
    for name in ("paths", "val_paths"):
        for i, path in enumerate(getattr(d, name)):
            if not Path(path).is_file():
                raise ConfigError(f"data.{name}[{i}]={path!r}: no such file")
            with DemoReader(path) as reader:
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


def _check_bounds(config: TrainConfig) -> WorkspaceBounds:
    """Explicit model bounds must contain every training end-effector position."""
    m = config.model
    tight = compute_bounds(config.data.paths, margin=0.0)
    lower, upper = np.array(m.workspace_lower), np.array(m.workspace_upper)
    if np.any(tight.lower < lower):
        raise ConfigError(f"model.workspace_lower={list(m.workspace_lower)}: excludes training positions down to "
                          f"{tight.lower.round(4).tolist()} (or set data.auto_bounds=true)")
    if np.any(tight.upper > upper):
        raise ConfigError(f"model.workspace_upper={list(m.workspace_upper)}: excludes training positions up to "
                          f"{tight.upper.round(4).tolist()} (or set data.auto_bounds=true)")
    return WorkspaceBounds(lower, upper)


def _held_out(global_demo: int, fraction: float) -> bool:
    """Every 1/fraction-th demo (by index over all training files) is held out."""
    return math.floor((global_demo + 1) * fraction) > math.floor(global_demo * fraction)


def prepare_data(config: TrainConfig) -> TrainData:
    """Check the data against ``config`` (raising :class:`ConfigError` naming the field), resolve the
    workspace bounds into ``config.model`` (and cameras, image size into ``model.extra``), build the
    datasets and the deterministic train / validation split. Mutates ``config``."""
    config.validate()
    _check_files(config)
    d, m = config.data, config.model
    if d.auto_bounds:
        bounds = compute_bounds(d.paths, margin=d.bounds_margin)
        m.workspace_lower = tuple(float(v) for v in bounds.lower)
        m.workspace_upper = tuple(float(v) for v in bounds.upper)
    else:
        bounds = _check_bounds(config)
    m.validate()
    m.extra.update(cameras=list(d.cameras), image_size=list(d.image_size), workspace_bounds=bounds.to_dict())
    augment = None
    if d.augment:
        center = tuple(float(v) for v in bounds.center) if d.max_yaw > 0 else None
        augment = AugmentConfig(scale_range=tuple(d.scale_range), max_yaw=d.max_yaw, yaw_center=center)
    train = KeyposeDataset(d.paths, d.cameras, augment, d.keyposes_per_item, config.seed, d.in_memory)
    offsets = np.cumsum([0] + [len(r) for r in train.readers])
    train_indices, val_indices, val = list(range(len(train))), [], None
    if d.val_fraction > 0:
        demo_of = [offsets[train.episodes[e].reader] + train.episodes[e].demo for e, _ in train.items]
        val_indices = [i for i, g in enumerate(demo_of) if _held_out(int(g), d.val_fraction)]
        train_indices = [i for i, g in enumerate(demo_of) if not _held_out(int(g), d.val_fraction)]
        if not train_indices or not val_indices:
            raise ConfigError(f"data.val_fraction={d.val_fraction}: leaves {len(train_indices)} training and "
                              f"{len(val_indices)} validation samples from {offsets[-1]} demos")
        val = train if augment is None else KeyposeDataset(d.paths, d.cameras, None, d.keyposes_per_item,
                                                           config.seed, d.in_memory)
    elif d.val_paths:
        val = KeyposeDataset(d.val_paths, d.cameras, None, d.keyposes_per_item, config.seed, d.in_memory)
        val_indices = list(range(len(val)))
    return TrainData(train, train_indices, val, val_indices, bounds)


# ----------------------------------------------------------------------------------------------
# Sampling: batch s of rank r is a function of (seed, s, r)
# ----------------------------------------------------------------------------------------------


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence(list(parts)).generate_state(1, np.uint64)[0]) >> 1  # < 2**63


class StepBatches:
    """Batch sampler over an endless stream. ``groups``: lists of dataset indices; each epoch visits every
    group once, in a seeded order, taking a seeded random member of it (one index per group: every item once
    per epoch; one group per demo: demos equally often, whatever their keypose counts). Global batch ``s``
    takes stream items [s * G, (s + 1) * G), G = batch_size * world; rank r gets its slice.
    Yields lists of (epoch, dataset index) for steps ``start`` .. ``stop - 1``."""

    def __init__(self, groups: Sequence[Sequence[int]], batch_size: int, seed: int, start: int, stop: int,
                 rank: int = 0, world: int = 1):
        self.groups = [list(g) for g in groups]
        if not self.groups or not all(self.groups):
            raise ValueError("StepBatches: needs at least one group, and no empty group")
        self.batch_size, self.seed, self.start, self.stop = batch_size, seed, start, stop
        self.rank, self.world = rank, world
        self._epoch: tuple[int, list[int]] | None = None

    def _stream(self, epoch: int) -> list[int]:
        """The dataset indices of ``epoch``, in order (cached for the current epoch)."""
        if self._epoch is None or self._epoch[0] != epoch:
            g = torch.Generator().manual_seed(_seed(self.seed, epoch))
            order = torch.randperm(len(self.groups), generator=g).tolist()
            pick = torch.rand(len(self.groups), generator=g, dtype=torch.float64).tolist()
            stream = [self.groups[j][min(int(pick[n] * len(self.groups[j])), len(self.groups[j]) - 1)]
                      for n, j in enumerate(order)]
            self._epoch = (epoch, stream)
        return self._epoch[1]

    def batch(self, step: int) -> list[tuple[int, int]]:
        first = (step * self.world + self.rank) * self.batch_size
        out = []
        for p in range(first, first + self.batch_size):
            epoch, i = divmod(p, len(self.groups))
            out.append((epoch, self._stream(epoch)[i]))
        return out

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        return (self.batch(s) for s in range(self.start, self.stop))

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


def sampling_groups(data: TrainData, sample_by: str) -> list[list[int]]:
    """Training indices grouped for :class:`StepBatches`: "keypose" = each its own group (every keypose
    equally often); "episode" = one group per demo (every demo equally often, so a task with 1 keypose per
    demo is trained as often as one with 6)."""
    if sample_by == "keypose":
        return [[i] for i in data.train_indices]
    by_episode: dict[int, list[int]] = {}
    for i in data.train_indices:
        by_episode.setdefault(data.train.items[i][0], []).append(i)
    return list(by_episode.values())


class _EpochItems(torch.utils.data.Dataset):
    """``dataset[(epoch, index)]``: the item drawn as in that epoch, plus cached backbone maps."""

    def __init__(self, dataset: KeyposeDataset, cache: BackboneFeatureCache | None):
        self.dataset, self.cache = dataset, cache

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> dict:
        epoch, index = key
        self.dataset.set_epoch(epoch)
        sample = self.dataset[index]
        if self.cache is not None:
            sample["backbone_features"] = self.cache.features(index)
        return sample


def _collate(items: list[dict]) -> dict:
    batch = collate(items)
    if "backbone_features" in items[0]:
        levels = len(items[0]["backbone_features"])
        batch["backbone_features"] = [torch.stack([it["backbone_features"][i] for it in items]) for i in range(levels)]
    return batch


def _loader(dataset, cache, batches, num_workers: int) -> torch.utils.data.DataLoader:
    return torch.utils.data.DataLoader(_EpochItems(dataset, cache), batch_sampler=batches, collate_fn=_collate,
                                       num_workers=num_workers, persistent_workers=False)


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


# ----------------------------------------------------------------------------------------------
# Optimisation
# ----------------------------------------------------------------------------------------------


def learning_rate(step: int, config: TrainConfig) -> float:
    """Learning rate of optimizer step ``step`` (0-based): linear warm-up, then constant or cosine to 0."""
    o = config.optim
    if step < o.warmup_steps:
        return o.lr * (step + 1) / o.warmup_steps
    if o.schedule == "cosine":
        progress = (step - o.warmup_steps) / max(1, o.steps - o.warmup_steps)
        return o.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))
    return o.lr


def build_optimizer(model: Act3D, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW; weight decay on weight matrices and embeddings only (not biases or norm scales)."""
    params = model.trainable_parameters()
    decay = [p for p in params if p.ndim >= 2]
    no_decay = [p for p in params if p.ndim < 2]
    groups = [{"params": decay, "weight_decay": config.optim.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=config.optim.lr)


def use_bf16(mode: str, device: torch.device) -> bool:
    """"auto": bf16 on CUDA (when supported), fp32 on CPU; "on": bf16 anywhere; "off": fp32."""
    if mode == "auto":
        return device.type == "cuda" and torch.cuda.is_bf16_supported()
    return mode == "on"


# ----------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------


@torch.no_grad()
def evaluate(model: Act3D, dataset: KeyposeDataset, indices: Sequence[int], batch_size: int, device: torch.device,
             bf16: bool = False, seed: int = 0, cache: BackboneFeatureCache | None = None) -> dict[str, float]:
    """Offline metrics on dataset items ``indices`` (eval mode, the config's evaluation ghost points):
    position_error (m, final and per stage), position_within_2cm, rotation_error_deg, gripper_accuracy,
    collision_accuracy (fractions), averaged over samples; and per task ``<task>/position_error``,
    ``<task>/position_within_2cm`` (the mean error hides a task whose keyposes land on the wrong object)."""
    was_training = model.training
    model.eval()
    generator = torch.Generator(device=device).manual_seed(seed)
    chunks = [[(0, i) for i in indices[s:s + batch_size]] for s in range(0, len(indices), batch_size)]
    totals: dict[str, float] = {}
    per_task: dict[str, list[float]] = {}
    count = 0
    for batch in _loader(dataset, cache, chunks, 0):
        inputs, targets, features = batch_to_model(model, batch, device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            out = model(inputs, generator=generator, backbone_features=features)
        n = targets.position.shape[0]
        for k, v in _errors(out, targets).items():
            totals[k] = totals.get(k, 0.0) + v * n
        count += n
        for task, error in zip(batch["task"], (out.position - targets.position).norm(dim=-1).tolist(), strict=True):
            per_task.setdefault(task, []).append(error)
    model.train(was_training)
    metrics = {k: v / count for k, v in totals.items()}
    for task, errors in sorted(per_task.items()):
        metrics[f"{task}/position_error"] = float(np.mean(errors))
        metrics[f"{task}/position_within_2cm"] = float(np.mean(np.array(errors) < WITHIN_2CM))
    return metrics


def _errors(output, targets: Targets) -> dict[str, float]:
    """:func:`prediction_errors` as floats, the rotation error in degrees."""
    errors = {k: float(v) for k, v in prediction_errors(output, targets).items()}
    errors["rotation_error_deg"] = math.degrees(errors.pop("rotation_error"))
    return errors


# ----------------------------------------------------------------------------------------------
# Distributed
# ----------------------------------------------------------------------------------------------


@dataclass
class _Dist:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")
    owns_group: bool = False

    @property
    def main(self) -> bool:
        return self.rank == 0


def _setup(config: TrainConfig) -> _Dist:
    """Device and, under torchrun (WORLD_SIZE > 1), the process group."""
    cuda = config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available())
    if config.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device='cuda': no CUDA device available")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist(device=torch.device("cuda" if cuda else "cpu"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group("nccl" if cuda else "gloo")
    if cuda:
        torch.cuda.set_device(local)
    return _Dist(dist.get_rank(), dist.get_world_size(), torch.device(f"cuda:{local}" if cuda else "cpu"), owns)


def _mean_over_ranks(values: dict[str, float], d: _Dist) -> dict[str, float]:
    if d.world == 1 or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=d.device)
    dist.all_reduce(t)
    return {k: float(v) / d.world for k, v in zip(keys, t.tolist(), strict=True)}


def _check_replicas(model: Act3D, d: _Dist) -> None:
    """Every rank must hold the same weights (a cheap float64 checksum, gathered)."""
    if d.world == 1:
        return
    local = torch.stack([p.detach().double().sum() for p in model.trainable_parameters()]).to(d.device)
    gathered = [torch.empty_like(local) for _ in range(d.world)]
    dist.all_gather(gathered, local)
    if any(not torch.equal(g, gathered[0]) for g in gathered):
        raise RuntimeError("DDP replicas diverged: ranks hold different weights")


# ----------------------------------------------------------------------------------------------
# The loop
# ----------------------------------------------------------------------------------------------


def resume_config(output_dir: str | os.PathLike, overrides: list[str] | None = None) -> TrainConfig:
    """The train config saved in the latest checkpoint of ``output_dir``, with overrides applied."""
    ckpt = latest_checkpoint(output_dir)
    if ckpt is None:
        raise FileNotFoundError(f"{checkpoints_dir(output_dir)}: no checkpoint to resume from")
    raw = apply_overrides(read_train_config(ckpt), list(overrides or []))
    raw["output_dir"] = str(output_dir)
    config = TrainConfig.from_dict(raw)
    config.validate()
    return config


def _check_resume(config: TrainConfig, resume: bool) -> Path | None:
    out = Path(config.output_dir)
    if not resume:
        if list_checkpoints(out):
            raise ConfigError(f"output_dir={str(out)!r}: already holds checkpoints; resume them (--resume) or "
                              "choose another output folder (--out)")
        return None
    ckpt = latest_checkpoint(out)
    if ckpt is None:
        raise FileNotFoundError(f"{checkpoints_dir(out)}: no checkpoint to resume from")
    saved = TrainConfig.from_dict(read_train_config(ckpt))
    changed = [k for k in config_differences(saved, config) if not k.startswith(RESUMABLE_CHANGES)]
    if changed:
        raise ConfigError(f"resume: the config differs from the checkpoint's in {', '.join(changed)} "
                          f"(only {', '.join(RESUMABLE_CHANGES)} may change)")
    return ckpt


def train(config: TrainConfig, resume: bool = False) -> TrainResult:
    """Train (or, with ``resume``, continue from ``<output_dir>/checkpoints/last``) to ``optim.steps``.

    Raises :class:`ConfigError` naming the field before any work when the config or data are wrong.
    """
    config = copy.deepcopy(config)
    data = prepare_data(config)
    ckpt = _check_resume(config, resume)
    d = _setup(config)
    try:
        return _run(config, data, ckpt, d)
    finally:
        if d.owns_group:
            dist.destroy_process_group()


@dataclass
class Training:
    """Everything one rank's loop needs: the model (and its DDP wrapper ``ddp``, or the model itself),
    optimizer, first step, bf16 flag, (train, validation) feature caches and the batch loader."""

    model: Act3D
    ddp: torch.nn.Module
    optimizer: torch.optim.Optimizer
    start: int
    bf16: bool
    caches: tuple
    loader: torch.utils.data.DataLoader


def build_training(config: TrainConfig, data: TrainData, ckpt: Path | None, d: _Dist) -> Training:
    """Model (seeded), optimizer (restored from ``ckpt``), feature caches (built) and the loader of steps
    ``start`` .. ``optim.steps - 1``."""
    torch.manual_seed(config.seed)
    model = Act3D(config.model).to(d.device)
    optimizer = build_optimizer(model, config)
    start = load_checkpoint(ckpt, model, optimizer) if ckpt is not None else 0
    caches = _build_caches(config, data, model, d)
    if config.data.in_memory:
        shared = data.val is data.train and d.main
        data.train.preload(data.train_indices + (data.val_indices if shared else []), progress=d.main)
        if data.val is not None and not shared and d.main:
            data.val.preload(data.val_indices, progress=True)
    # buffers never change in training (frozen encoders stay in eval mode): no need to broadcast them
    ddp = model
    if d.world > 1:
        ids = [d.device.index] if d.device.type == "cuda" else None
        ddp = DistributedDataParallel(model, device_ids=ids, broadcast_buffers=False)
    batches = StepBatches(sampling_groups(data, config.data.sample_by), config.optim.batch_size, config.seed, start,
                          config.optim.steps, d.rank, d.world)
    loader = _loader(data.train, caches[0], batches, config.data.num_workers)
    return Training(model, ddp, optimizer, start, use_bf16(config.optim.bf16, d.device), caches, loader)


def _run(config: TrainConfig, data: TrainData, ckpt: Path | None, d: _Dist) -> TrainResult:
    out = Path(config.output_dir)
    t = build_training(config, data, ckpt, d)
    model, optimizer, start, bf16, caches = t.model, t.optimizer, t.start, t.bf16, t.caches
    total, log_every = config.optim.steps, config.log.every
    generator = torch.Generator(device=d.device)

    writer = None
    if d.main:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "logs"))
        tqdm.write(
            f"act3d train: {len(data.train_indices)} training / {len(data.val_indices)} validation samples, "
            f"{model.num_trainable_parameters():,} trainable parameters, {d.world} process(es) on {d.device}"
            f"{', bf16' if bf16 else ''}\n  checkpoints -> {checkpoints_dir(out)}\n"
            f"  TensorBoard -> {out / 'logs'} (tensorboard --logdir {out / 'logs'})"
        )
    result = TrainResult(checkpoint=ckpt, step=start, config=config, model=model)
    sums: dict[str, float] = {}  # per-step values summed since the last log
    count, seen, tick = 0, 0, time.perf_counter()
    bar = tqdm(total=total, initial=start, unit="step", desc="train", disable=None if d.main else True)
    model.train()
    for step, batch in zip(range(start, total), t.loader, strict=True):
        lr = learning_rate(step, config)
        terms, output, targets = train_step(model, t.ddp, optimizer, batch, step, config, generator, d, bf16)
        loss = float(terms["total"])
        if not math.isfinite(loss):
            raise FloatingPointError(f"step {step}: loss is {loss} ({ {k: float(v) for k, v in terms.items()} })")
        result.losses.append(loss)
        for k, v in {**{f"loss/{k}": float(v) for k, v in terms.items()}, **_errors(output, targets)}.items():
            sums[k] = sums.get(k, 0.0) + v
        count, seen = count + 1, seen + targets.position.shape[0]
        bar.update(1)
        done = step + 1
        if done % log_every == 0 or done == total:
            means = _mean_over_ranks({k: v / count for k, v in sums.items()}, d)
            rate = seen * d.world / (time.perf_counter() - tick)
            result.train_metrics = {**means, "samples_per_s": rate, "lr": lr}
            if writer is not None:
                for k, v in result.train_metrics.items():
                    writer.add_scalar(f"train/{k}", v, done)
                bar.set_postfix(loss=f"{means['loss/total']:.4f}", samples_s=f"{rate:.1f}")
                if bar.disable:  # not a terminal (a log file, CI): a plain line instead of the bar
                    print(f"step {done}/{total}: loss {means['loss/total']:.4f}, {rate:.1f} samples/s, lr {lr:.2e}",
                          flush=True)
            sums, count, seen, tick = {}, 0, 0, time.perf_counter()
        if data.val is not None and (done % config.log.val_every == 0 or done == total):
            result.val_metrics = _validate(model, data, caches[1], config, d, bf16, writer, done)
        if done % config.checkpoint.every == 0 or done == total:
            _check_replicas(model, d)
            if d.main:
                result.checkpoint = save_checkpoint(out, done, model, optimizer, config.to_dict(),
                                                    config.checkpoint.keep_last)
            if d.world > 1:
                dist.barrier()
        result.step = done
    bar.close()
    if writer is not None:
        writer.close()
    if d.main and start < total:
        tqdm.write(f"act3d train: done, step {result.step}, final checkpoint {result.checkpoint}")
    if start >= total:
        result.checkpoint = latest_checkpoint(out)
    return result


def train_step(model: Act3D, ddp: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: dict, step: int,
               config: TrainConfig, generator: torch.Generator, d: _Dist, bf16: bool):
    """One optimizer step on a collated batch: -> (detached loss terms, model output, targets).
    ``ddp`` is ``model`` or its DistributedDataParallel wrapper. Phases are labelled for
    ``torch.profiler`` (``benchmarks/bench_train.py``): to_model, forward, loss, backward, optimizer."""
    for group in optimizer.param_groups:
        group["lr"] = learning_rate(step, config)
    with record_function("to_model"):
        inputs, targets, features = batch_to_model(model, batch, d.device)
    generator.manual_seed(_seed(config.seed, d.rank, step))
    with record_function("forward"), torch.autocast(d.device.type, dtype=torch.bfloat16, enabled=bf16):
        output = ddp(inputs, target_position=targets.position, generator=generator, backbone_features=features)
    with record_function("loss"):
        terms = act3d_loss(output, targets, config.model)
    with record_function("backward"):
        optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
    with record_function("optimizer"):
        if config.optim.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.trainable_parameters(), config.optim.grad_clip)
        optimizer.step()
    return {k: v.detach() for k, v in terms.items()}, output, targets


def _build_caches(config: TrainConfig, data: TrainData, model: Act3D, d: _Dist):
    """(train cache, validation cache), both None unless ``data.feature_cache``; rank 0 computes."""
    if not config.data.feature_cache:
        return None, None
    root = Path(config.data.cache_dir or Path(config.output_dir) / "feature_cache")
    train_cache = BackboneFeatureCache(data.train, root, config.model, config.data.image_size, config.data.in_memory)
    val_cache = None
    if data.val is data.train:
        val_cache = train_cache
    elif data.val is not None:
        val_cache = BackboneFeatureCache(data.val, root, config.model, config.data.image_size, config.data.in_memory)
    if d.main:
        everything = data.train_indices + (data.val_indices if val_cache is train_cache else [])
        train_cache.build(model.backbone, everything, d.device, progress=True)
        if val_cache is not None and val_cache is not train_cache:
            val_cache.build(model.backbone, data.val_indices, d.device, progress=True)
    if d.world > 1:
        dist.barrier()
    if config.data.in_memory:  # every rank holds its own copy: each draws from every item over an epoch
        shared = val_cache is train_cache and d.main
        train_cache.preload(data.train_indices + (data.val_indices if shared else []), progress=d.main)
        if val_cache is not None and not shared and d.main:
            val_cache.preload(data.val_indices, progress=True)
    return train_cache, val_cache


def _validate(model, data: TrainData, cache, config: TrainConfig, d: _Dist, bf16, writer, step) -> dict[str, float]:
    """Validation on rank 0 (the other ranks wait at the next collective)."""
    if not d.main:
        return {}
    metrics = evaluate(model, data.val, data.val_indices, config.optim.batch_size, d.device, bf16, config.seed, cache)
    for k, v in metrics.items():
        writer.add_scalar(f"val/{k}", v, step)
    tasks = sorted(k.split("/")[0] for k in metrics if k.endswith("/position_within_2cm"))
    by_task = ", ".join(f"{t} {metrics[f'{t}/position_within_2cm'] * 100:.0f}%" for t in tasks)
    tqdm.write(f"step {step} validation: position error {metrics['position_error'] * 100:.2f} cm "
               f"(within 2 cm: {metrics['position_within_2cm'] * 100:.0f}%; {by_task}), "
               f"rotation error {metrics['rotation_error_deg']:.1f} deg, "
               f"gripper accuracy {metrics['gripper_accuracy'] * 100:.0f}%")
    return metrics
