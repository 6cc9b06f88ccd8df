"""Offline metrics on held-out demos (eval mode, evaluation ghost points), logged during training."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tqdm import tqdm

from act3d.data.dataset import KeyposeDataset
from act3d.model import Act3D, Targets, prediction_errors
from act3d.model.losses import WITHIN_2CM, WITHIN_5MM, rotation_angle
from act3d.progress import progress_bar
from act3d.train.config import TrainConfig
from act3d.train.distributed import DistContext
from act3d.train.features import BackboneFeatureCache
from act3d.train.sampling import in_order_batches, make_loader
from act3d.train.training_data import TrainData, batch_to_model


@torch.no_grad()
def evaluate(model: Act3D, dataset: KeyposeDataset, indices: Sequence[int], batch_size: int, device: torch.device,
             bf16: bool = False, seed: int = 0, cache: BackboneFeatureCache | None = None,
             progress: str | None = None, refine_passes: int | None = None,
             num_ghost_points: int | None = None) -> dict[str, float]:
    """Offline metrics on dataset items ``indices`` (eval mode, the config's evaluation ghost points):
    position_error (m, final and per stage), position_within_2cm, position_within_5mm, rotation_error_deg,
    gripper_accuracy, collision_accuracy (fractions), averaged over samples; and per task
    ``<task>/position_error``, ``<task>/position_within_2cm`` (the mean error hides a task whose keyposes land
    on the wrong object), ``<task>/position_within_5mm`` (the precision a peg asks for) and
    ``<task>/rotation_error_deg``; and the same four per task and keypose index k (0 = the episode's first
    keypose) as ``<task>/keypose<k>/...``: which step of a task is off. ``progress``: a progress bar's label
    (None: no bar). ``refine_passes``: the model's inference refinement passes (None: its config's);
    ``num_ghost_points``: inference ghost points over all stages (None: its config's evaluation count)."""
    was_training = model.training
    model.eval()
    generator = torch.Generator(device=device).manual_seed(seed)
    chunks = in_order_batches(indices, batch_size)
    totals: dict[str, float] = {}
    groups: dict[str, list[tuple[float, float]]] = {}  # "<task>" and "<task>/keypose<k>" -> (metres, degrees)
    count = 0
    batches = make_loader(dataset, cache, chunks, 0)
    if progress is not None:
        batches = progress_bar(batches, total=len(chunks), desc=progress, unit="batch")
    for batch in batches:
        inputs, targets, features = batch_to_model(model, batch, device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            out = model(inputs, generator=generator, backbone_features=features, refine_passes=refine_passes,
                        num_ghost_points=num_ghost_points)
        n = targets.position.shape[0]
        for k, v in error_floats(out, targets).items():
            totals[k] = totals.get(k, 0.0) + v * n
        count += n
        position = (out.position - targets.position).norm(dim=-1).tolist()
        rotation = torch.rad2deg(rotation_angle(out.quat, targets.quat)).tolist()
        keyposes = batch["keypose_index"].tolist()
        for task, k, error, angle in zip(batch["task"], keyposes, position, rotation, strict=True):
            for group in (task, f"{task}/keypose{k}"):
                groups.setdefault(group, []).append((error, angle))
    model.train(was_training)
    metrics = {k: v / count for k, v in totals.items()}
    for group, pairs in sorted(groups.items()):
        errors, angles = np.array(pairs).T
        metrics[f"{group}/position_error"] = float(errors.mean())
        metrics[f"{group}/position_within_2cm"] = float((errors < WITHIN_2CM).mean())
        metrics[f"{group}/position_within_5mm"] = float((errors < WITHIN_5MM).mean())
        metrics[f"{group}/rotation_error_deg"] = float(angles.mean())
    return metrics


def task_names(metrics: dict[str, float]) -> list[str]:
    """The tasks that :func:`evaluate`'s per-task metrics name, sorted (not its per-keypose groups)."""
    return sorted(k.split("/")[0] for k in metrics if k.count("/") == 1 and k.endswith("/position_error"))


def error_floats(output, targets: Targets) -> dict[str, float]:
    """:func:`prediction_errors` as floats, the rotation error in degrees."""
    errors = {k: float(v) for k, v in prediction_errors(output, targets).items()}
    errors["rotation_error_deg"] = math.degrees(errors.pop("rotation_error"))
    return errors


def validate_and_log(model, data: TrainData, cache, config: TrainConfig, d: DistContext, bf16, writer,
                     step) -> dict[str, float]:
    """Validation on rank 0 (the other ranks wait at the next collective)."""
    if not d.main:
        return {}
    metrics = evaluate(model, data.val, data.val_indices, config.optim.batch_size, d.device, bf16, config.seed, cache)
    for k, v in metrics.items():
        writer.add_scalar(f"val/{k}", v, step)
    by_task = ", ".join(f"{t} {metrics[f'{t}/position_within_2cm'] * 100:.0f}%" for t in task_names(metrics))
    tqdm.write(f"step {step} validation: position error {metrics['position_error'] * 100:.2f} cm "
               f"(within 2 cm: {metrics['position_within_2cm'] * 100:.0f}%; {by_task}; "
               f"within 5 mm: {metrics['position_within_5mm'] * 100:.0f}%), "
               f"rotation error {metrics['rotation_error_deg']:.1f} deg, "
               f"gripper accuracy {metrics['gripper_accuracy'] * 100:.0f}%")
    return metrics
