"""Act3D training losses.

- Position, per stage: soft cross-entropy over ghost points with target softmax(-||g - p*|| / T).
- Rotation: squared error between unit quaternions, sign-invariant: min(|q - q*|^2, |q + q*|^2)
  (q and -q are the same rotation; the public code ignores this).
  With ``rotation_bins``: soft cross-entropy over each Euler angle's bins, summed over the 3 angles
  (:mod:`act3d.model.rotation_bins`).
- Gripper open and ignore-collisions: binary cross-entropy on logits.
- Offset (when regressed): L1 between the final position and the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .act3d import Act3DOutput
from .config import Act3DConfig
from .rotation_bins import rotation_bin_loss

#: metres: a predicted position this close to the truth counts in ``position_within_2cm``
WITHIN_2CM = 0.02
#: metres: ``position_within_5mm`` (about the clearance of put_nut_on_peg's peg)
WITHIN_5MM = 0.005


@dataclass
class Targets:
    """position (B, 3) metres; quat (B, 4) xyzw unit; gripper_open, ignore_collisions (B,) in {0, 1}."""

    position: torch.Tensor
    quat: torch.Tensor
    gripper_open: torch.Tensor
    ignore_collisions: torch.Tensor


def soft_position_targets(ghost_points: torch.Tensor, target: torch.Tensor, temperature: float) -> torch.Tensor:
    """ghost_points (B, N, 3), target (B, 3) -> (B, N) probabilities favouring points near the target."""
    distance = (ghost_points - target[:, None]).norm(dim=-1)
    return torch.softmax(-distance / temperature, dim=-1)


def quaternion_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, 4), (B, 4) unit quaternions -> (B,) sign-invariant squared error."""
    plus = (pred - target).pow(2).sum(-1)
    minus = (pred + target).pow(2).sum(-1)
    return torch.minimum(plus, minus)


def rotation_angle(quat: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, 4), (B, 4) unit xyzw quaternions -> (B,) angle of the rotation between them, radians (q ~ -q)."""
    dot = (quat * target).sum(-1).abs().clamp(max=1.0)
    return 2 * torch.arccos(dot)


def act3d_loss(output: Act3DOutput, targets: Targets, config: Act3DConfig) -> dict[str, torch.Tensor]:
    """Loss terms (each a scalar) and their weighted sum under ``"total"``."""
    terms: dict[str, torch.Tensor] = {}
    position_terms = []
    for s, (stage, temperature) in enumerate(zip(output.stages, config.stage_temperatures(), strict=True)):
        soft = soft_position_targets(stage.ghost_points, targets.position.float(), temperature)
        ce = -(soft * F.log_softmax(stage.scores.float(), dim=-1)).sum(-1).mean()
        terms[f"position_stage{s}"] = ce
        position_terms.append(ce)
    terms["position"] = torch.stack(position_terms).sum()
    if output.rotation_logits is not None:
        terms["rotation"] = rotation_bin_loss(output.rotation_logits, targets.quat).mean()
    else:
        terms["rotation"] = quaternion_loss(output.quat.float(), targets.quat.float()).mean()
    terms["gripper"] = F.binary_cross_entropy_with_logits(
        output.gripper_open_logit.float(), targets.gripper_open.float()
    )
    terms["collision"] = F.binary_cross_entropy_with_logits(
        output.ignore_collisions_logit.float(), targets.ignore_collisions.float()
    )
    total = (
        config.position_loss_weight * terms["position"]
        + config.rotation_loss_weight * terms["rotation"]
        + config.gripper_loss_weight * terms["gripper"]
        + config.collision_loss_weight * terms["collision"]
    )
    terms["total"] = total
    return terms


@torch.no_grad()
def prediction_errors(output: Act3DOutput, targets: Targets) -> dict[str, torch.Tensor]:
    """Per-batch diagnostics: position error (m) per stage and final, fraction of positions within 2 cm and 5 mm,
    rotation error (rad), accuracies."""
    out = {}
    for s, stage in enumerate(output.stages):
        out[f"position_error_stage{s}"] = (stage.selected - targets.position).norm(dim=-1).mean()
    distance = (output.position - targets.position).norm(dim=-1)
    out["position_error"] = distance.mean()
    out["position_within_2cm"] = (distance < WITHIN_2CM).float().mean()
    out["position_within_5mm"] = (distance < WITHIN_5MM).float().mean()
    out["rotation_error"] = rotation_angle(output.quat, targets.quat).mean()
    out["gripper_accuracy"] = ((output.gripper_open_logit > 0).float() == targets.gripper_open).float().mean()
    out["collision_accuracy"] = (
        ((output.ignore_collisions_logit > 0).float() == targets.ignore_collisions).float().mean()
    )
    return out
