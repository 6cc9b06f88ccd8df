"""Observation in, keypose out: the one inference path that evaluation, visualisation and the policy
server share.

The policy turns an :class:`~act3d.types.Observation` (cameras of any resolution, depth in metres,
intrinsics, extrinsics, instruction, proprioception) into the model's inputs (cameras in the model's
order, converted by :func:`act3d.views.view_tensors` as the training data are: resized to its resolution
with intrinsics scaled to match, per-pixel world xyz lifted from depth) and the model's output into a
:class:`~act3d.types.Keypose`.

A checkpoint's ``config.extra`` records ``cameras`` (names, in order) and ``image_size`` ([H, W]).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from act3d import geometry
from act3d.errors import ConfigError, ObservationError
from act3d.model import Act3D, Act3DInputs
from act3d.model.precision import use_bf16
from act3d.types import Keypose, Observation
from act3d.views import check_view, view_tensors


class Act3DPolicy:
    """Wraps an :class:`Act3D` model for single observations.

    cameras: names in the model's order; image_size: (H, W) the model was trained at.
    num_ghost_points: total inference ghost points (default: the config's evaluation count).
    refine_passes: inference refinement passes of the fine stages (default: the config's ``refine_passes``).
    seed: ghost-point sampling seed; the sampler is re-seeded at :meth:`reset` for reproducible episodes.
    bf16: autocast in bfloat16 ("auto" = on CUDA, off on CPU; "on"; "off"), as training's ``optim.bf16``.

    A call whose images are bit-identical to the previous call's reuses that call's backbone maps: the
    same numbers, without the backbone's pass (about 0.1 s of the CPU config's 0.3-0.4 s call on one core).
    In simulation a keypose that could not be executed leaves the scene as it was, so the next call sees
    the same images (and draws new ghost points).
    """

    def __init__(
        self,
        model: Act3D,
        cameras: Sequence[str] | None = None,
        image_size: tuple[int, int] | None = None,
        num_ghost_points: int | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
        bf16: str = "auto",
        refine_passes: int | None = None,
    ):
        extra = model.config.extra
        self.cameras = list(cameras or extra.get("cameras") or [])
        if not self.cameras:
            raise ConfigError("cameras: not given and not recorded in the model config's extra['cameras']")
        size = image_size or extra.get("image_size")
        if size is None:
            raise ConfigError("image_size: not given and not recorded in the model config's extra['image_size']")
        self.image_size = (int(size[0]), int(size[1]))
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.bf16 = use_bf16(bf16, self.device)
        model.config.checked_num_ghost_points(num_ghost_points)
        self.num_ghost_points = num_ghost_points
        model.config.checked_refine_passes(refine_passes)
        self.refine_passes = refine_passes
        self.seed = seed
        self._last_backbone: tuple[torch.Tensor, list[torch.Tensor]] | None = None  # (rgb, its maps)
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path, **kwargs) -> Act3DPolicy:
        """Load from a ``pretrained_model`` directory (config.json + model.safetensors)."""
        device = kwargs.get("device", "cpu")
        return cls(Act3D.from_pretrained(path, map_location=str(device)), **kwargs)

    def reset(self) -> None:
        """Start a new episode: re-seed ghost-point sampling, forget the previous call's backbone maps."""
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed)
        self._last_backbone = None

    def inputs(self, observations: Sequence[Observation]) -> Act3DInputs:
        """Batch observations into model inputs (cameras resized to the model's resolution), checked once here
        (:meth:`Act3DInputs.validate`: the model does not check them again)."""
        rgb, xyz, valid, pos, quat, grip = [], [], [], [], [], []
        for obs in observations:
            missing = [c for c in self.cameras if c not in obs.cameras]
            if missing:
                raise ObservationError(
                    f"cameras: missing {missing} (model uses {self.cameras}, got {list(obs.cameras)})"
                )
            for cam in self.cameras:
                view = check_view(obs.cameras[cam], f"cameras[{cam!r}]")
                r, p, m = view_tensors(view, self.image_size)
                rgb.append(r)
                xyz.append(p)
                valid.append(m)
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
        inputs = Act3DInputs(
            rgb=torch.stack(rgb).view(B, n, 3, H, W),
            xyz=torch.stack(xyz).view(B, n, 3, H, W),
            valid=torch.stack(valid).view(B, n, H, W),
            ee_position=torch.tensor(np.stack(pos), dtype=torch.float32),
            ee_quat=torch.tensor(np.stack(quat), dtype=torch.float32),
            gripper_open=torch.tensor(grip, dtype=torch.float32),
            instruction_tokens=tokens,
            instruction_mask=mask,
        )
        inputs.validate(self.model.needs_language)  # the boundary: e.g. no camera with a valid depth pixel
        return inputs.to(self.device)

    @torch.no_grad()
    def predict_batch(self, observations: Sequence[Observation], with_stages: bool = False,
                      seeds: Sequence[int] | None = None) -> list[Keypose]:
        """One keypose per observation. ``with_stages`` adds per-stage ghost points/scores to ``info``.
        ``seeds``: one ghost-point seed per observation, each sampled as if it were alone (its keypose then
        does not depend on the rest of the batch, nor on earlier calls); None = the episode's generator."""
        if len(observations) == 0:
            raise ObservationError("observations: empty batch")
        if seeds is not None and len(seeds) != len(observations):
            raise ObservationError(f"seeds: {len(seeds)} seeds for {len(observations)} observations")
        start = time.perf_counter()
        inputs = self.inputs(observations)
        generator = self.generator if seeds is None else [
            torch.Generator(device=self.device).manual_seed(int(s)) for s in seeds]
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            out = self.model(inputs, num_ghost_points=self.num_ghost_points, generator=generator,
                             backbone_features=self._backbone_maps(inputs.rgb), refine_passes=self.refine_passes)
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

    def _backbone_maps(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        """The model's backbone maps of ``rgb`` (B, n_cam, 3, H, W), from the previous call when its images
        were the same (bit for bit, same shape)."""
        last = self._last_backbone
        if last is not None and last[0].shape == rgb.shape and torch.equal(last[0], rgb):
            return last[1]
        maps = self.model.backbone_maps(rgb)
        self._last_backbone = (rgb, maps)
        return maps

    def predict(self, observation: Observation) -> Keypose:
        """The next keypose for one observation."""
        return self.predict_batch([observation])[0]
