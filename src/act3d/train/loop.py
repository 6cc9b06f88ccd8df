"""Act3D training: ``train(config) -> TrainResult`` (also behind ``act3d train`` and the quickstart).

Protocol (the Act3D paper and its public code): AdamW (lr 1e-4, weight decay 5e-4 on weight matrices, none on biases and
norms), optional linear warm-up then constant or cosine learning rate, gradient clipping, bf16
autocast (config ``optim.bf16``), fine stages anchored on the true position.

Reproducible and exactly resumable: model initialisation follows ``seed``; the sample order is a
seeded permutation per epoch and batch ``s`` of rank ``r`` is a pure function of (seed, s, r); the
dataset's own draws are functions of (seed, epoch, index); the ghost points of step ``s`` on rank
``r`` come from a generator re-seeded with (seed, r, s); the learning rate is a function of ``s``.
So a run interrupted at step N and resumed gives the same losses and weights as the run straight
(what may change on resuming, and ``--extend``: :mod:`act3d.train.resume`). With ``optim.minutes`` the
step count is decided by a time budget (:mod:`act3d.train.budget`).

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
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.profiler import record_function
from tqdm import tqdm

from act3d.model import Act3D, act3d_loss
from act3d.model.precision import use_bf16
from act3d.train.budget import RunSteps, begin_budget
from act3d.train.checkpoint import (
    checkpoints_dir,
    latest_checkpoint,
    load_checkpoint,
    read_train_config,
    remove_stale_temporaries,
    save_checkpoint,
)
from act3d.train.config import TrainConfig
from act3d.train.distributed import (
    DistContext,
    check_replicas,
    mean_over_ranks,
    on_main_while_others_wait,
    setup_distributed,
)
from act3d.train.features import BackboneFeatureCache
from act3d.train.optim import build_optimizer, learning_rate
from act3d.train.resume import check_resume
from act3d.train.sampling import StepBatches, make_loader, sampling_groups, stream_seed
from act3d.train.training_data import TrainData, batch_to_model, prepare_data
from act3d.train.validation import error_floats, validate_and_log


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


def train(config: TrainConfig, resume: bool = False) -> TrainResult:
    """Train (or, with ``resume``, continue from ``<output_dir>/checkpoints/last``) to ``optim.steps``.

    Raises :class:`ConfigError` naming the field before any work when the config or data are wrong.
    """
    started = time.perf_counter()
    config = copy.deepcopy(config)
    data = prepare_data(config)
    ckpt = check_resume(config, resume, int(os.environ.get("WORLD_SIZE", "1")))
    d = setup_distributed(config)
    try:
        return _run(config, data, ckpt, d, started)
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


def build_training(config: TrainConfig, data: TrainData, ckpt: Path | None, d: DistContext) -> Training:
    """Model (seeded), optimizer (restored from ``ckpt``), feature caches (built) and the loader of steps
    ``start`` .. ``optim.steps - 1``."""
    torch.manual_seed(config.seed)
    model = Act3D(config.model).to(d.device)
    optimizer = build_optimizer(model, config)
    start = load_checkpoint(ckpt, model, optimizer) if ckpt is not None else 0
    caches = _build_caches(config, data, model, d)
    if config.data.in_memory:
        _preload(data.train, data.val, data, d)
    # buffers never change in training (frozen encoders stay in eval mode): no need to sync them before
    # every forward (DDP still syncs them once at construction; they are equal on every rank then)
    ddp = model
    if d.world > 1:
        ids = [d.device.index] if d.device.type == "cuda" else None
        ddp = DistributedDataParallel(model, device_ids=ids, forward_sync_buffers=False)
    batches = StepBatches(sampling_groups(data, config.data.sample_by), config.optim.batch_size, config.seed, start,
                          config.optim.steps, d.rank, d.world)
    loader = make_loader(data.train, caches[0], batches, config.data.num_workers)
    return Training(model, ddp, optimizer, start, use_bf16(config.optim.bf16, d.device), caches, loader)


def _run(config: TrainConfig, data: TrainData, ckpt: Path | None, d: DistContext, started: float) -> TrainResult:
    out = Path(config.output_dir)
    if ckpt is None:
        begin_budget(config)  # with optim.minutes, the cosine begins where the budget decides
    elif d.main:
        remove_stale_temporaries(checkpoints_dir(out))
    t = build_training(config, data, ckpt, d)
    model, start = t.model, t.start
    steps = RunSteps(config, d, started, start, validating=data.val is not None)
    writer = _start_logging(config, data, t, ckpt, d)
    result = TrainResult(checkpoint=ckpt, step=start, config=config, model=model)
    log = _TrainLog(config, d, writer)
    generator = torch.Generator(device=d.device)
    bar = tqdm(total=steps.total, initial=start, unit="step", desc="train", disable=None if d.main else True)
    batches = iter(t.loader)

    def validate(done: int, total: int, force: bool) -> float:
        """Validate after step ``done`` when it is due (every ``log.val_every`` steps, the last, or ``force``):
        its seconds, 0 when none ran."""
        if data.val is None or not (force or done % config.log.val_every == 0 or done == total):
            return 0.0
        tick = time.perf_counter()
        result.val_metrics = validate_and_log(model, data, t.caches[1], config, d, t.bf16, writer, done)
        return time.perf_counter() - tick

    model.train()
    done = start
    while done < steps.total:
        terms, output, targets = train_step(model, t.ddp, t.optimizer, next(batches), done, config, generator, d,
                                            t.bf16)
        result.losses.append(_finite(terms, done))
        done += 1
        bar.update(1)
        log.add(terms, output, targets, done, steps.total, learning_rate(done - 1, config), bar, result)
        if steps.after_step(done, validate) != bar.total:
            bar.total = steps.total
            bar.refresh()
        if done % config.checkpoint.every == 0 or done == steps.total:
            result.checkpoint = _save(out, done, t, config, d) or result.checkpoint
        result.step = done
    bar.close()
    if writer is not None:
        writer.close()
    if d.main and start < steps.total:
        tqdm.write(f"act3d train: done, step {result.step}, final checkpoint {result.checkpoint}")
    if start >= steps.total:
        result.checkpoint = latest_checkpoint(out)
    return result


def _finite(terms: dict[str, torch.Tensor], step: int) -> float:
    """The step's total loss, or :class:`FloatingPointError` naming every term when it is not finite."""
    loss = float(terms["total"])
    if not math.isfinite(loss):
        raise FloatingPointError(f"step {step}: loss is {loss} ({ {k: float(v) for k, v in terms.items()} })")
    return loss


class _TrainLog:
    """Sums the training metrics of each step and, every ``log.every`` steps (and at the last), writes their
    means over the steps and ranks to TensorBoard and the progress bar (a plain line where it is no terminal)."""

    def __init__(self, config: TrainConfig, d: DistContext, writer):
        self.every, self.d, self.writer = config.log.every, d, writer
        self._reset()

    def _reset(self) -> None:
        self.sums: dict[str, float] = {}
        self.count, self.seen, self.tick = 0, 0, time.perf_counter()

    def add(self, terms, output, targets, done: int, total: int, lr: float, bar, result: TrainResult) -> None:
        values = {**{f"loss/{k}": float(v) for k, v in terms.items()}, **error_floats(output, targets)}
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.count, self.seen = self.count + 1, self.seen + targets.position.shape[0]
        if done % self.every and done != total:
            return
        means = mean_over_ranks({k: v / self.count for k, v in self.sums.items()}, self.d)
        rate = self.seen * self.d.world / (time.perf_counter() - self.tick)
        result.train_metrics = {**means, "samples_per_s": rate, "lr": lr}
        if self.writer is not None:
            for k, v in result.train_metrics.items():
                self.writer.add_scalar(f"train/{k}", v, done)
            bar.set_postfix(loss=f"{means['loss/total']:.4f}", samples_s=f"{rate:.1f}")
            if bar.disable:  # not a terminal (a log file, CI): a plain line instead of the bar
                print(f"step {done}/{total}: loss {means['loss/total']:.4f}, {rate:.1f} samples/s, lr {lr:.2e}",
                      flush=True)
        self._reset()


def _start_logging(config: TrainConfig, data: TrainData, t: Training, ckpt: Path | None, d: DistContext):
    """On the main rank: the TensorBoard writer and the run's opening lines; None on the others."""
    if not d.main:
        return None
    from torch.utils.tensorboard import SummaryWriter

    out = Path(config.output_dir)
    writer = SummaryWriter(log_dir=str(out / "logs"))
    tqdm.write(
        f"act3d train: {len(data.train_indices)} training / {len(data.val_indices)} validation samples, "
        f"{t.model.num_trainable_parameters():,} trainable parameters, {d.world} process(es) on {d.device}"
        f"{', bf16' if t.bf16 else ''}\n  checkpoints -> {checkpoints_dir(out)}\n"
        f"  TensorBoard -> {out / 'logs'} (tensorboard --logdir {out / 'logs'})"
    )
    o, start = config.optim, t.start
    if ckpt is not None and o.schedule == "cosine" and o.restart_step == start > 0:
        saved = TrainConfig.from_dict(read_train_config(ckpt))
        tqdm.write(f"act3d train: extending the run at step {start} to {o.steps}: the cosine learning rate restarts "
                   f"at {learning_rate(start, config):.2e} (the checkpoint's schedule: "
                   f"{learning_rate(start, saved):.2e}) and decays to 0 at step {o.steps}")
    return writer


def _save(out: Path, done: int, t: Training, config: TrainConfig, d: DistContext) -> Path | None:
    """Checkpoint ``done`` (written by the main rank, after checking the replicas agree): its folder on the main
    rank, None on the others."""
    check_replicas(t.model, d)
    path = None
    if d.main:
        path = save_checkpoint(out, done, t.model, t.optimizer, config.to_dict(), config.checkpoint.keep_last,
                               world_size=d.world)
    if d.world > 1:
        dist.barrier()
    return path


def train_step(model: Act3D, ddp: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: dict, step: int,
               config: TrainConfig, generator: torch.Generator, d: DistContext, bf16: bool):
    """One optimizer step on a collated batch: -> (detached loss terms, model output, targets).
    ``ddp`` is ``model`` or its DistributedDataParallel wrapper. Phases are labelled for
    ``torch.profiler`` (``benchmarks/bench_train.py``): to_model, forward, loss, backward, optimizer."""
    for group in optimizer.param_groups:
        group["lr"] = learning_rate(step, config)
    with record_function("to_model"):
        inputs, targets, features = batch_to_model(model, batch, d.device)
    generator.manual_seed(stream_seed(config.seed, d.rank, step))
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


def _build_caches(config: TrainConfig, data: TrainData, model: Act3D, d: DistContext):
    """(train cache, validation cache), both None unless ``data.feature_cache``; rank 0 computes while the
    others wait (as long as it takes: :func:`on_main_while_others_wait`)."""
    if not config.data.feature_cache:
        return None, None
    root = Path(config.data.cache_dir or Path(config.output_dir) / "feature_cache")
    train_cache = BackboneFeatureCache(data.train, root, config.model, config.data.image_size, config.data.in_memory)
    val_cache = None
    if data.val is data.train:
        val_cache = train_cache
    elif data.val is not None:
        val_cache = BackboneFeatureCache(data.val, root, config.model, config.data.image_size, config.data.in_memory)

    def build() -> None:
        everything = data.train_indices + (data.val_indices if val_cache is train_cache else [])
        train_cache.build(model, everything, d.device, progress=True)
        if val_cache is not None and val_cache is not train_cache:
            val_cache.build(model, data.val_indices, d.device, progress=True)

    on_main_while_others_wait(d, build)
    if config.data.in_memory:
        _preload(train_cache, val_cache, data, d)
    return train_cache, val_cache


def _preload(train, val, data: TrainData, d: DistContext) -> None:
    """Load into RAM what this rank reads from ``train`` (a dataset or its feature cache): every training
    item (each rank holds its own copy: each draws from every item over an epoch), plus on rank 0, which
    validates, the validation items from ``val`` (``train`` itself when they share it)."""
    shared = val is train and d.main
    train.preload(data.train_indices + (data.val_indices if shared else []), progress=d.main)
    if val is not None and val is not train and d.main:
        val.preload(data.val_indices, progress=True)
