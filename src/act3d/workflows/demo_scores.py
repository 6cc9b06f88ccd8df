"""Offline scores of a checkpoint on recorded demos (``act3d data score``): how far each predicted keypose
is from the demonstrated one, per task and per keypose index, with no simulator.

The observation before keypose k predicts keypose k (as in training); errors are the held-out metrics of
:func:`act3d.train.validation.evaluate` with the checkpoint's evaluation ghost points.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import torch

from act3d.atomic import write_text
from act3d.data.dataset import KeyposeDataset
from act3d.errors import ConfigError
from act3d.policy import Act3DPolicy
from act3d.train.checkpoint import resolve_pretrained_model
from act3d.train.validation import evaluate, task_names

SCORES_FILE = "scores.json"


def score_demos(checkpoint: str | Path, demo_paths: Sequence[str | Path], batch_size: int = 8, seed: int = 0,
                refine_passes: int | None = None, num_ghost_points: int | None = None) -> dict:
    """``{"checkpoint", "demos", "samples", "refine_passes", "num_ghost_points", "metrics"}``; metrics as
    :func:`evaluate` (metres, degrees, fractions). The demos must hold the checkpoint's cameras at its image
    size. ``refine_passes``: the model's inference refinement passes; ``num_ghost_points``: its inference
    ghost points over all stages (None: the checkpoint config's, for either)."""
    if batch_size < 1:
        raise ConfigError(f"--batch-size: must be >= 1, got {batch_size}")
    path = resolve_pretrained_model(checkpoint)
    policy = Act3DPolicy.from_checkpoint(path)
    config = policy.model.config
    passes = config.checked_refine_passes(refine_passes)
    ghost_points = config.checked_num_ghost_points(num_ghost_points, name="--ghost-points")
    dataset = KeyposeDataset([str(p) for p in demo_paths], policy.cameras)
    size = tuple(dataset[0]["rgb"].shape[-2:])
    if size != policy.image_size:
        raise ConfigError(f"demos: images are {size[0]}x{size[1]}, the checkpoint was trained at "
                          f"{policy.image_size[0]}x{policy.image_size[1]} (record them with --image-size "
                          f"{policy.image_size[0]})")
    metrics = evaluate(policy.model, dataset, list(range(len(dataset))), batch_size, torch.device("cpu"), seed=seed,
                       progress="scoring", refine_passes=passes, num_ghost_points=ghost_points)
    return {"checkpoint": str(path), "demos": [str(p) for p in demo_paths], "samples": len(dataset),
            "refine_passes": passes, "num_ghost_points": ghost_points, "metrics": metrics}


def score_table(scores: dict) -> str:
    """Markdown: one row per task, then one per (task, keypose index)."""
    m = scores["metrics"]

    def cell(key: str, scale: float, digits: int) -> str:
        return f"{m[key] * scale:.{digits}f}" if key in m else "-"

    def row(prefix: str, name: str) -> str:
        cells = [cell(prefix + "position_error", 100, 2), cell(prefix + "position_within_2cm", 100, 0),
                 cell(prefix + "position_within_5mm", 100, 0), cell(prefix + "rotation_error_deg", 1, 1)]
        return f"| {name} | {' | '.join(cells)} |"

    lines = ["| task / keypose | position error (cm) | within 2 cm (%) | within 5 mm (%) | rotation error (deg) |",
             "|---|---|---|---|---|", row("", "all")]
    for task in task_names(m):
        lines.append(row(f"{task}/", task))
        keyposes = sorted(int(k.split("/")[1].removeprefix("keypose")) for k in m
                          if k.startswith(f"{task}/keypose") and k.endswith("/position_error"))
        lines += [row(f"{task}/keypose{k}/", f"{task} keypose {k}") for k in keyposes]
    return "\n".join(lines)


def write_scores(scores: dict, out: str | Path) -> Path:
    path = Path(out) / SCORES_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(scores, indent=1))
    return path
