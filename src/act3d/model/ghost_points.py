"""Ghost point sampling for coarse-to-fine position search. Vectorised, on the inputs' device, and
it never loops: stage 0 is uniform in the workspace box; later stages are uniform in a ball around
an anchor that is first clamped into the workspace (an anchor outside it cannot stall sampling).

``generator``: one :class:`torch.Generator` for the whole batch, or a sequence of one per batch element
(element b then draws exactly what it would draw alone from ``generator[b]``, so its samples do not depend
on the rest of the batch; the policy server batches requests this way).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from act3d.errors import InputError

Generators = torch.Generator | Sequence[torch.Generator] | None


def _draw(sample, batch: int, shape: tuple[int, ...], generator: Generators, **kwargs) -> torch.Tensor:
    """``sample`` (torch.rand / torch.randn) of shape (batch, *shape), from one generator or one per row."""
    if isinstance(generator, Sequence):
        if len(generator) != batch:
            raise InputError(f"generator: {len(generator)} generators for a batch of {batch}")
        return torch.cat([sample(1, *shape, generator=g, **kwargs) for g in generator])
    return sample(batch, *shape, generator=generator, **kwargs)


def sample_in_box(
    batch: int, count: int, lower: torch.Tensor, upper: torch.Tensor, generator: Generators = None
) -> torch.Tensor:
    """(batch, count, 3) points uniform in the box [lower, upper] (each (3,) or (batch, 3), metres)."""
    u = _draw(torch.rand, batch, (count, 3), generator, device=lower.device, dtype=lower.dtype)
    lower, upper = lower.expand(batch, 3), upper.expand(batch, 3)
    return lower[:, None] + u * (upper - lower)[:, None]


def sample_in_ball(
    center: torch.Tensor, count: int, diameter: float, generator: Generators = None
) -> torch.Tensor:
    """(batch, count, 3) points uniform in the ball of ``diameter`` metres around ``center`` (batch, 3)."""
    batch = center.shape[0]
    direction = _draw(torch.randn, batch, (count, 3), generator, device=center.device, dtype=center.dtype)
    direction = direction / direction.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    radius = _draw(torch.rand, batch, (count, 1), generator, device=center.device, dtype=center.dtype)
    return center[:, None] + direction * (0.5 * diameter) * radius.pow(1.0 / 3.0)


def clamp_to_box(points: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Project (..., 3) points onto the box [lower, upper]."""
    return torch.maximum(torch.minimum(points, upper), lower)
