"""The Act3D network: a 3D feature field transformer that detects the next end-effector position
among coarse-to-fine ghost points and regresses rotation, gripper state and the collision flag.

Pipeline (Act3D paper, section 3): frozen 2D backbone + FPN -> coarse (stride 8) and fine (stride 2)
visual tokens lifted to 3D -> tokens cross-attend to language -> for each stage, ghost points and a
persistent query cross-attend to the scene (coarse tokens at stage 0, the fine tokens nearest the
anchor later) with relative 3D attention -> ghost point scores = dot product with the query ->
position = best ghost point of the last stage; MLP on the query -> quaternion, gripper, collision.
"""

from __future__ import annotations

import tempfile
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from torch.profiler import record_function

from act3d.atomic import replace_directory, usual_modes
from act3d.errors import InputError

from .attention import Context, CrossAttentionStack
from .backbones import build_backbone, build_open_clip_rn50
from .config import Act3DConfig, ConfigError
from .fpn import COARSE_STRIDE, FINE_STRIDE, CoarseFineFPN, FineFeatures
from .ghost_points import Generators, clamp_to_box, sample_in_ball, sample_in_box
from .language import build_text_encoder
from .lifting import crop_to_box, lift_tokens
from .rope3d import Rotary3D
from .rotation_bins import logits_to_quat

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"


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
    offset (B, 3) metres or None; stages: per-stage ghost points and scores, in the order run (with
    ``refine_passes`` at inference, each pass appends its num_stages - 1 fine stages); rotation_logits
    (B, 3, rotation_bins) Euler-angle logits with ``rotation_bins`` (``quat`` is their decoding), else None."""

    position: torch.Tensor
    quat: torch.Tensor
    gripper_open_logit: torch.Tensor
    ignore_collisions_logit: torch.Tensor
    offset: torch.Tensor | None
    stages: list[StageOutput] = field(default_factory=list)
    rotation_logits: torch.Tensor | None = None


def _mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.ReLU(), nn.Linear(d_hidden, d_out))


def _per_sample_tokens(maps: torch.Tensor, B: int) -> torch.Tensor:
    """(B * n_cam, D, h, w) per-camera maps -> (B, n_cam * h * w, D) tokens, cameras in order."""
    return maps.flatten(2).transpose(1, 2).reshape(B, -1, maps.shape[1])


def _valid_first(tokens: torch.Tensor, positions: torch.Tensor, valid: torch.Tensor):
    """Each sample's tokens reordered valid-first and cut to the batch's largest valid count.

    tokens (B, N, C), positions (B, N, 3), valid (B, N) bool -> the same with N' <= N. Masked tokens
    never change a valid token's result (as keys they are masked; as queries their outputs are never
    read), so this only saves work: at 128x128 with the workspace crop about 40% of the coarse tokens
    see no workspace pixel.
    """
    keep = max(1, int(valid.sum(dim=1).max()))
    order = torch.argsort((~valid).to(torch.uint8), dim=1, stable=True)[:, :keep]

    def take(x: torch.Tensor) -> torch.Tensor:
        return torch.gather(x, 1, order[..., None].expand(-1, -1, x.shape[-1]))

    return take(tokens), take(positions), torch.gather(valid, 1, order)


class Act3D(nn.Module):
    def __init__(self, config: Act3DConfig):
        super().__init__()
        config.validate()
        self.config = config
        C = config.embedding_dim
        uses_clip = "clip_rn50" == config.backbone or "clip" == config.language
        clip_model = build_open_clip_rn50(config.backbone_pretrained, config.backbone_weights) if uses_clip else None
        self.backbone = build_backbone(config.backbone, config.backbone_pretrained, clip_model)
        self.text_encoder = build_text_encoder(config.language, config.backbone_pretrained, clip_model)
        self.fpn = CoarseFineFPN(self.backbone.channels, C)
        self.relative = config.position_encoding == "relative"
        self.rotary = Rotary3D(C, config.rope_base, config.position_scale)
        if not self.relative:
            self.absolute_position = _mlp(3, C, C)
        if self.text_encoder is not None:
            self.language_proj = nn.Linear(self.text_encoder.dim, C)
            self.language_attention = CrossAttentionStack(C, config.num_heads, config.num_language_layers)
        # token_colour: each visual token also gets an embedding of its lifted pixels' mean RGB (per sub-cell)
        self.colour_embed = _mlp(3 * config.token_colour_cells**2, C, C) if config.token_colour else None
        self.token_norm = nn.LayerNorm(C) if config.token_norm else nn.Identity()
        self.proprio_embed = _mlp(5, C, C)  # quaternion (4) + gripper open (1); position via encoding
        self.ghost_embed = nn.Parameter(torch.randn(1, 1, C) * 0.02)
        self.query_embed = nn.Parameter(torch.randn(1, 1, C) * 0.02)
        n_modules = 1 if config.weight_tying else config.num_stages
        L = config.num_attention_layers
        self.ghost_attention = nn.ModuleList(CrossAttentionStack(C, config.num_heads, L) for _ in range(n_modules))
        self.query_attention = nn.ModuleList(CrossAttentionStack(C, config.num_heads, L) for _ in range(n_modules))
        # rotation (a quaternion, or 3 x rotation_bins Euler-angle logits), gripper open, ignore collisions
        self.rotation_size = 3 * config.rotation_bins if config.rotation_bins else 4
        self.action_head = _mlp(C, C, self.rotation_size + 1 + 1)
        if config.regress_offset:
            self.offset_head = _mlp(C, C, 3)
        self.register_buffer("workspace_lower", torch.tensor(config.workspace_lower), persistent=False)
        self.register_buffer("workspace_upper", torch.tensor(config.workspace_upper), persistent=False)

    # ------------------------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.query_embed.device

    def encode_instructions(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor] | tuple[None, None]:
        """Frozen, cached text features: list of B strings -> tokens (B, L, D), mask (B, L)."""
        if self.text_encoder is None:
            return None, None
        tokens, mask = self.text_encoder.encode(instructions)
        return tokens.to(self.device), mask.to(self.device)

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def num_trainable_parameters(self) -> int:
        return sum(p.numel() for p in self.trainable_parameters())

    # ------------------------------------------------------------------------------------------
    def _encode_position(self, features: torch.Tensor, positions: torch.Tensor):
        """Relative mode: rotary (cos, sin) of positions; absolute mode: add an embedding to features."""
        if self.relative:
            return features, self.rotary.angles(positions)
        return features + self.absolute_position(positions), None

    def _condition_on_language(self, tokens: torch.Tensor, language: Context | None) -> torch.Tensor:
        if language is None:
            return tokens
        return self.language_attention(tokens, None, language)

    def _context(self, tokens, positions, mask, proprio, language: Context | None) -> Context:
        """Scene context: visual tokens + the proprioception token (positioned) + language (free)."""
        feats = torch.cat([tokens, proprio[0]], dim=1)
        pos = torch.cat([positions, proprio[1]], dim=1)
        mask = torch.cat([mask, torch.ones_like(mask[:, :1])], dim=1)
        feats, rotation = self._encode_position(feats, pos)
        if language is None:
            return Context(feats, rotation, mask)
        return Context(feats, rotation, mask, language.features, language.mask)

    def _nearest_fine_tokens(self, fine: FineFeatures, fine_pos, fine_valid, fine_rgb, anchor, n_cam, K, language):
        """The K fine tokens nearest ``anchor`` (B, 3): features (B, K, C), positions (B, K, 3), mask.
        fine_rgb (B, N, 3 * token_colour_cells^2) token colours, or None without ``token_colour``."""
        B = anchor.shape[0]
        dist = (fine_pos - anchor[:, None]).norm(dim=-1).masked_fill(~fine_valid, float("inf"))
        K = min(K, dist.shape[1])
        idx = dist.topk(K, dim=1, largest=False).indices  # (B, K) over n_cam * Hf * Wf
        hw = fine.shape[2] * fine.shape[3]
        image = torch.arange(B, device=idx.device)[:, None] * n_cam + idx // hw
        feats = self.token_norm(fine.gather(image, idx % hw))
        positions = torch.gather(fine_pos, 1, idx[..., None].expand(-1, -1, 3))
        mask = torch.gather(fine_valid, 1, idx)
        if fine_rgb is not None:
            colours = torch.gather(fine_rgb, 1, idx[..., None].expand(-1, -1, fine_rgb.shape[-1]))
            feats = feats + self.colour_embed(colours)
        return self._condition_on_language(feats, language), positions, mask

    def backbone_maps(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        """The backbone's maps of ``rgb`` (B, n_cam, 3, H, W) in [0, 1]: 5 maps (B * n_cam, C_i, H/s_i, W/s_i),
        what :meth:`forward` takes as ``backbone_features``."""
        images = rgb.flatten(0, 1).contiguous(memory_format=torch.channels_last)
        frozen = not any(p.requires_grad for p in self.backbone.parameters())
        with record_function("backbone"), torch.no_grad() if frozen else nullcontext():
            return self.backbone(images)

    def forward(
        self,
        inputs: Act3DInputs,
        target_position: torch.Tensor | None = None,
        num_ghost_points: int | None = None,
        generator: Generators = None,
        backbone_features: list[torch.Tensor] | None = None,
        refine_passes: int | None = None,
    ) -> Act3DOutput:
        """Predict the next keypose.

        target_position (B, 3): the true position; in training mode with ``anchor_to_ground_truth`` the
        fine stages are centred on it. num_ghost_points: total over stages (default: the config's
        training or evaluation count, by ``self.training``); a refinement pass's stages get as many per stage.
        generator: seeds ghost point sampling (one for the batch, or one per element:
        :mod:`act3d.model.ghost_points`).
        backbone_features: the frozen backbone's maps for ``inputs.rgb`` flattened to (B * n_cam, ...),
        precomputed (feature cache): the backbone is skipped. refine_passes: inference refinement passes
        (default: the config's ``refine_passes``; none run in training mode).
        """
        cfg = self.config
        inputs.validate(needs_language=self.text_encoder is not None)
        passes = cfg.checked_refine_passes(refine_passes)
        if target_position is not None and tuple(target_position.shape) != (inputs.rgb.shape[0], 3):
            raise InputError(f"target_position: expected shape ({inputs.rgb.shape[0]}, 3), "
                             f"got {tuple(target_position.shape)}")
        B, n_cam, _, H, W = inputs.rgb.shape
        per_stage = cfg.checked_num_ghost_points(num_ghost_points, self.training) // cfg.num_stages
        lower, upper = self.workspace_lower, self.workspace_upper

        # --- visual tokens lifted to 3D ---
        feature_maps = self.backbone_maps(inputs.rgb) if backbone_features is None else list(backbone_features)
        with record_function("fpn"):
            coarse_map, fine = self.fpn(feature_maps)
        with record_function("lifting"):
            xyz, valid = inputs.xyz.flatten(0, 1).float(), inputs.valid.flatten(0, 1)
            if cfg.scene_crop_margin is not None:
                valid = crop_to_box(xyz, valid, lower, upper, cfg.scene_crop_margin)
            rgb = inputs.rgb.flatten(0, 1).float() if self.colour_embed is not None else None
            cells = cfg.token_colour_cells
            coarse_pos, coarse_valid, coarse_rgb = lift_tokens(xyz, valid, COARSE_STRIDE, rgb, cells)
            fine_pos, fine_valid, fine_rgb = lift_tokens(xyz, valid, FINE_STRIDE, rgb, cells)
        C = cfg.embedding_dim
        coarse_tokens = self.token_norm(_per_sample_tokens(coarse_map, B))
        coarse_pos = _per_sample_tokens(coarse_pos, B)
        coarse_valid = coarse_valid.reshape(B, -1)
        fine_pos = _per_sample_tokens(fine_pos, B)
        fine_valid = fine_valid.reshape(B, -1)
        if self.colour_embed is not None:
            coarse_tokens = coarse_tokens + self.colour_embed(_per_sample_tokens(coarse_rgb, B))
            fine_rgb = _per_sample_tokens(fine_rgb, B)
        num_fine = cfg.num_fine_tokens or coarse_tokens.shape[1]  # default: as many as coarse tokens
        coarse_tokens, coarse_pos, coarse_valid = _valid_first(coarse_tokens, coarse_pos, coarse_valid)

        language = None
        if self.text_encoder is not None:
            lang = self.language_proj(inputs.instruction_tokens.float())
            language = Context(lang, None, inputs.instruction_mask)
        with record_function("language"):
            coarse_tokens = self._condition_on_language(coarse_tokens, language)
        quat = inputs.ee_quat * torch.where(inputs.ee_quat[:, 3:] < 0, -1.0, 1.0)  # canonical sign
        proprio_feat = self.proprio_embed(torch.cat([quat, inputs.gripper_open[:, None].float()], -1))
        proprio = (proprio_feat[:, None], inputs.ee_position[:, None].float())
        coarse_context = self._context(coarse_tokens, coarse_pos, coarse_valid, proprio, language)

        # --- coarse-to-fine ghost points ---
        use_truth = self.training and cfg.anchor_to_ground_truth and target_position is not None
        # The stages in order, as (stage, pass): the coarse-to-fine stages (pass None), each fine stage anchored
        # at the previous selection (in training: every fine stage at the truth, or with ``anchor_noise`` at one
        # point near it, or at one point per stage); then, at inference (eval mode), each refinement pass runs
        # the fine stages again, all anchored at the previous final position, with the query restarted from its
        # stage-0 state: what training does with the prediction in the truth's place.
        passes = 0 if self.training else passes
        plan = [(s, None) for s in range(cfg.num_stages)] + [
            (s, p) for p in range(passes) for s in range(1, cfg.num_stages)]
        query = self.query_embed.expand(B, 1, C)
        stages: list[StageOutput] = []
        anchor = query_after_coarse = None
        fine_cache = None  # (anchor, context): fine stages with the same anchor share one context
        for s, refine_pass in plan:
            with record_function(f"stage{s}" if refine_pass is None else f"refine{refine_pass}_stage{s}"):
                if s == 0:
                    ghost = sample_in_box(B, per_stage, lower, upper, generator)
                    context = coarse_context
                    query_pos = None
                else:
                    if refine_pass is not None and s == 1:
                        anchor, query = clamp_to_box(stages[-1].selected, lower, upper), query_after_coarse
                    elif refine_pass is None and not use_truth:
                        anchor = clamp_to_box(stages[-1].selected, lower, upper)
                    elif refine_pass is None and (anchor is None or cfg.per_stage_anchors()):
                        # training: one anchor for every fine stage, or one per stage
                        anchor = clamp_to_box(target_position.float(), lower, upper)
                        if (noise := cfg.stage_anchor_noise(s)) > 0:
                            anchor = clamp_to_box(
                                sample_in_ball(anchor, 1, 2 * noise, generator)[:, 0], lower, upper)
                    ghost = sample_in_ball(anchor, per_stage, cfg.ball_diameters[s - 1], generator)
                    if cfg.fine_context == "global_coarse":
                        context = coarse_context
                    elif fine_cache is not None and fine_cache[0] is anchor:
                        context = fine_cache[1]
                    else:
                        tokens, pos, mask = self._nearest_fine_tokens(
                            fine, fine_pos, fine_valid, fine_rgb, anchor, n_cam, num_fine, language
                        )
                        context = self._context(tokens, pos, mask, proprio, language)
                        fine_cache = (anchor, context)
                    query_pos = anchor[:, None]
                if cfg.ghost_at_gripper:
                    ghost = torch.cat([ghost, inputs.ee_position[:, None].to(ghost.dtype)], dim=1)
                module = 0 if cfg.weight_tying else s
                ghost_feat, ghost_rot = self._encode_position(self.ghost_embed.expand(B, ghost.shape[1], C), ghost)
                ghost_feat = self.ghost_attention[module](ghost_feat, ghost_rot, context)
                if query_pos is None:
                    query_in, query_rot = query, None
                else:
                    query_in, query_rot = self._encode_position(query, query_pos)
                query = self.query_attention[module](query_in, query_rot, context)
                if s == 0:
                    query_after_coarse = query
                scores = (ghost_feat @ query.transpose(1, 2))[..., 0]  # (B, N)
                best = scores.argmax(dim=1)
                selected = ghost[torch.arange(B, device=ghost.device), best]
                stages.append(StageOutput(ghost, scores, selected, anchor))
                last_ghost_feat = ghost_feat[torch.arange(B, device=ghost.device), best]

        head = self.action_head(query[:, 0])
        rotation_logits = None
        if cfg.rotation_bins:
            rotation_logits = head[:, :self.rotation_size].unflatten(-1, (3, cfg.rotation_bins))
            quat_pred = logits_to_quat(rotation_logits)
        else:
            quat_pred = torch.nn.functional.normalize(head[:, :4], dim=-1)
        grip, collide = head[:, self.rotation_size], head[:, self.rotation_size + 1]
        position = stages[-1].selected
        offset = None
        if cfg.regress_offset:
            offset = 0.01 * self.offset_head(last_ghost_feat)
            position = position + offset
        return Act3DOutput(position, quat_pred, grip, collide, offset, stages, rotation_logits)

    # ------------------------------------------------------------------------------------------
    def _saved_state(self) -> dict[str, torch.Tensor]:
        """Trainable weights and buffers; frozen encoders are rebuilt from their source instead."""
        frozen = ("backbone.", "text_encoder.") if self.config.backbone != "none" else ("text_encoder.",)
        return {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items() if not k.startswith(frozen)}

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``config.json`` + ``model.safetensors`` into ``directory`` atomically (temp + rename)."""
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
        self.config.save(tmp / CONFIG_NAME)
        save_file(self._saved_state(), str(tmp / WEIGHTS_NAME), metadata={"format": "pt"})
        usual_modes(tmp)
        replace_directory(tmp, directory)
        return directory

    @classmethod
    def from_pretrained(
        cls, directory: str | Path, config: Act3DConfig | None = None, map_location: str = "cpu"
    ) -> Act3D:
        """Load a model saved by :meth:`save_pretrained`. With ``config``, the saved config must match
        it (except ``extra``); a mismatch raises :class:`ConfigError` naming the fields."""
        from safetensors.torch import load_file

        directory = Path(directory)
        for name in (CONFIG_NAME, WEIGHTS_NAME):
            if not (directory / name).is_file():
                raise FileNotFoundError(f"{directory / name}: missing (not an Act3D checkpoint directory?)")
        saved = Act3DConfig.load(directory / CONFIG_NAME)
        if config is not None:
            diff = config.differences(saved)
            if diff:
                details = ", ".join(f"{k}: checkpoint {getattr(saved, k)!r} vs given {getattr(config, k)!r}"
                                    for k in diff)
                raise ConfigError(f"checkpoint {directory} was saved with a different config: {details}")
        model = cls(saved)
        state = load_file(str(directory / WEIGHTS_NAME), device=map_location)
        expected = model._saved_state()
        missing = sorted(set(expected) - set(state))
        unexpected = sorted(set(state) - set(expected))
        if missing or unexpected:
            raise ConfigError(f"{directory / WEIGHTS_NAME}: weights do not match the config "
                              f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
        for k, v in state.items():
            if v.shape != expected[k].shape:
                raise ConfigError(f"{directory / WEIGHTS_NAME}: {k} has shape {tuple(v.shape)}, "
                                  f"config expects {tuple(expected[k].shape)}")
        model.load_state_dict(state, strict=False)
        return model.to(map_location)


