"""Rotation as classification: each extrinsic x-y-z Euler angle of the gripper's orientation in ``n`` bins
(``Act3DConfig.rotation_bins``; not in the paper, which regresses a quaternion; PerAct classifies the same way).

Why: the experts fold a grasp's yaw by the object's symmetry into the range nearest zero (a square block's
grasp yaw lies in [-45, 45) degrees), so the target jumps from +45 to -45 degrees where the two grasps are
the same. A regressed quaternion averages the two sides near the jump and lands about 45 degrees off both;
a classifier puts its mass on both bins and its argmax picks one of them.

Angles are radians in [-pi, pi); bin ``i`` covers [-pi + i w, -pi + (i + 1) w), w = 2 pi / n, and the bins
are circular (the last neighbours the first). The Euler decomposition is scipy's ``"xyz"`` (extrinsic):
R = Rz(yaw) Ry(pitch) Rx(roll); pitch is in [-pi/2, pi/2] (at +-pi/2 roll and yaw are not unique).
"""

from __future__ import annotations

import math

import torch

#: bins: the standard deviation of the Gaussian soft target around the true angle
TARGET_SIGMA_BINS = 1.0
#: bins either side of the argmax whose probabilities refine the decoded angle (their circular mean)
DECODE_HALF_WIDTH = 2


def quat_to_euler_xyz(quat: torch.Tensor) -> torch.Tensor:
    """(B, 4) xyzw unit quaternions -> (B, 3) extrinsic x-y-z Euler angles (roll, pitch, yaw), radians."""
    x, y, z, w = quat.unbind(-1)
    r00 = 1 - 2 * (y * y + z * z)
    r10 = 2 * (x * y + w * z)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    roll = torch.atan2(r21, r22)
    pitch = torch.asin((-r20).clamp(-1.0, 1.0))
    yaw = torch.atan2(r10, r00)
    return torch.stack([roll, pitch, yaw], dim=-1)


def euler_xyz_to_quat(euler: torch.Tensor) -> torch.Tensor:
    """(B, 3) extrinsic x-y-z Euler angles, radians -> (B, 4) xyzw unit quaternions (w >= 0)."""
    half = euler / 2
    cr, cp, cy = half.cos().unbind(-1)
    sr, sp, sy = half.sin().unbind(-1)
    quat = torch.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], dim=-1)
    return quat * torch.where(quat[..., 3:] < 0, -1.0, 1.0)


def bin_centres(n: int, device=None) -> torch.Tensor:
    """(n,) the centre of each bin, radians."""
    width = 2 * math.pi / n
    return -math.pi + width * (torch.arange(n, device=device, dtype=torch.float32) + 0.5)


def soft_bin_targets(angles: torch.Tensor, n: int) -> torch.Tensor:
    """(..., ) angles, radians -> (..., n) probabilities: a Gaussian over the circular distance from each bin
    centre (standard deviation ``TARGET_SIGMA_BINS`` bins)."""
    width = 2 * math.pi / n
    diff = angles[..., None] - bin_centres(n, angles.device)
    diff = torch.remainder(diff + math.pi, 2 * math.pi) - math.pi
    return torch.softmax(-0.5 * (diff / (TARGET_SIGMA_BINS * width)) ** 2, dim=-1)


def decode_bins(logits: torch.Tensor) -> torch.Tensor:
    """(..., n) logits -> (...) angles, radians: the circular mean of the probabilities of the argmax bin and
    its ``DECODE_HALF_WIDTH`` neighbours each side (one mode, never a blend of two far apart)."""
    n = logits.shape[-1]
    probs = logits.float().softmax(dim=-1)
    best = probs.argmax(dim=-1, keepdim=True)
    offsets = torch.arange(-DECODE_HALF_WIDTH, DECODE_HALF_WIDTH + 1, device=logits.device)
    near = torch.remainder(best + offsets, n)
    weight = probs.gather(-1, near)
    centres = bin_centres(n, logits.device)[near]
    return torch.atan2((weight * centres.sin()).sum(-1), (weight * centres.cos()).sum(-1))


def rotation_bin_loss(logits: torch.Tensor, quat: torch.Tensor) -> torch.Tensor:
    """logits (B, 3, n), target quat (B, 4) xyzw unit -> (B,) soft cross-entropy summed over the 3 angles."""
    targets = soft_bin_targets(quat_to_euler_xyz(quat.float()), logits.shape[-1])
    return -(targets * torch.log_softmax(logits.float(), dim=-1)).sum(dim=(-1, -2))


def logits_to_quat(logits: torch.Tensor) -> torch.Tensor:
    """(B, 3, n) logits -> (B, 4) xyzw unit quaternions of the decoded Euler angles."""
    return euler_xyz_to_quat(decode_bins(logits))
