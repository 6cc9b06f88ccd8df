"""One camera view -> model inputs: the single conversion that training data, the policy, the policy
server and the feature cache all use, so that what a model is trained on and what it is served are the
same tensors.

- :func:`check_view`   the one validator of a :class:`~act3d.types.CameraObservation` (with
                       :func:`check_rgb`, :func:`check_camera` for its parts)
- :func:`crop_view`    a pixel box, principal point shifted to match
- :func:`resize_view`  to (H, W): RGB bilinear (antialiased), depth nearest, intrinsics scaled
- :func:`fit_view`     any resolution -> (H, W): centre-crop to the aspect ratio, then resize
- :func:`view_tensors` rgb (3, H, W) float32 in [0, 1], xyz (3, H, W) float32 world metres (0 where
                       invalid), valid (H, W) bool: depth lifted with :func:`act3d.geometry.lift_depth`

Conventions (:mod:`act3d.geometry`): intrinsics (3, 3) in pixels, pixel centres at integers; extrinsics
(4, 4) T_world_camera, OpenCV axes; depth float32 metres, 0 / non-finite = invalid.

Importing this module needs only numpy: torch is imported by the functions that build tensors, so the
robot client (``act3d.real_robot``) validates and crops views without installing torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from act3d import geometry
from act3d.errors import FieldError
from act3d.types import CameraObservation

if TYPE_CHECKING:
    import torch


def check_view(view: CameraObservation, name: str = "camera") -> CameraObservation:
    """Raise :class:`~act3d.errors.FieldError` naming ``<name>.<field>`` when a view is malformed:
    rgb not (H, W, 3) uint8 with H, W > 0, depth not (H, W), intrinsics not a finite (3, 3) K with
    positive focals, extrinsics not a rigid (4, 4) transform. Returns ``view``."""
    if not isinstance(view, CameraObservation):
        raise FieldError(name, f"expected a CameraObservation, got {type(view).__name__}")
    rgb = check_rgb(view.rgb, f"{name}.rgb")
    depth = np.asarray(view.depth)
    if depth.shape != rgb.shape[:2]:
        raise FieldError(f"{name}.depth", f"shape {list(depth.shape)} does not match rgb {list(rgb.shape[:2])}")
    check_camera(view.intrinsics, view.extrinsics, name)
    return view


def check_rgb(rgb, name: str = "rgb") -> np.ndarray:
    """(H, W, 3) uint8 with H, W > 0, or :class:`~act3d.errors.FieldError` naming ``name``."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or min(rgb.shape[:2]) == 0:
        raise FieldError(name, f"expected (H, W, 3) uint8, got {list(rgb.shape)} {rgb.dtype}")
    return rgb


def check_camera(K, T_world_camera, name: str = "camera") -> tuple[np.ndarray, np.ndarray]:
    """(K (3, 3), T_world_camera (4, 4)) as float64, or :class:`~act3d.errors.FieldError` naming
    ``<name>.intrinsics`` (not finite, or focals not positive) or ``<name>.extrinsics`` (not rigid)."""
    try:
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        K = np.full((3, 3), np.nan)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FieldError(f"{name}.intrinsics", f"expected a finite (3, 3) K with positive focals, got {K.tolist()}")
    if not geometry.is_rigid_transform(T_world_camera):
        raise FieldError(f"{name}.extrinsics", "expected a finite rigid (4, 4) T_world_camera (rotation + [0 0 0 1])")
    return K, np.asarray(T_world_camera, dtype=np.float64)


def crop_view(view: CameraObservation, top: int, left: int, height: int, width: int) -> CameraObservation:
    """Pixels [top, top + height) x [left, left + width); the principal point shifts with the crop."""
    H, W = view.depth.shape
    if not (0 <= top and 0 <= left and height > 0 and width > 0 and top + height <= H and left + width <= W):
        raise FieldError("crop", f"box (top={top}, left={left}, height={height}, width={width}) outside {H}x{W}")
    K = np.asarray(view.intrinsics, dtype=np.float64).copy()
    K[0, 2] -= left
    K[1, 2] -= top
    return CameraObservation(
        rgb=view.rgb[top:top + height, left:left + width],
        depth=view.depth[top:top + height, left:left + width],
        intrinsics=K,
        extrinsics=view.extrinsics,
    )


def resize_view(view: CameraObservation, size: tuple[int, int]) -> CameraObservation:
    """Resize one RGB-D view to ``size`` (H, W): RGB bilinear (antialiased), depth nearest (no mixed
    depths), intrinsics scaled so every pixel keeps its ray. A view already at ``size`` is returned as is."""
    H, W = view.depth.shape
    h, w = size
    if (H, W) == (h, w):
        return view
    import torch
    import torch.nn.functional as F

    sx, sy = w / W, h / H
    K = np.asarray(view.intrinsics, dtype=np.float64).copy()
    # pixel centres at integers: u' + 0.5 = (u + 0.5) * s
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    rgb = torch.from_numpy(np.ascontiguousarray(view.rgb)).permute(2, 0, 1)[None].float()
    rgb = F.interpolate(rgb, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
    depth = torch.from_numpy(np.ascontiguousarray(view.depth, dtype=np.float32))[None, None]
    depth = F.interpolate(depth, size=(h, w), mode="nearest")
    return CameraObservation(
        rgb=rgb[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy(),
        depth=depth[0, 0].numpy(),
        intrinsics=K,
        extrinsics=np.asarray(view.extrinsics, dtype=np.float64),
    )


def fit_view(view: CameraObservation, size: tuple[int, int], mode: str = "crop") -> CameraObservation:
    """Bring a view of any resolution to ``size`` (H, W) with intrinsics to match.

    ``"crop"``: centre-crop to the target aspect ratio, then resize (square pixels stay square).
    ``"resize"``: resize directly (fx and fy scale differently when the aspect ratios differ).
    """
    if mode not in ("crop", "resize"):
        raise FieldError("fit", f"expected 'crop' or 'resize', got {mode!r}")
    if mode == "crop":
        H, W = view.depth.shape
        h, w = size
        if H * w > W * h:  # too tall
            ch = max(1, round(W * h / w))
            view = crop_view(view, (H - ch) // 2, 0, ch, W)
        elif H * w < W * h:  # too wide
            cw = max(1, round(H * w / h))
            view = crop_view(view, 0, (W - cw) // 2, H, cw)
    return resize_view(view, size)


def rgb_tensor(rgb: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float32 in [0, 1]."""
    import torch

    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0


def view_tensors(view: CameraObservation, size: tuple[int, int] | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One view as model inputs, resized to ``size`` (H, W) first when given and different:
    rgb (3, H, W) float32 in [0, 1], xyz (3, H, W) float32 world metres (0 where invalid),
    valid (H, W) bool (depth > 0 and finite)."""
    import torch

    if size is not None:
        view = resize_view(view, size)
    xyz, valid = geometry.lift_depth(view.depth, view.intrinsics, view.extrinsics)
    return rgb_tensor(view.rgb), torch.from_numpy(xyz).permute(2, 0, 1), torch.from_numpy(valid)
