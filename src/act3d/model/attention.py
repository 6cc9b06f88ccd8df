"""Relative cross-attention built on ``scaled_dot_product_attention``.

Queries attend to two kinds of context tokens:
- *positioned* tokens (visual tokens, proprioception): queries and keys are rotated by the 3D rotary
  encoding of their positions, so scores depend only on relative positions;
- *position-free* tokens (language): plain content attention, no rotation on either side.
Both kinds share one softmax. This is exact with one SDPA call by widening each head's query/key:
q' = [R(p_q) q, q], k'_positioned = [R(p_k) k, 0], k'_free = [0, k]  =>  q'.k' is the wanted score
(v is zero-padded to the same width so that the fused attention kernels apply).

A query with no position (the Act3D query token at stage 0) attends by content only to every token.
Post-norm layers (attention, then a feed-forward block of hidden width C), dropout 0; no self-attention.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .rope3d import Rotary3D

Rotation = tuple[torch.Tensor, torch.Tensor]  # (cos, sin), each (B, N, C)


@dataclass
class Context:
    """Tokens to attend to. features (B, N, C); rotation: rotary (cos, sin) of their positions or None
    (absolute-position mode); mask (B, N) bool, True = attend. ``free_*``: position-free tokens."""

    features: torch.Tensor
    rotation: Rotation | None
    mask: torch.Tensor
    free_features: torch.Tensor | None = None
    free_mask: torch.Tensor | None = None


class RelativeCrossAttentionLayer(nn.Module):
    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, dim))
        self.norm2 = nn.LayerNorm(dim)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        return x.unflatten(-1, (self.num_heads, -1)).transpose(1, 2)  # (B, h, N, d)

    def forward(self, x: torch.Tensor, x_rotation: Rotation | None, context: Context) -> torch.Tensor:
        """x (B, Nq, C) -> (B, Nq, C), attending to ``context``."""
        q, k, v = self.q_proj(x), self.k_proj(context.features), self.v_proj(context.features)
        mask = context.mask
        has_free = context.free_features is not None
        if has_free:
            k_free = self.k_proj(context.free_features)
            v = torch.cat([v, self.v_proj(context.free_features)], dim=1)
            mask = torch.cat([mask, context.free_mask], dim=1)
        head_dim = q.shape[-1] // self.num_heads
        if x_rotation is None or context.rotation is None:
            # content only: no rotation anywhere (position-free query, or absolute-position mode)
            if has_free:
                k = torch.cat([k, k_free], dim=1)
            qh, kh = self._heads(q), self._heads(k)
        else:
            q_rot = self._heads(Rotary3D.rotate(q, *x_rotation))
            k_rot = self._heads(Rotary3D.rotate(k, *context.rotation))
            if has_free:
                kf = self._heads(k_free)
                qh = torch.cat([q_rot, self._heads(q)], dim=-1)
                kh = torch.cat([F.pad(k_rot, (0, head_dim)), F.pad(kf, (head_dim, 0))], dim=2)
            else:
                qh, kh = q_rot, k_rot
        vh = self._heads(v)
        widened = qh.shape[-1] != head_dim
        if widened:  # fused CPU/GPU kernels need equal q/k/v widths: pad v, drop the padding after
            vh = F.pad(vh, (0, head_dim))
        attn = F.scaled_dot_product_attention(qh, kh, vh, attn_mask=mask[:, None, None, :], scale=head_dim**-0.5)
        if widened:
            attn = attn[..., :head_dim]
        x = self.norm1(x + self.out_proj(attn.transpose(1, 2).flatten(-2)))
        return self.norm2(x + self.ffn(x))


class CrossAttentionStack(nn.Module):
    """``num_layers`` relative cross-attention layers; the context stays fixed, the queries update."""

    def __init__(self, dim: int, num_heads: int, num_layers: int):
        super().__init__()
        self.layers = nn.ModuleList(RelativeCrossAttentionLayer(dim, num_heads) for _ in range(num_layers))

    def forward(self, x: torch.Tensor, x_rotation: Rotation | None, context: Context) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, x_rotation, context)
        return x
