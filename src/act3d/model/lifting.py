"""Lifting 2D feature tokens to 3D: a token's xyz is the mean of the valid pixels' xyz under it."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def token_positions(xyz: torch.Tensor, valid: torch.Tensor, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Average valid pixel positions over non-overlapping ``stride`` x ``stride`` cells.

    Args:
        xyz: (N, 3, H, W) world metres per pixel. valid: (N, H, W) bool.
    Returns:
        positions (N, 3, H/stride, W/stride) metres (0 where no valid pixel);
        token_valid (N, H/stride, W/stride) bool: at least one valid pixel under the token.
    """
    return token_means(xyz, valid, stride), token_valid_mask(valid, stride)


def token_means(values: torch.Tensor, valid: torch.Tensor, stride: int) -> torch.Tensor:
    """Mean of ``values`` (N, D, H, W) over the valid pixels of each ``stride`` x ``stride`` cell:
    (N, D, H/stride, W/stride), 0 where the cell has no valid pixel (positions, colours)."""
    weight = valid.unsqueeze(1).to(values.dtype)
    summed = F.avg_pool2d(torch.where(valid.unsqueeze(1), values, 0.0) * 1.0, stride) * stride**2
    count = F.avg_pool2d(weight, stride) * stride**2
    return summed / count.clamp(min=1.0)


def token_valid_mask(valid: torch.Tensor, stride: int) -> torch.Tensor:
    """(N, H/stride, W/stride) bool: the cell holds at least one valid pixel."""
    return F.max_pool2d(valid.unsqueeze(1).float(), stride)[:, 0] > 0.5


def crop_to_box(xyz: torch.Tensor, valid: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor,
                margin: float) -> torch.Tensor:
    """``valid`` without the pixels outside the box [lower - margin, upper + margin].

    xyz (N, 3, H, W) metres; valid (N, H, W) bool; lower, upper (3,) metres. Returns (N, H, W) bool.
    """
    inside = (xyz >= (lower - margin)[:, None, None]) & (xyz <= (upper + margin)[:, None, None])
    return valid & inside.all(dim=1)
