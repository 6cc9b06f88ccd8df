"""Feature pyramid network (trainable) that keeps only the two maps Act3D uses.

Same computation as ``torchvision.ops.FeaturePyramidNetwork`` over all backbone levels (1x1 lateral
convs, nearest top-down upsampling and sums, a 3x3 output conv per level), but it only evaluates the
output conv for the coarse level (stride 8) in full. The fine level (stride 2) is returned lazily as
a :class:`FineFeatures`: its 3x3 output conv is evaluated only at the tokens a fine stage attends to
(``gather``), which is exactly what the full map would hold there (a test compares them).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

COARSE_STRIDE = 8
FINE_STRIDE = 2


class FineFeatures:
    """Stride-2 FPN level before its 3x3 output conv; ``gather`` evaluates the conv at chosen tokens."""

    def __init__(self, inner: torch.Tensor, conv: nn.Conv2d):
        self.inner = inner  # (N_img, C, Hf, Wf)
        self.conv = conv

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return tuple(self.inner.shape)

    def full(self) -> torch.Tensor:
        """(N_img, C, Hf, Wf): the whole output map (reference; costly at high resolution)."""
        return self.conv(self.inner)

    def gather(self, image_index: torch.Tensor, flat_index: torch.Tensor) -> torch.Tensor:
        """Output features at tokens (image_index, row * Wf + col), both (...,) int64 -> (..., C)."""
        N, C, H, W = self.inner.shape
        padded = F.pad(self.inner, (1, 1, 1, 1)).permute(0, 2, 3, 1)  # (N, H+2, W+2, C)
        row, col = flat_index // W, flat_index % W
        offsets = torch.arange(3, device=row.device)
        rows = (row[..., None, None] + offsets[:, None])  # (..., 3, 1)
        cols = (col[..., None, None] + offsets[None, :])  # (..., 1, 3)
        patches = padded[image_index[..., None, None], rows, cols]  # (..., 3, 3, C)
        weight = self.conv.weight.permute(0, 2, 3, 1).reshape(self.conv.out_channels, -1)  # (C_out, 9C)
        out = patches.flatten(-3) @ weight.T
        return out + self.conv.bias if self.conv.bias is not None else out


class CoarseFineFPN(nn.Module):
    """FPN over backbone levels at strides 2, 4, 8(, 16, 32) -> coarse (stride 8) and fine (stride 2)."""

    def __init__(self, in_channels: tuple[int, ...], width: int):
        super().__init__()
        self.inner_blocks = nn.ModuleList(nn.Conv2d(c, width, 1) for c in in_channels)
        # 3x3 output convs only for the two levels used (unused parameters would upset DDP)
        self.coarse_block = nn.Conv2d(width, width, 3, padding=1)
        self.fine_block = nn.Conv2d(width, width, 3, padding=1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):  # torchvision's FPN initialisation
                nn.init.kaiming_uniform_(m.weight, a=1)
                nn.init.constant_(m.bias, 0)
        self.coarse_level = 2  # strides 2, 4, 8, ...: index 2 is stride 8
        self.fine_level = 0

    def inner_maps(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        """Lateral + top-down maps for every level (before the 3x3 output convs)."""
        inner = [None] * len(features)
        last = self.inner_blocks[-1](features[-1])
        inner[-1] = last
        for i in range(len(features) - 2, -1, -1):
            lateral = self.inner_blocks[i](features[i])
            last = lateral + F.interpolate(last, size=lateral.shape[-2:], mode="nearest")
            inner[i] = last
        return inner

    def forward(self, features: list[torch.Tensor]) -> tuple[torch.Tensor, FineFeatures]:
        """features: backbone maps (N, C_i, H/s_i, W/s_i) -> coarse (N, C, H/8, W/8), lazy fine (stride 2)."""
        inner = self.inner_maps(features)
        coarse = self.coarse_block(inner[self.coarse_level])
        return coarse, FineFeatures(inner[self.fine_level], self.fine_block)
