"""Act3D training: ``train(config) -> TrainResult`` (also behind ``act3d train`` and the quickstart).

Protocol (the Act3D paper and its public code): AdamW (lr 1e-4, weight decay 5e-4 on weight matrices, none on biases and
norms), optional linear warm-up then constant or cosine learning rate, gradient clipping, bf16
autocast (config ``optim.bf16``), fine stages anchored on the true position.

Reproducible and exactly resumable: model initialisation follows ``seed``; the sample order is a
seeded permutation per epoch and batch ``s`` of rank ``r`` is a pure function of (seed, s, r); the
dataset's own draws are functions of (seed, epoch, index); the ghost points of step ``s`` on rank
``r`` come from a generator re-seeded with (seed, r, s); the learning rate is a function of ``s``.
So a run interrupted at step N and resumed gives the same losses and weights as the run straight.
Resuming continues the checkpoint's run: a changed ``optim.steps`` is refused where the learning rate
depends on it (cosine), unless the run is extended (:func:`extend_run`, ``--extend``: the cosine restarts
at the resume step, logged).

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
from act3d.train.budget import MARGIN, StepBudget, decision_step, longest_stretch, stretched_restart
from act3d.train.checkpoint import (
    checkpoints_dir,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    read_keypose_misses,
    read_step,
    read_train_config,
    read_world_size,
    remove_stale_temporaries,
    save_checkpoint,
)
from act3d.train.config import ConfigError, TrainConfig, apply_overrides, config_differences
from act3d.train.data import TrainData, batch_to_model, prepare_data
from act3d.train.distributed import (
    DistContext,
    check_replicas,
    from_main,
    mean_over_ranks,
    on_main_while_others_wait,
    setup_distributed,
)
from act3d.train.features import BackboneFeatureCache
from act3d.train.optim import build_optimizer, learning_rate
from act3d.train.sampling import StepBatches, focus_weights, keypose_misses, make_loader, sampling_groups, stream_seed
from act3d.train.validation import error_floats, validate_and_log

# fields that may change between a run and its resumption (everything else must match the checkpoint)
RESUMABLE_CHANGES = ("optim.steps", "optim.restart_step", "log.", "checkpoint.", "output_dir", "data.num_workers",
                     "data.cache_dir", "data.in_memory")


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


def extend_run(config: TrainConfig) -> TrainConfig:
    """``act3d train --resume --extend``: the config that continues ``output_dir``'s latest checkpoint to a
    larger ``optim.steps`` with a defined schedule change. A cosine restarts at the checkpoint's step
    (``optim.restart_step``), from ``optim.lr`` down to 0 at the new ``optim.steps``; a constant rate,
    which does not depend on ``optim.steps``, is unchanged (the run continues exactly)."""
    ckpt = latest_checkpoint(config.output_dir)
    if ckpt is None:
        raise FileNotFoundError(f"{checkpoints_dir(config.output_dir)}: no checkpoint to extend")
    step = read_step(ckpt)
    if config.optim.steps <= step:
        raise ConfigError(f"optim.steps={config.optim.steps}: --extend needs more steps than the checkpoint's {step}")
    config = copy.deepcopy(config)
    if config.optim.schedule == "cosine":
        config.optim.restart_step = step
    return config


def _check_schedule(saved: TrainConfig, config: TrainConfig, step: int) -> None:
    """Resuming at ``step`` must continue the checkpoint's learning-rate schedule, unless it was extended
    there (:func:`extend_run`): a cosine depends on ``optim.steps``, so a changed step count would jump."""
    if config.optim.schedule != "cosine" or config.optim.restart_step == step > 0:
        return
    old, new = saved.optim, config.optim
    if (old.steps, old.restart_step) != (new.steps, new.restart_step):
        raise ConfigError(
            f"optim.steps={new.steps}: the checkpoint's run has optim.steps={old.steps} "
            f"(optim.restart_step={old.restart_step}) and its cosine learning rate depends on them (step {step}: "
            f"{learning_rate(step, saved):.2e}, here {learning_rate(step, config):.2e}); resume with the same "
            f"values to continue the same run, or add --extend to restart the cosine at step {step}")


def keep_decided_steps(config: TrainConfig) -> TrainConfig:
    """For resuming ``output_dir`` with the config that started it (``act3d benchmark`` does): where the run has
    ``optim.minutes``, a copy of ``config`` with the checkpoint's ``optim.steps`` (its budget's decision, or
    the configured cap before it) and ``optim.restart_step`` (where the budget decides and the cosine begins:
    :mod:`act3d.train.budget`); otherwise ``config``. (``act3d train --resume`` starts from the saved config,
    which holds both.)"""
    ckpt = latest_checkpoint(config.output_dir)
    if config.optim.minutes is None or ckpt is None:
        return config
    saved = TrainConfig.from_dict(read_train_config(ckpt)).optim
    if saved.minutes != config.optim.minutes or saved.steps > config.optim.steps:
        return config
    config = copy.deepcopy(config)
    config.optim.steps, config.optim.restart_step = saved.steps, saved.restart_step
    return config


def check_resume(config: TrainConfig, resume: bool, world_size: int) -> Path | None:
    """The checkpoint to resume from (None for a fresh run), after checking that ``config`` may resume
    it with ``world_size`` processes; raises :class:`ConfigError` naming what differs."""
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
    _check_schedule(saved, config, read_step(ckpt))
    check_resume_world(ckpt, world_size)
    return ckpt


def check_resume_world(ckpt: Path, world_size: int) -> None:
    """Resuming ``ckpt`` needs the number of processes that trained it (older checkpoints: unknown, allowed)."""
    trained_by = read_world_size(ckpt)
    if trained_by is not None and trained_by != world_size:
        raise ConfigError(
            f"resume: {ckpt} was trained by {trained_by} process(es), this run has {world_size}; the global batch "
            f"(optim.batch_size per process) and the sample order depend on it, so resume with {trained_by} "
            "(act3d train --procs / torchrun) or start a new run")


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
    optimizer, first step, bf16 flag, (train, validation) feature caches, the batch loader and the keypose
    miss rates its sampling weights come from (``data.keypose_focus``; None = unweighted)."""

    model: Act3D
    ddp: torch.nn.Module
    optimizer: torch.optim.Optimizer
    start: int
    bf16: bool
    caches: tuple
    loader: torch.utils.data.DataLoader
    misses: dict[str, dict[int, float]] | None = None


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
    misses = read_keypose_misses(ckpt) if ckpt is not None and config.data.keypose_focus is not None else None
    loader = step_loader(config, data, caches[0], d, start, misses)
    return Training(model, ddp, optimizer, start, use_bf16(config.optim.bf16, d.device), caches, loader, misses)


def step_loader(config: TrainConfig, data: TrainData, cache, d: DistContext, start: int,
                misses: dict[str, dict[int, float]] | None) -> torch.utils.data.DataLoader:
    """The loader of this rank's batches for steps ``start`` .. ``optim.steps - 1``, drawn with the
    ``data.keypose_focus`` weights of ``misses`` (None: unweighted)."""
    groups = sampling_groups(data, config.data.sample_by, config.data.task_weights)
    weights = None if misses is None else focus_weights(data, groups, misses, config.data.keypose_focus)
    batches = StepBatches(groups, config.optim.batch_size, config.seed, start, config.optim.steps, d.rank, d.world,
                          weights)
    return make_loader(data.train, cache, batches, config.data.num_workers)


def _run(config: TrainConfig, data: TrainData, ckpt: Path | None, d: DistContext, started: float) -> TrainResult:
    out = Path(config.output_dir)
    if config.optim.minutes is not None and ckpt is None:  # a budget: the cosine begins where it decides
        o = config.optim
        o.restart_step = max(o.restart_step, decision_step(o.warmup_steps, o.steps))
    if d.main and ckpt is not None:
        remove_stale_temporaries(checkpoints_dir(out))
    t = build_training(config, data, ckpt, d)
    model, optimizer, start, bf16, caches = t.model, t.optimizer, t.start, t.bf16, t.caches
    total, log_every = config.optim.steps, config.log.every
    generator = torch.Generator(device=d.device)
    budget = None
    if config.optim.minutes is not None and start < config.optim.restart_step:  # not decided yet
        budget = StepBudget(config.optim.minutes, started, start, config.optim.restart_step)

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
        if ckpt is not None and config.optim.schedule == "cosine" and config.optim.restart_step == start > 0:
            saved = TrainConfig.from_dict(read_train_config(ckpt))
            tqdm.write(f"act3d train: extending the run at step {start} to {total}: the cosine learning rate restarts "
                       f"at {learning_rate(start, config):.2e} (the checkpoint's schedule: "
                       f"{learning_rate(start, saved):.2e}) and decays to 0 at step {total}")
    result = TrainResult(checkpoint=ckpt, step=start, config=config, model=model)
    sums: dict[str, float] = {}  # per-step values summed since the last log
    count, seen, tick = 0, 0, time.perf_counter()
    bar = tqdm(total=total, initial=start, unit="step", desc="train", disable=None if d.main else True)
    model.train()
    batches, loader_stop = iter(t.loader), config.optim.steps  # the loader's batches end at loader_stop
    for step in range(start, config.optim.steps):
        if step == total:  # a budget decided fewer steps than the loader holds
            break
        batch = next(batches)
        lr = learning_rate(step, config)
        terms, output, targets = train_step(model, t.ddp, optimizer, batch, step, config, generator, d, bf16)
        loss = float(terms["total"])
        if not math.isfinite(loss):
            raise FloatingPointError(f"step {step}: loss is {loss} ({ {k: float(v) for k, v in terms.items()} })")
        result.losses.append(loss)
        for k, v in {**{f"loss/{k}": float(v) for k, v in terms.items()}, **error_floats(output, targets)}.items():
            sums[k] = sums.get(k, 0.0) + v
        count, seen = count + 1, seen + targets.position.shape[0]
        bar.update(1)
        done = step + 1
        if done % log_every == 0 or done == total:
            means = mean_over_ranks({k: v / count for k, v in sums.items()}, d)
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
        deciding = budget is not None and done == budget.decide_at  # the budget also times a validation here
        if budget is not None:
            budget.after_step(done)
            if budget.decide_at < done < total and budget.out_of_time(done, d.device, d.world):
                total = _stop_at_deadline(config, d, done, total)
                bar.total = total
                bar.refresh()
        val_s = 0.0
        if data.val is not None and (deciding or done % config.log.val_every == 0 or done == total):
            tick_val = time.perf_counter()
            result.val_metrics = validate_and_log(model, data, caches[1], config, d, bf16, writer, done)
            val_s = time.perf_counter() - tick_val
            if budget is not None:
                budget.exclude(val_s)
        if deciding:
            total = _decide_steps(budget, val_s, data.val is not None, config, d, done)
            bar.total = total
            bar.refresh()
        elif budget is not None and val_s > 0 and done < total and budget.decide_at < done:
            total = _redecide_steps(budget, val_s, config, d, done)
            bar.total = total
            bar.refresh()
            if total > loader_stop:  # the loader ends at the step count it was built for
                del batches
                batches, loader_stop = iter(step_loader(config, data, caches[0], d, done, t.misses)), total
        if val_s > 0 and config.data.keypose_focus is not None and done < total:
            t.misses = from_main(keypose_misses(result.val_metrics), d)
            del batches  # its workers stop; the next steps are drawn with the new weights
            batches, loader_stop = iter(step_loader(config, data, caches[0], d, done, t.misses)), total
            if d.main:
                tqdm.write(_focus_summary(t.misses, config.data.keypose_focus))
        if done % config.checkpoint.every == 0 or done == total:
            check_replicas(model, d)
            if d.main:
                result.checkpoint = save_checkpoint(out, done, model, optimizer, config.to_dict(),
                                                    config.checkpoint.keep_last, world_size=d.world,
                                                    keypose_misses=t.misses)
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


def _decide_steps(budget: StepBudget, val_s: float, validating: bool, config: TrainConfig, d: DistContext,
                  done: int) -> int:
    """At the budget's decision step, after its validation (``val_s`` seconds): decide the step count that fits
    ``optim.minutes`` and set it as ``config.optim.steps`` (so the checkpoints save it); returns it."""
    cap = config.optim.steps
    total, timings = budget.decide(done, val_s, cap, config.log.val_every, validating, d.device, d.world)
    config.optim.steps = total
    if d.main:
        tqdm.write(f"act3d train: budget optim.minutes={config.optim.minutes:g}: {timings['elapsed_s']:.0f} s spent "
                   f"by step {done}, {timings['step_s']:.3f} s per step, {timings['val_s']:.0f} s per validation "
                   f"-> optim.steps={total} (configured at most {cap}; {MARGIN:.0%} of the budget kept as margin)")
    return total


def _redecide_steps(budget: StepBudget, val_s: float, config: TrainConfig, d: DistContext, done: int) -> int:
    """At a regular validation after the budget's decision (``val_s`` seconds): decide the step count again and
    move the cosine's start so that the learning rate goes on from where it is (:mod:`act3d.train.budget`); sets
    ``config.optim.steps`` and ``config.optim.restart_step`` (so the checkpoints save them); returns the count."""
    o = config.optim
    old_total, lr = o.steps, learning_rate(done, config)
    total, timings = budget.redecide(done, val_s, config.log.val_every, d.device, d.world)
    if o.schedule == "cosine":
        begin = max(o.warmup_steps, o.restart_step)
        # never stretched so far that the cosine would begin inside the warm-up (the current count always fits)
        total = max(done + 1, min(total, max(o.steps, longest_stretch(done, begin, o.steps, o.warmup_steps))))
        if total != old_total:
            o.restart_step = max(o.warmup_steps, round(stretched_restart(done, begin, o.steps, total)))
    o.steps = total
    if d.main and total != old_total:
        tqdm.write(f"act3d train: budget optim.minutes={o.minutes:g} decided again at step {done}: "
                   f"{timings['step_s']:.3f} s per step since the last decision, {timings['val_s']:.0f} s per "
                   f"validation, {timings['elapsed_s']:.0f} s spent -> optim.steps={old_total} -> {total}, the "
                   f"learning rate going on from {lr:.2e} (its cosine now from step {o.restart_step})")
    return total


def _focus_summary(misses: dict[str, dict[int, float]], floor: float, shown: int = 4) -> str:
    """One line: the keyposes that validation misses most, each with how much more often its demo now draws it
    than one of its keyposes that validation hits."""
    worst = sorted(((m, task, k) for task, by_k in misses.items() for k, m in by_k.items() if m > 0), reverse=True)
    text = "; ".join(f"{task} keypose {k} ({m:.0%} missed, x{(floor + m) / floor:.1f})" for m, task, k in worst[:shown])
    return "act3d train: keypose focus: " + (text or "no held-out keypose missed: unweighted")


def _stop_at_deadline(config: TrainConfig, d: DistContext, done: int, total: int) -> int:
    """The budget ran out at step ``done`` of the decided ``total``: make ``done`` the last step (saved as
    ``config.optim.steps``); returns it."""
    lr = learning_rate(done - 1, config)  # the last step's, on the decided schedule
    config.optim.steps = done
    if d.main:
        tqdm.write(f"act3d train: budget optim.minutes={config.optim.minutes:g} reached at step {done} of {total} "
                   f"(the steps ran slower than at the decision): stopping there, with the learning rate at "
                   f"{lr:.2e}")
    return done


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
