"""What the Act3D network reads and returns: :class:`Act3DInputs` (one batch of observations, with the
check that names a malformed field), :class:`StageOutput` and :class:`Act3DOutput`.

Inputs are checked once, where they enter the library: the policy (:mod:`act3d.policy`, from views checked by
:mod:`act3d.views`), the server's wire format and the training data are checked on their way in, and
:meth:`Act3DInputs.validate` is the check for inputs built by hand. The network itself does not check them
again on every forward pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from act3d.errors import InputError


@dataclass
class Act3DInputs:
    """One batch of observations.

    rgb: (B, n_cam, 3, H, W) float in [0, 1]; xyz: (B, n_cam, 3, H, W) world metres per pixel;
    valid: (B, n_cam, H, W) bool (pixel has valid depth); H and W multiples of 32.
    instruction_tokens: (B, L, D) float and instruction_mask: (B, L) bool (True = real token), or None
    when the model has no language encoder (see :meth:`Act3D.encode_instructions`).
    ee_position: (B, 3) metres; ee_quat: (B, 4) xyzw unit; gripper_open: (B,) in {0, 1}.
    """

    rgb: torch.Tensor
    xyz: torch.Tensor
    valid: torch.Tensor
    ee_position: torch.Tensor
    ee_quat: torch.Tensor
    gripper_open: torch.Tensor
    instruction_tokens: torch.Tensor | None = None
    instruction_mask: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> Act3DInputs:
        return Act3DInputs(**{k: (v.to(device) if v is not None else None) for k, v in self.__dict__.items()})

    def validate(self, needs_language: bool) -> None:
        """Raise :class:`InputError` naming the first malformed input."""
        for name in ("rgb", "xyz", "valid", "ee_position", "ee_quat", "gripper_open"):
            if not isinstance(getattr(self, name), torch.Tensor):
                raise InputError(f"{name}: must be a torch.Tensor, got {type(getattr(self, name)).__name__}")
        if self.rgb.ndim != 5 or self.rgb.shape[2] != 3:
            raise InputError(f"rgb: expected (B, n_cam, 3, H, W), got {tuple(self.rgb.shape)}")
        B, n_cam, _, H, W = self.rgb.shape
        if B == 0 or n_cam == 0:
            raise InputError(f"rgb: empty batch or no camera, shape {tuple(self.rgb.shape)}")
        if H % 32 or W % 32:
            raise InputError(f"rgb: height and width must be multiples of 32, got {H}x{W}")
        expect = {
            "xyz": (B, n_cam, 3, H, W),
            "valid": (B, n_cam, H, W),
            "ee_position": (B, 3),
            "ee_quat": (B, 4),
            "gripper_open": (B,),
        }
        for name, shape in expect.items():
            if tuple(getattr(self, name).shape) != shape:
                raise InputError(f"{name}: expected shape {shape}, got {tuple(getattr(self, name).shape)}")
        if self.valid.dtype != torch.bool:
            raise InputError(f"valid: must be bool, got {self.valid.dtype}")
        if not torch.isfinite(self.rgb).all():
            raise InputError("rgb: contains NaN or inf")
        if self.rgb.min() < 0 or self.rgb.max() > 1:
            raise InputError("rgb: values must be in [0, 1] (divide uint8 images by 255)")
        if not torch.isfinite(torch.where(self.valid.unsqueeze(2), self.xyz, 0.0)).all():
            raise InputError("xyz: NaN or inf at pixels marked valid")
        empty = ~self.valid.flatten(1).any(dim=1)
        if empty.any():
            raise InputError(f"valid: no valid depth pixel in any camera for batch element(s) "
                             f"{empty.nonzero().flatten().tolist()}")
        for name in ("ee_position", "ee_quat", "gripper_open"):
            if not torch.isfinite(getattr(self, name)).all():
                raise InputError(f"{name}: contains NaN or inf")
        norms = self.ee_quat.norm(dim=-1)
        if ((norms - 1).abs() > 1e-2).any():
            raise InputError(f"ee_quat: must be unit quaternions (xyzw), got norms {norms.tolist()}")
        if needs_language:
            if self.instruction_tokens is None or self.instruction_mask is None:
                raise InputError("instruction_tokens / instruction_mask: required by this model's language encoder")
            if self.instruction_tokens.ndim != 3 or self.instruction_tokens.shape[0] != B:
                raise InputError(f"instruction_tokens: expected (B={B}, L, D), got "
                                 f"{tuple(self.instruction_tokens.shape)}")
            if tuple(self.instruction_mask.shape) != tuple(self.instruction_tokens.shape[:2]):
                raise InputError("instruction_mask: must be (B, L) like instruction_tokens")
            if not self.instruction_mask.any(dim=1).all():
                raise InputError("instruction_mask: an instruction has no token")
            if not torch.isfinite(self.instruction_tokens).all():
                raise InputError("instruction_tokens: contains NaN or inf")


@dataclass
class StageOutput:
    """One coarse-to-fine stage. ghost_points (B, N, 3) metres; scores (B, N) logits;
    selected (B, 3): best ghost point; anchor (B, 3) or None: centre of this stage's ball."""

    ghost_points: torch.Tensor
    scores: torch.Tensor
    selected: torch.Tensor
    anchor: torch.Tensor | None


@dataclass
class Act3DOutput:
    """position (B, 3) metres; quat (B, 4) xyzw unit; gripper_open_logit, ignore_collisions_logit (B,);
    stages: per-stage ghost points and scores, in the order run (with
    ``refine_passes`` at inference, each pass appends its num_stages - 1 fine stages); rotation_logits
    (B, 3, rotation_bins) Euler-angle logits with ``rotation_bins`` (``quat`` is their decoding), else None."""

    position: torch.Tensor
    quat: torch.Tensor
    gripper_open_logit: torch.Tensor
    ignore_collisions_logit: torch.Tensor
    stages: list[StageOutput] = field(default_factory=list)
    rotation_logits: torch.Tensor | None = None
