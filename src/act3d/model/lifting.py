"""Lifting 2D feature tokens to 3D: a token's xyz is the mean of the valid pixels' xyz under it."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _valid_means(values: torch.Tensor, mask: torch.Tensor, cell: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean of the valid pixels of each ``cell`` x ``cell`` block: values (N, D, H, W), mask (N, 1, H, W)
    -> means (N, D, H/cell, W/cell) (0 where no valid pixel), valid-pixel counts (N, 1, H/cell, W/cell)."""
    area = cell**2
    summed = F.avg_pool2d(torch.where(mask, values, 0.0), cell) * area
    count = F.avg_pool2d(mask.to(values.dtype), cell) * area
    return summed / count.clamp(min=1.0), count


def lift_tokens(
    xyz: torch.Tensor, valid: torch.Tensor, stride: int, rgb: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Average the valid pixels of each non-overlapping ``stride`` x ``stride`` cell (one pooling
    pass for positions and colours).

    Args:
        xyz: (N, 3, H, W) world metres per pixel. valid: (N, H, W) bool.
        rgb: optional (N, 3, H, W) colours in [0, 1].
    Returns:
        positions (N, 3, H/stride, W/stride) metres (0 where no valid pixel);
        token_valid (N, H/stride, W/stride) bool: at least one valid pixel under the token;
        colours (N, 3, H/stride, W/stride): the mean valid-pixel colour (0 where none), or None without ``rgb``.
    """
    values = xyz if rgb is None else torch.cat([xyz, rgb.to(xyz.dtype)], dim=1)
    means, count = _valid_means(values, valid.unsqueeze(1), stride)
    return means[:, :3], count[:, 0] > 0.5, (None if rgb is None else means[:, 3:])


def crop_to_box(xyz: torch.Tensor, valid: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor,
                margin: float) -> torch.Tensor:
    """``valid`` without the pixels outside the box [lower - margin, upper + margin].

    xyz (N, 3, H, W) metres; valid (N, H, W) bool; lower, upper (3,) metres. Returns (N, H, W) bool.
    """
    inside = (xyz >= (lower - margin)[:, None, None]) & (xyz <= (upper + margin)[:, None, None])
    return valid & inside.all(dim=1)
