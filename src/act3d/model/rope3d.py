"""3D rotary position encoding (Act3D paper, appendix).

For a point p = (x, y, z) and a feature of width d, the feature is split into d/6 blocks of 6; block k
rotates its three pairs by angles x*theta_k, y*theta_k, z*theta_k with theta_k = base^(-6(k-1)/d).
Then PE(p_i, a)^T PE(p_j, b) = a^T M(p_j - p_i) b: attention depends only on relative position.

:func:`rotary_matrix` is the readable reference (an explicit block-diagonal matrix);
:class:`Rotary3D` is the fast elementwise form used by the model; a test checks they agree.
"""

from __future__ import annotations

import torch
from torch import nn


def _thetas(dim: int, base: float) -> torch.Tensor:
    """(dim/6,) frequencies theta_k = base^(-6k/dim), k = 0..dim/6-1."""
    if dim % 6 != 0:
        raise ValueError(f"rotary 3D encoding needs a width divisible by 6, got {dim}")
    k = torch.arange(dim // 6, dtype=torch.float64)
    return base ** (-6.0 * k / dim)


def rotary_matrix(position: torch.Tensor, dim: int, base: float = 10000.0) -> torch.Tensor:
    """Reference: M(p) for one point p (3,) -> (dim, dim) block-diagonal rotation (float64)."""
    M = torch.zeros(dim, dim, dtype=torch.float64)
    for k, theta in enumerate(_thetas(dim, base)):
        for axis in range(3):
            a = float(position[axis]) * float(theta)
            i = 6 * k + 2 * axis
            c, s = torch.cos(torch.tensor(a)), torch.sin(torch.tensor(a))
            M[i, i], M[i, i + 1], M[i + 1, i], M[i + 1, i + 1] = c, -s, s, c
    return M


class Rotary3D(nn.Module):
    """Fast 3D rotary encoding over the full feature width.

    ``angles(positions)`` gives (cos, sin), each (..., dim); ``rotate(x, cos, sin)`` applies M(p) to
    features x (..., dim). Positions are in metres, multiplied by ``position_scale`` first.
    """

    def __init__(self, dim: int, base: float = 10000.0, position_scale: float = 1.0):
        super().__init__()
        self.dim = dim
        self.position_scale = position_scale
        thetas = _thetas(dim, base).float()
        # feature index j: block j // 6, axis (j % 6) // 2; both members of a pair share an angle
        axis = (torch.arange(dim) % 6) // 2
        self.register_buffer("frequency", thetas.repeat_interleave(6), persistent=False)
        self.register_buffer("axis_onehot", nn.functional.one_hot(axis, 3).float(), persistent=False)

    def angles(self, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """positions (..., 3) metres -> cos, sin (..., dim) in float32."""
        p = positions.float() * self.position_scale
        angle = (p @ self.axis_onehot.T) * self.frequency
        return torch.cos(angle), torch.sin(angle)

    @staticmethod
    def rotate(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        """Apply the block rotation: pairs (x0, x1) -> (x0 cos - x1 sin, x0 sin + x1 cos)."""
        x_pairs = x.unflatten(-1, (-1, 2))
        rotated_half = torch.stack([-x_pairs[..., 1], x_pairs[..., 0]], dim=-1).flatten(-2)
        return x * cos.to(x.dtype) + rotated_half * sin.to(x.dtype)
