"""Resuming a run: which checkpoint a run continues, what may change on the way, and ``--extend``.

Resuming continues the checkpoint's run exactly (same batches, same learning rates: :mod:`act3d.train.loop`).
So only the fields in :data:`RESUMABLE_CHANGES` may differ from the checkpoint's config, the number of
processes must be the one that trained it, and a changed ``optim.steps`` is refused where the learning rate
depends on it (cosine), unless the run is extended (:func:`extend_run`, ``--extend``: the cosine restarts at the
resume step, logged).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

from act3d.train.checkpoint import (
    checkpoints_dir,
    latest_checkpoint,
    list_checkpoints,
    read_step,
    read_train_config,
    read_world_size,
)
from act3d.train.config import ConfigError, TrainConfig, apply_overrides, config_differences
from act3d.train.optim import learning_rate

# fields that may change between a run and its resumption (everything else must match the checkpoint)
RESUMABLE_CHANGES = ("optim.steps", "optim.restart_step", "log.", "checkpoint.", "output_dir", "data.num_workers",
                     "data.cache_dir", "data.in_memory")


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
