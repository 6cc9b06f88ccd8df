"""Act3D model configuration: one dataclass, saved as JSON beside the weights.

Every ablation of the paper is a field here (weight tying, relative vs absolute positions, fine stages
on global coarse features, number of stages, inference ghost points). Types are checked by
:mod:`act3d.typed_config` when built from a dict or JSON; :meth:`Act3DConfig.validate` checks ranges.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from act3d import typed_config
from act3d.errors import ConfigError
from act3d.typed_config import STRICT, CommaList

BACKBONES = ("efficientnet_lite0", "clip_rn50", "none")
LANGUAGE_ENCODERS = ("minilm", "clip", "none")
POSITION_ENCODINGS = ("relative", "absolute")
FINE_CONTEXTS = ("local_fine", "global_coarse")


@dataclass
class Act3DConfig(typed_config.TypedConfig):
    """Hyper-parameters of the Act3D network. Lengths in metres."""

    __pydantic_config__ = STRICT
    # options tried and not adopted (their runs: docs/results/); old checkpoints hold them switched off
    RETIRED = {name: (off, "act3d commit 4f6c380") for name, off in
               {"regress_offset": False, "ghost_at_gripper": False, "token_colour_cells": 1}.items()}

    # --- encoders (frozen) ---
    backbone: str = "efficientnet_lite0"
    backbone_pretrained: bool = True  # False: random frozen weights (benchmarks and tests only)
    backbone_weights: str | None = None  # a local weights file (clip_rn50); None: the usual cache
    language: str = "minilm"
    # --- widths ---
    embedding_dim: int = 60  # C: 60 single-task, 120 multi-task (paper)
    num_heads: int = 4
    num_attention_layers: int = 2  # cross-attention layers per module (paper: 2)
    num_language_layers: int = 2  # visual tokens -> language cross-attention layers
    # --- 3D positions ---
    position_encoding: str = "relative"  # "absolute": the paper's ablation (positions added as features)
    rope_base: float = 10000.0
    # positions are multiplied by this before the rotary encoding. 1 = raw metres (public code); 50 learns
    # far faster (tests/test_model_learning.py, docs/results/ablations.md): the fastest wavelength becomes
    # 12.6 cm, not 6.3 m
    position_scale: float = 50.0
    # --- coarse-to-fine ghost points ---
    num_stages: int = 3
    ball_diameters: CommaList[tuple[float, ...]] = (0.16, 0.04)  # one per stage after the first
    num_ghost_points_train: int = 1000  # total over stages
    num_ghost_points_eval: int = 10000  # total over stages
    num_fine_tokens: int | None = None  # K nearest fine tokens per fine stage; None = coarse token count
    fine_context: str = "local_fine"  # "global_coarse": fine stages attend to all coarse tokens
    weight_tying: bool = True  # the same attention modules serve every stage
    anchor_to_ground_truth: bool = True  # training: centre fine stages on the true position
    # metres (not in the paper): with ground-truth anchors, training anchors are drawn uniformly in the ball
    # of this radius around the true position, per sample, so the fine stages and the query (which predicts
    # the rotation) also learn off-centre anchors, as inference meets them; 0 = the truth. One value: the fine
    # stages share one anchor (and one fine context). One value per fine stage: each fine stage draws its own
    # anchor, so stage 1 can learn the error of stage 0's selection (a few cm with 1,000 coarse ghost points in
    # a benchmark workspace) and the last stage the millimetre error of stage 1's.
    anchor_noise: float | CommaList[tuple[float, ...]] = 0.0
    # inference only (not in the paper): after the last stage, run the fine stages again this many times,
    # each pass anchored at the previous pass's final position, so the fine ghost points and the query (which
    # predicts the rotation) sit at the refined point, as in training, where they sit at the true position
    refine_passes: int = 0
    # rotation head (not in the paper, which regresses a quaternion): 0 = regress a quaternion; n > 0 = classify
    # each extrinsic x-y-z Euler angle into n circular bins (act3d.model.rotation_bins: one mode where a folded
    # grasp yaw jumps from +45 to -45 degrees, instead of the regression's blend of the two); the rotation loss
    # is then the soft cross-entropy summed over the 3 angles, weighted by rotation_loss_weight
    rotation_bins: int = 0
    # --- workspace (set from the data: act3d.data bounds) ---
    workspace_lower: CommaList[tuple[float, float, float]] = (-0.5, -0.5, 0.0)
    workspace_upper: CommaList[tuple[float, float, float]] = (0.5, 0.5, 1.0)
    # visual tokens lift only pixels inside the workspace grown by this margin (metres); None keeps every
    # pixel (the public code). Far background under a token drags its mean position off small objects.
    scene_crop_margin: float | None = 0.0
    # add a learned embedding of each visual token's mean pixel colour (RGB of the pixels it lifts) to its
    # features: a direct colour cue for small objects when the backbone is not aligned with language
    token_colour: bool = False
    # layer-normalise each visual token's FPN features (per token, over channels) before the colour embedding
    # and the language conditioning add to them (not in the paper): the raw FPN output is about 70x the colour
    # embedding's norm (benchmarks/bench_colour_share.py: 225 vs 3.2 per coarse token in the 71% checkpoint),
    # and each post-norm attention layer adds its update to that sum, so the cues that decide which object is
    # meant are a percent of a token
    token_norm: bool = False
    # --- losses ---
    # metres: soft target softmax(-distance / temperature); one value for every stage, or one per stage
    # (a smaller last-stage value asks for a sharper peak where millimetres matter)
    target_temperature: float | CommaList[tuple[float, ...]] = 0.01
    position_loss_weight: float = 1.0
    rotation_loss_weight: float = 10.0
    gripper_loss_weight: float = 1.0
    collision_loss_weight: float = 1.0
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes (e.g. data set, cameras)

    def __post_init__(self) -> None:
        self.ball_diameters = tuple(float(d) for d in self.ball_diameters)
        if isinstance(self.target_temperature, list | tuple):
            self.target_temperature = tuple(float(t) for t in self.target_temperature)
        if isinstance(self.anchor_noise, list | tuple):  # one value in a list is the shared anchor's
            noise = tuple(float(r) for r in self.anchor_noise)
            self.anchor_noise = noise[0] if len(noise) == 1 else noise
        self.workspace_lower = tuple(float(v) for v in self.workspace_lower)
        self.workspace_upper = tuple(float(v) for v in self.workspace_upper)
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first invalid field."""
        choices = {
            "backbone": BACKBONES,
            "language": LANGUAGE_ENCODERS,
            "position_encoding": POSITION_ENCODINGS,
            "fine_context": FINE_CONTEXTS,
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name}={getattr(self, name)!r}: must be one of {allowed}")
        C = self.embedding_dim
        if C <= 0 or C % 6 != 0:
            raise ConfigError(f"embedding_dim={C}: must be a positive multiple of 6 (3D rotary encoding)")
        if self.num_heads <= 0 or C % self.num_heads != 0:
            raise ConfigError(f"num_heads={self.num_heads}: must divide embedding_dim={C}")
        for name in ("num_attention_layers", "num_language_layers"):
            if getattr(self, name) < (1 if name == "num_attention_layers" else 0):
                raise ConfigError(f"{name}={getattr(self, name)}: too small")
        if not 1 <= self.num_stages <= 4:
            raise ConfigError(f"num_stages={self.num_stages}: must be 1 to 4")
        if len(self.ball_diameters) != self.num_stages - 1:
            raise ConfigError(
                f"ball_diameters={self.ball_diameters}: needs {self.num_stages - 1} values "
                f"(one per stage after the first) for num_stages={self.num_stages}"
            )
        if any(d <= 0 for d in self.ball_diameters):
            raise ConfigError(f"ball_diameters={self.ball_diameters}: must be positive")
        for name in ("num_ghost_points_train", "num_ghost_points_eval"):
            self.checked_num_ghost_points(getattr(self, name), name=name)
        self.checked_refine_passes(self.refine_passes)
        self._check_anchor_noise()
        if self.num_fine_tokens is not None and self.num_fine_tokens < 1:
            raise ConfigError(f"num_fine_tokens={self.num_fine_tokens}: must be >= 1 or None")
        if len(self.workspace_lower) != 3 or len(self.workspace_upper) != 3:
            raise ConfigError("workspace_lower / workspace_upper: need 3 values each")
        if any(lo >= hi for lo, hi in zip(self.workspace_lower, self.workspace_upper, strict=True)):
            raise ConfigError(
                f"workspace_lower={self.workspace_lower} must be below workspace_upper={self.workspace_upper}"
            )
        if self.scene_crop_margin is not None and not self.scene_crop_margin >= 0:
            raise ConfigError(f"scene_crop_margin={self.scene_crop_margin}: must be >= 0 metres or None")
        temperatures = self.stage_temperatures()
        if len(temperatures) != self.num_stages or any(t <= 0 for t in temperatures):
            raise ConfigError(f"target_temperature={self.target_temperature}: needs one positive value, or "
                              f"{self.num_stages} (one per stage) for num_stages={self.num_stages}")
        if self.position_scale <= 0 or self.rope_base <= 1:
            raise ConfigError("position_scale must be > 0 and rope_base > 1")
        if isinstance(self.rotation_bins, bool) or not isinstance(self.rotation_bins, int) \
                or not (self.rotation_bins == 0 or 8 <= self.rotation_bins <= 720):
            raise ConfigError(f"rotation_bins={self.rotation_bins!r}: must be 0 (regress a quaternion) or 8 to 720 "
                              "bins per Euler angle")

    def checked_refine_passes(self, passes: int | None) -> int:
        """``passes`` (None: this config's ``refine_passes``) after checking it, else :class:`ConfigError`."""
        passes = self.refine_passes if passes is None else passes
        if passes < 0 or (passes > 0 and self.num_stages < 2):
            raise ConfigError(f"refine_passes={passes}: must be >= 0, and 0 with a single stage "
                              f"(num_stages={self.num_stages}: there is no fine stage to run again)")
        return passes

    def checked_num_ghost_points(self, count: int | None, training: bool = False,
                                 name: str = "num_ghost_points") -> int:
        """``count`` ghost points over all stages (None: this config's evaluation count, or with ``training``
        its training count) after checking there is at least one per stage, else :class:`ConfigError` naming
        ``name`` (the argument or flag the count came from)."""
        if count is None:
            return self.num_ghost_points_train if training else self.num_ghost_points_eval
        if count < self.num_stages:
            raise ConfigError(f"{name}={count}: must be >= {self.num_stages} (at least one per stage, "
                              f"num_stages={self.num_stages})")
        return count

    def _check_anchor_noise(self) -> None:
        noise = self.anchor_noise
        if isinstance(noise, tuple):
            if len(noise) != self.num_stages - 1:
                raise ConfigError(f"anchor_noise={noise}: needs one value, or {self.num_stages - 1} (one per stage "
                                  f"after the first) for num_stages={self.num_stages}")
            pairs = zip(noise, [d / 2 for d in self.ball_diameters], strict=True)
        else:
            pairs = [(noise, min(self.ball_diameters, default=0.0) / 2)]
        for r, radius in pairs:
            if r < 0 or (r > 0 and r >= radius):
                raise ConfigError(f"anchor_noise={self.anchor_noise}: must be >= 0 and below its fine ball's radius "
                                  f"({radius:g} m; for one shared value the smallest ball's), so the true position "
                                  "stays inside the ball")

    def per_stage_anchors(self) -> bool:
        """True when each fine stage draws its own training anchor (``anchor_noise`` has one value per stage)."""
        return isinstance(self.anchor_noise, tuple)

    def stage_anchor_noise(self, stage: int) -> float:
        """Training anchor-noise radius (metres) of fine stage ``stage`` (1 .. num_stages - 1)."""
        noise = self.anchor_noise
        return float(noise[stage - 1]) if isinstance(noise, tuple) else float(noise)

    def stage_temperatures(self) -> tuple[float, ...]:
        """The soft-target temperature of each stage (metres)."""
        t = self.target_temperature
        values = tuple(float(v) for v in t) if isinstance(t, list | tuple) else (float(t),)
        return values * self.num_stages if len(values) == 1 else values

    # --- serialisation: to_dict / from_dict / save from TypedConfig ---
    @classmethod
    def load(cls, path: str | Path) -> Act3DConfig:
        try:
            data = json.loads(Path(path).read_text())
        except json.JSONDecodeError as err:
            raise ConfigError(f"{path}: not valid JSON ({err})") from err
        return cls.from_dict(data)

    def differences(self, other: Act3DConfig) -> list[str]:
        """Names of fields that differ from ``other`` (``extra`` is ignored)."""
        a, b = self.to_dict(), other.to_dict()
        return [k for k in a if k != "extra" and a[k] != b[k]]

