"""Observation in, keypose out: the one inference path that evaluation, visualisation and the policy
server share.

The policy turns an :class:`~act3d.types.Observation` (cameras of any resolution, depth in metres,
intrinsics, extrinsics, instruction, proprioception) into the model's inputs (cameras in the model's
order, resized to its resolution with intrinsics scaled to match, per-pixel world xyz lifted from
depth) and the model's output into a :class:`~act3d.types.Keypose`.

A checkpoint's ``config.extra`` records ``cameras`` (names, in order) and ``image_size`` ([H, W]).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from act3d import geometry
from act3d.model import Act3D, Act3DInputs
from act3d.types import CameraObservation, Keypose, Observation


class ObservationError(ValueError):
    """An observation is malformed; the message names the field."""


def resize_view(view: CameraObservation, size: tuple[int, int]) -> CameraObservation:
    """Resize one RGB-D view to ``size`` (H, W): RGB bilinear, depth nearest (no mixed depths),
    intrinsics scaled so every pixel keeps its ray."""
    H, W = view.depth.shape
    h, w = size
    if (H, W) == (h, w):
        return view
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


def check_view(name: str, view: CameraObservation) -> None:
    """Raise :class:`ObservationError` naming the camera and field when a view is malformed."""
    rgb, depth = np.asarray(view.rgb), np.asarray(view.depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ObservationError(f"cameras[{name!r}].rgb: expected (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if depth.shape != rgb.shape[:2]:
        raise ObservationError(f"cameras[{name!r}].depth: shape {depth.shape} does not match rgb {rgb.shape[:2]}")
    K = np.asarray(view.intrinsics)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ObservationError(f"cameras[{name!r}].intrinsics: expected a finite (3, 3) K with positive focals")
    if not geometry.is_rigid_transform(view.extrinsics):
        raise ObservationError(f"cameras[{name!r}].extrinsics: not a rigid (4, 4) camera-to-world transform")


class Act3DPolicy:
    """Wraps an :class:`Act3D` model for single observations.

    cameras: names in the model's order; image_size: (H, W) the model was trained at.
    num_ghost_points: total inference ghost points (default: the config's evaluation count).
    seed: ghost-point sampling seed; the sampler is re-seeded at :meth:`reset` for reproducible episodes.
    """

    def __init__(
        self,
        model: Act3D,
        cameras: Sequence[str] | None = None,
        image_size: tuple[int, int] | None = None,
        num_ghost_points: int | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ):
        extra = model.config.extra
        self.cameras = list(cameras or extra.get("cameras") or [])
        if not self.cameras:
            raise ValueError("cameras: not given and not recorded in the model config's extra['cameras']")
        size = image_size or extra.get("image_size")
        if size is None:
            raise ValueError("image_size: not given and not recorded in the model config's extra['image_size']")
        self.image_size = (int(size[0]), int(size[1]))
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.num_ghost_points = num_ghost_points
        self.seed = seed
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path, **kwargs) -> Act3DPolicy:
        """Load from a ``pretrained_model`` directory (config.json + model.safetensors)."""
        device = kwargs.get("device", "cpu")
        return cls(Act3D.from_pretrained(path, map_location=str(device)), **kwargs)

    def reset(self) -> None:
        """Start a new episode: re-seed ghost-point sampling."""
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed)

    def inputs(self, observations: Sequence[Observation]) -> Act3DInputs:
        """Batch observations into model inputs (cameras resized to the model's resolution)."""
        rgb, xyz, valid, pos, quat, grip = [], [], [], [], [], []
        for obs in observations:
            missing = [c for c in self.cameras if c not in obs.cameras]
            if missing:
                raise ObservationError(
                    f"cameras: missing {missing} (model uses {self.cameras}, got {list(obs.cameras)})"
                )
            for cam in self.cameras:
                check_view(cam, obs.cameras[cam])
                view = resize_view(obs.cameras[cam], self.image_size)
                p, m = geometry.lift_depth(view.depth, view.intrinsics, view.extrinsics)
                rgb.append(torch.from_numpy(np.ascontiguousarray(view.rgb)).permute(2, 0, 1).float() / 255.0)
                xyz.append(torch.from_numpy(p).permute(2, 0, 1))
                valid.append(torch.from_numpy(m))
            ee_position = np.asarray(obs.ee_position, dtype=np.float64)
            if ee_position.shape != (3,) or not np.all(np.isfinite(ee_position)):
                raise ObservationError(f"ee_position: expected 3 finite numbers, got {ee_position}")
            ee_quat = np.asarray(obs.ee_quat, dtype=np.float64)
            if ee_quat.shape != (4,) or not geometry.is_unit_quat(ee_quat, atol=1e-2):
                raise ObservationError(f"ee_quat: expected a unit quaternion (x, y, z, w), got {ee_quat}")
            pos.append(ee_position)
            quat.append(geometry.quat_normalize(ee_quat))
            grip.append(float(obs.gripper_open))
        B, n = len(observations), len(self.cameras)
        H, W = self.image_size
        tokens, mask = self.model.encode_instructions([obs.instruction for obs in observations])
        return Act3DInputs(
            rgb=torch.stack(rgb).view(B, n, 3, H, W),
            xyz=torch.stack(xyz).view(B, n, 3, H, W),
            valid=torch.stack(valid).view(B, n, H, W),
            ee_position=torch.tensor(np.stack(pos), dtype=torch.float32),
            ee_quat=torch.tensor(np.stack(quat), dtype=torch.float32),
            gripper_open=torch.tensor(grip, dtype=torch.float32),
            instruction_tokens=tokens,
            instruction_mask=mask,
        ).to(self.device)

    @torch.no_grad()
    def predict_batch(self, observations: Sequence[Observation], with_stages: bool = False) -> list[Keypose]:
        """One keypose per observation. ``with_stages`` adds per-stage ghost points/scores to ``info``."""
        if len(observations) == 0:
            raise ObservationError("observations: empty batch")
        start = time.perf_counter()
        inputs = self.inputs(observations)
        out = self.model(inputs, num_ghost_points=self.num_ghost_points, generator=self.generator)
        seconds = time.perf_counter() - start
        keyposes = []
        for b in range(len(observations)):
            info = {"seconds": seconds / len(observations),
                    "gripper_open_probability": float(torch.sigmoid(out.gripper_open_logit[b])),
                    "ignore_collisions_probability": float(torch.sigmoid(out.ignore_collisions_logit[b]))}
            if with_stages:
                info["stages"] = [
                    {"ghost_points": s.ghost_points[b].cpu().numpy(), "scores": s.scores[b].float().cpu().numpy(),
                     "selected": s.selected[b].cpu().numpy()}
                    for s in out.stages
                ]
            keyposes.append(Keypose(
                position=out.position[b].double().cpu().numpy(),
                quat=geometry.quat_normalize(out.quat[b].double().cpu().numpy()),
                gripper_open=bool(out.gripper_open_logit[b] > 0),
                ignore_collisions=bool(out.ignore_collisions_logit[b] > 0),
                info=info,
            ))
        return keyposes

    def predict(self, observation: Observation) -> Keypose:
        """The next keypose for one observation."""
        return self.predict_batch([observation])[0]
