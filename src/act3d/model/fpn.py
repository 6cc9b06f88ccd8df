"""Feature pyramid network (trainable) that keeps only the two maps Act3D uses.

Same computation as ``torchvision.ops.FeaturePyramidNetwork`` over all backbone levels (1x1 lateral
convs, nearest top-down upsampling and sums, a 3x3 output conv per level), but it only evaluates the
output conv for the coarse level (stride 8) in full. The fine level (stride 2) is returned lazily as
a :class:`FineFeatures`: its lateral conv, top-down sum and 3x3 output conv are evaluated only at the
tokens a fine stage attends to and their 3x3 neighbours (``gather``), which is exactly what the full
map would hold there (a test compares them, values and gradients). At 4 cameras of 128x128 and 256
fine tokens per sample that is 2,304 of the 16,384 stride-2 pixels per sample.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

COARSE_STRIDE = 8
FINE_STRIDE = 2


class FineFeatures:
    """The stride-2 FPN level, evaluated lazily.

    level0: backbone map (N_img, C0, Hf, Wf); lateral: its 1x1 conv to C; above: the stride-4 top-down
    map (N_img, C, Hf/2, Wf/2) (before its own output conv); conv: the 3x3 output conv.
    """

    def __init__(self, level0: torch.Tensor, lateral: nn.Conv2d, above: torch.Tensor, conv: nn.Conv2d):
        self.level0, self.lateral, self.above, self.conv = level0, lateral, above, conv

    @property
    def shape(self) -> tuple[int, int, int, int]:
        N, _, H, W = self.level0.shape
        return (N, self.conv.out_channels, H, W)

    def inner(self) -> torch.Tensor:
        """(N_img, C, Hf, Wf): the whole map before the output conv (reference)."""
        lateral = self.lateral(self.level0)
        return lateral + F.interpolate(self.above, size=lateral.shape[-2:], mode="nearest")

    def full(self) -> torch.Tensor:
        """(N_img, C, Hf, Wf): the whole output map (reference; costly at high resolution)."""
        return self.conv(self.inner())

    def gather(self, image_index: torch.Tensor, flat_index: torch.Tensor) -> torch.Tensor:
        """Output features at tokens (image_index, row * Wf + col), both (...,) int64 -> (..., C)."""
        _, C0, H, W = self.level0.shape
        Ha, Wa = self.above.shape[-2:]
        row, col = flat_index // W, flat_index % W
        offsets = torch.arange(-1, 2, device=row.device)
        rows = row[..., None, None] + offsets[:, None]  # (..., 3, 1)
        cols = col[..., None, None] + offsets[None, :]  # (..., 1, 3)
        inside = (rows >= 0) & (rows < H) & (cols >= 0) & (cols < W)  # the output conv's zero padding
        rows, cols = rows.clamp(0, H - 1), cols.clamp(0, W - 1)
        image = image_index[..., None, None]
        lateral_w = self.lateral.weight.reshape(self.lateral.out_channels, C0)
        lateral = self.level0.permute(0, 2, 3, 1)[image, rows, cols] @ lateral_w.T + self.lateral.bias
        # nearest upsampling: pixel (r, c) takes the above map's (floor(r * Ha / H), floor(c * Wa / W))
        above = self.above.permute(0, 2, 3, 1)[image, rows * Ha // H, cols * Wa // W]
        patches = (lateral + above) * inside[..., None]  # (..., 3, 3, C)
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

    def inner_maps(self, features: list[torch.Tensor], down_to: int = 0) -> list[torch.Tensor | None]:
        """Lateral + top-down maps (before the 3x3 output convs) for levels ``down_to`` and above
        (None below)."""
        inner: list[torch.Tensor | None] = [None] * len(features)
        last = self.inner_blocks[-1](features[-1])
        inner[-1] = last
        for i in range(len(features) - 2, down_to - 1, -1):
            lateral = self.inner_blocks[i](features[i])
            last = lateral + F.interpolate(last, size=lateral.shape[-2:], mode="nearest")
            inner[i] = last
        return inner

    def forward(self, features: list[torch.Tensor]) -> tuple[torch.Tensor, FineFeatures]:
        """features: backbone maps (N, C_i, H/s_i, W/s_i) -> coarse (N, C, H/8, W/8), lazy fine (stride 2)."""
        inner = self.inner_maps(features, down_to=self.fine_level + 1)
        coarse = self.coarse_block(inner[self.coarse_level])
        fine = self.fine_level
        return coarse, FineFeatures(features[fine], self.inner_blocks[fine], inner[fine + 1], self.fine_block)
