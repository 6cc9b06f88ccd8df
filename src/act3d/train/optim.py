"""The optimiser (AdamW, decay on weight matrices only) and the learning-rate schedule."""

from __future__ import annotations

import math

import torch

from act3d.model import Act3D
from act3d.train.config import TrainConfig


def learning_rate(step: int, config: TrainConfig) -> float:
    """Learning rate of optimizer step ``step`` (0-based): linear warm-up, then constant, or a cosine from
    ``lr`` at ``max(warmup_steps, restart_step)`` to 0 at ``steps``."""
    o = config.optim
    if step < o.warmup_steps:
        return o.lr * (step + 1) / o.warmup_steps
    if o.schedule == "cosine":
        begin = max(o.warmup_steps, o.restart_step)
        progress = max(0, step - begin) / max(1, o.steps - begin)
        return o.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))
    return o.lr


def build_optimizer(model: Act3D, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW; weight decay on weight matrices and embeddings only (not biases or norm scales)."""
    params = model.trainable_parameters()
    decay = [p for p in params if p.ndim >= 2]
    no_decay = [p for p in params if p.ndim < 2]
    groups = [{"params": decay, "weight_decay": config.optim.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=config.optim.lr)
