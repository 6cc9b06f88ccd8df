"""Training-time augmentation on torch tensors, deterministic under a ``torch.Generator``.

- Random rescale-crop (reference: one scale in [0.75, 1.25] per sample, crop or pad back to H x W),
  applied to RGB (bilinear), xyz and validity (nearest: every kept pixel keeps its exact 3D point)
  together, so the 3D scene is unchanged and only the pixels that see it move.
- Optional yaw rotation about the vertical axis through ``yaw_center`` (use the workspace centre):
  rotates the xyz maps, the target and the proprioception consistently. Rotated points may leave the
  workspace box; keep ``max_yaw`` small or grow the bounds.

A sample is the dict produced by :class:`act3d.data.dataset.KeyposeDataset`: ``rgb (N, 3, H, W)``,
``xyz (N, 3, H, W)``, ``valid (N, H, W)``, ``ee_position (3,)``, ``ee_quat (4,)``,
``target_position (3,)``, ``target_quat (4,)`` (N = cameras). A batch adds a leading B.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from act3d import geometry
from act3d.data.bounds import WorkspaceBounds
from act3d.data.schema import DataError


@dataclass
class AugmentConfig:
    """scale_range: (min, max) rescale factor, or None for no rescale-crop.
    max_yaw: radians; yaw drawn uniformly in [-max_yaw, max_yaw] (0 = off).
    yaw_center: (3,) world point the vertical rotation axis passes through (needed when max_yaw > 0)."""

    scale_range: tuple[float, float] | None = (0.75, 1.25)
    max_yaw: float = 0.0
    yaw_center: tuple[float, float, float] | None = None

    def __post_init__(self):
        if self.scale_range is not None:
            lo, hi = self.scale_range
            if not 0 < lo <= hi:
                raise DataError(
                    f"AugmentConfig.scale_range must satisfy 0 < min <= max, got {self.scale_range}"
                )
        if self.max_yaw < 0:
            raise DataError(f"AugmentConfig.max_yaw must be >= 0, got {self.max_yaw}")
        if self.max_yaw > 0 and (self.yaw_center is None or len(self.yaw_center) != 3):
            raise DataError(
                "AugmentConfig.yaw_center (3,) is required when max_yaw > 0 (use the workspace centre)"
            )

    @property
    def changes_images(self) -> bool:
        """True when the images change (rescale-crop); a yaw rotation changes only xyz, targets and
        proprioception, so features computed from the stored images stay valid (feature cache)."""
        return self.scale_range is not None


def _uniform(lo: float, hi: float, generator: torch.Generator) -> float:
    return float(lo + (hi - lo) * torch.rand((), generator=generator))


def rescale_crop(
    rgb: torch.Tensor, xyz: torch.Tensor, valid: torch.Tensor, scale: float, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rescale all N views by ``scale`` then crop (scale > 1) or zero-pad (scale < 1) back to H x W at
    a random offset. rgb (N, 3, H, W), xyz (N, 3, H, W), valid (N, H, W) bool; same shapes out."""
    N, _, H, W = rgb.shape
    h, w = max(1, round(H * scale)), max(1, round(W * scale))
    rgb_s = F.interpolate(rgb, size=(h, w), mode="bilinear", align_corners=False).clamp(0, 1)
    xyz_s = F.interpolate(xyz, size=(h, w), mode="nearest")
    valid_s = F.interpolate(valid[:, None].float(), size=(h, w), mode="nearest")[:, 0] > 0.5
    xyz_s = xyz_s * valid_s[:, None]

    def offset(big: int, small: int) -> int:
        return int(torch.randint(0, big - small + 1, (), generator=generator))

    out_rgb, out_xyz = rgb.new_zeros(rgb.shape), xyz.new_zeros(xyz.shape)
    out_valid = torch.zeros_like(valid)
    # source window (crop) and destination window (pad) per axis
    sy, dy = (offset(h, H), 0) if h >= H else (0, offset(H, h))
    sx, dx = (offset(w, W), 0) if w >= W else (0, offset(W, w))
    ch, cw = min(h, H), min(w, W)
    out_rgb[:, :, dy : dy + ch, dx : dx + cw] = rgb_s[:, :, sy : sy + ch, sx : sx + cw]
    out_xyz[:, :, dy : dy + ch, dx : dx + cw] = xyz_s[:, :, sy : sy + ch, sx : sx + cw]
    out_valid[:, dy : dy + ch, dx : dx + cw] = valid_s[:, sy : sy + ch, sx : sx + cw]
    return out_rgb, out_xyz, out_valid


def _rotate_quat(q: torch.Tensor, yaw: float) -> torch.Tensor:
    rotated = geometry.quat_multiply(geometry.yaw_quat(yaw), q.detach().cpu().double().numpy())
    return torch.as_tensor(rotated, dtype=q.dtype, device=q.device)


def yaw_rotate(sample: dict, yaw: float, center) -> dict:
    """Rotate a sample's scene by ``yaw`` radians about the vertical axis through ``center`` (3,):
    xyz maps (invalid pixels stay 0), ee / target positions and quaternions. Returns a new dict."""
    c = torch.as_tensor(np.asarray(center, dtype=np.float64))
    R = torch.as_tensor(geometry.quat_to_matrix(geometry.yaw_quat(yaw)))

    def rot_points(p: torch.Tensor) -> torch.Tensor:  # (..., 3)
        Rp, cp = R.to(p), c.to(p)
        return (p - cp) @ Rp.T + cp

    out = dict(sample)
    xyz = sample["xyz"].movedim(-3, -1)  # (..., H, W, 3)
    out["xyz"] = (rot_points(xyz) * sample["valid"][..., None]).movedim(-1, -3)
    for key in ("ee_position", "target_position"):
        out[key] = rot_points(sample[key])
    for key in ("ee_quat", "target_quat"):
        out[key] = _rotate_quat(sample[key], yaw)
    return out


def yaw_outside_fraction(points: np.ndarray, bounds: WorkspaceBounds, max_yaw: float, num_angles: int = 21) -> float:
    """Share of ``points`` (N, 3) metres that leave ``bounds`` when rotated about the vertical axis through
    the box centre, averaged over ``num_angles`` yaws evenly spaced in [-max_yaw, max_yaw] radians: the
    expected share of keypose targets that the yaw augmentation (centred on the workspace) moves out of the
    workspace box, where the ghost points cannot reach them."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0 or not np.all(np.isfinite(p)):
        raise DataError(f"yaw_outside_fraction: points must be finite (N, 3) with N >= 1, got shape {p.shape}")
    if not np.isfinite(max_yaw) or max_yaw < 0:
        raise DataError(f"yaw_outside_fraction: max_yaw must be >= 0 radians, got {max_yaw}")
    if num_angles < 1:
        raise DataError(f"yaw_outside_fraction: num_angles must be >= 1, got {num_angles}")
    c = bounds.center
    outside = [~bounds.contains((p - c) @ geometry.quat_to_matrix(geometry.yaw_quat(y)).T + c)
               for y in np.linspace(-max_yaw, max_yaw, num_angles)]
    return float(np.mean(outside))


def augment_sample(sample: dict, config: AugmentConfig, generator: torch.Generator) -> dict:
    """Random rescale-crop and yaw of one sample (see module doc); a new dict, input untouched."""
    out = dict(sample)
    if config.scale_range is not None:
        scale = _uniform(*config.scale_range, generator)
        out["rgb"], out["xyz"], out["valid"] = rescale_crop(
            out["rgb"], out["xyz"], out["valid"], scale, generator
        )
    if config.max_yaw > 0:
        out = yaw_rotate(out, _uniform(-config.max_yaw, config.max_yaw, generator), config.yaw_center)
    return out


def augment_batch(batch: dict, config: AugmentConfig, generator: torch.Generator) -> dict:
    """:func:`augment_sample` on each item of a collated batch (B leading), independent draws."""
    B = batch["rgb"].shape[0]
    keys = ["rgb", "xyz", "valid", "ee_position", "ee_quat", "target_position", "target_quat"]
    items = [augment_sample({k: batch[k][b] for k in keys}, config, generator) for b in range(B)]
    out = dict(batch)
    for k in keys:
        out[k] = torch.stack([item[k] for item in items])
    return out
