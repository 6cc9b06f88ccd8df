"""The Act3D network: a 3D feature field transformer that detects the next end-effector position
among coarse-to-fine ghost points and regresses rotation, gripper state and the collision flag.

Pipeline (Act3D paper, section 3): frozen 2D backbone + FPN -> coarse (stride 8) and fine (stride 2)
visual tokens lifted to 3D -> tokens cross-attend to language -> for each stage, ghost points and a
persistent query cross-attend to the scene (coarse tokens at stage 0, the fine tokens nearest the
anchor later) with relative 3D attention -> ghost point scores = dot product with the query ->
position = best ghost point of the last stage; MLP on the query -> quaternion, gripper, collision.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.profiler import record_function

from act3d.errors import InputError

from . import pretrained
from .attention import Context, CrossAttentionStack
from .backbones import build_backbone, build_open_clip_rn50
from .config import Act3DConfig
from .fpn import COARSE_STRIDE, FINE_STRIDE, CoarseFineFPN, FineFeatures
from .ghost_points import Generators, clamp_to_box, sample_in_ball, sample_in_box
from .inputs import Act3DInputs, Act3DOutput, StageOutput
from .language import build_text_encoder
from .lifting import crop_to_box, lift_tokens
from .rope3d import Rotary3D
from .rotation_bins import logits_to_quat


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


@dataclass
class SceneTokens:
    """One batch's encoded scene, shared by every stage: the coarse context (visual tokens conditioned on
    language, the proprioception token, language), the fine feature maps with their lifted positions
    (B, N_fine, 3), validity (B, N_fine) and colours (B, N_fine, 3) or None, the language context or None,
    the proprioception token (features (B, 1, C), position (B, 1, 3)), the camera count and how many fine
    tokens a fine stage attends to."""

    coarse: Context
    fine: FineFeatures
    fine_pos: torch.Tensor
    fine_valid: torch.Tensor
    fine_rgb: torch.Tensor | None
    language: Context | None
    proprio: tuple[torch.Tensor, torch.Tensor]
    n_cam: int
    num_fine: int


class Act3D(nn.Module):
    """The network of the module docstring, built from an :class:`Act3DConfig`."""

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
        # token_colour: each visual token also gets an embedding of its lifted pixels' mean RGB
        self.colour_embed = _mlp(3, C, C) if config.token_colour else None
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
        self.register_buffer("workspace_lower", torch.tensor(config.workspace_lower), persistent=False)
        self.register_buffer("workspace_upper", torch.tensor(config.workspace_upper), persistent=False)

    # -- small accessors --------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.query_embed.device

    @property
    def needs_language(self) -> bool:
        """True when the inputs must carry instruction tokens (the model has a language encoder)."""
        return self.text_encoder is not None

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

    def backbone_maps(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        """The backbone's maps of ``rgb`` (B, n_cam, 3, H, W) in [0, 1]: 5 maps (B * n_cam, C_i, H/s_i, W/s_i),
        what :meth:`forward` takes as ``backbone_features``."""
        images = rgb.flatten(0, 1).contiguous(memory_format=torch.channels_last)
        frozen = not any(p.requires_grad for p in self.backbone.parameters())
        with record_function("backbone"), torch.no_grad() if frozen else nullcontext():
            return self.backbone(images)

    # -- the forward pass -------------------------------------------------------------------------
    def forward(
        self,
        inputs: Act3DInputs,
        target_position: torch.Tensor | None = None,
        num_ghost_points: int | None = None,
        generator: Generators = None,
        backbone_features: list[torch.Tensor] | None = None,
        refine_passes: int | None = None,
    ) -> Act3DOutput:
        """Predict the next keypose of each observation in ``inputs`` (not checked here: see
        :mod:`act3d.model.inputs`).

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
        B = inputs.rgb.shape[0]
        passes = cfg.checked_refine_passes(refine_passes)
        passes = 0 if self.training else passes  # refinement passes are inference only
        if target_position is not None and tuple(target_position.shape) != (B, 3):
            raise InputError(f"target_position: expected shape ({B}, 3), got {tuple(target_position.shape)}")
        per_stage = cfg.checked_num_ghost_points(num_ghost_points, self.training) // cfg.num_stages
        scene = self._encode_scene(inputs, backbone_features)
        use_truth = self.training and cfg.anchor_to_ground_truth and target_position is not None

        # The stages in order, as (stage, pass): the coarse-to-fine stages (pass None), then at inference each
        # refinement pass runs the fine stages again, anchored at the previous final position, with the query
        # restarted from its stage-0 state: what training does with the prediction in the truth's place.
        plan = [(s, None) for s in range(cfg.num_stages)] + [
            (s, p) for p in range(passes) for s in range(1, cfg.num_stages)]
        query = self.query_embed.expand(B, 1, cfg.embedding_dim)
        stages: list[StageOutput] = []
        anchor = query_after_coarse = None
        fine_context = None  # (anchor, context): fine stages with the same anchor share one context
        for s, refine_pass in plan:
            with record_function(f"stage{s}" if refine_pass is None else f"refine{refine_pass}_stage{s}"):
                if s == 0:
                    ghost = sample_in_box(B, per_stage, self.workspace_lower, self.workspace_upper, generator)
                    context, query_pos = scene.coarse, None
                else:
                    if refine_pass is not None and s == 1:
                        query = query_after_coarse
                    anchor = self._fine_anchor(s, refine_pass, anchor, stages[-1].selected, target_position,
                                               generator, use_truth)
                    ghost = sample_in_ball(anchor, per_stage, cfg.ball_diameters[s - 1], generator)
                    fine_context = self._fine_context(scene, anchor, fine_context)
                    context, query_pos = fine_context[1], anchor[:, None]
                query, scores = self._score_ghost_points(s, ghost, query, query_pos, context)
                if s == 0:
                    query_after_coarse = query
                selected = ghost[torch.arange(B, device=ghost.device), scores.argmax(dim=1)]
                stages.append(StageOutput(ghost, scores, selected, anchor))
        return self._decode(query, stages)

    def _encode_scene(self, inputs: Act3DInputs, backbone_features: list[torch.Tensor] | None) -> SceneTokens:
        """Visual tokens lifted to 3D (coarse and fine), conditioned on language, and the proprioception token."""
        cfg = self.config
        B, n_cam = inputs.rgb.shape[:2]
        feature_maps = self.backbone_maps(inputs.rgb) if backbone_features is None else list(backbone_features)
        with record_function("fpn"):
            coarse_map, fine = self.fpn(feature_maps)
        with record_function("lifting"):
            xyz, valid = inputs.xyz.flatten(0, 1).float(), inputs.valid.flatten(0, 1)
            if cfg.scene_crop_margin is not None:
                valid = crop_to_box(xyz, valid, self.workspace_lower, self.workspace_upper, cfg.scene_crop_margin)
            rgb = inputs.rgb.flatten(0, 1).float() if self.colour_embed is not None else None
            coarse_pos, coarse_valid, coarse_rgb = lift_tokens(xyz, valid, COARSE_STRIDE, rgb)
            fine_pos, fine_valid, fine_rgb = lift_tokens(xyz, valid, FINE_STRIDE, rgb)
        coarse_tokens = self.token_norm(_per_sample_tokens(coarse_map, B))
        coarse_pos = _per_sample_tokens(coarse_pos, B)
        coarse_valid = coarse_valid.reshape(B, -1)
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
        coarse = self._context(coarse_tokens, coarse_pos, coarse_valid, proprio, language)
        return SceneTokens(coarse, fine, _per_sample_tokens(fine_pos, B), fine_valid.reshape(B, -1), fine_rgb,
                           language, proprio, n_cam, num_fine)

    def _fine_anchor(self, s: int, refine_pass: int | None, previous: torch.Tensor | None, selected: torch.Tensor,
                     target: torch.Tensor | None, generator: Generators, use_truth: bool) -> torch.Tensor:
        """The centre (B, 3) of fine stage ``s``'s ball. At inference: the previous stage's selection (a
        refinement pass: the previous pass's final position, kept for its later stages). In training with
        ground-truth anchors: the truth, or with ``anchor_noise`` a point near it, drawn once for every fine
        stage or once per stage."""
        cfg, lower, upper = self.config, self.workspace_lower, self.workspace_upper
        if refine_pass is not None:
            return clamp_to_box(selected, lower, upper) if s == 1 else previous
        if not use_truth:
            return clamp_to_box(selected, lower, upper)
        if previous is not None and not cfg.per_stage_anchors():
            return previous
        anchor = clamp_to_box(target.float(), lower, upper)
        if (noise := cfg.stage_anchor_noise(s)) > 0:
            anchor = clamp_to_box(sample_in_ball(anchor, 1, 2 * noise, generator)[:, 0], lower, upper)
        return anchor

    def _fine_context(self, scene: SceneTokens, anchor: torch.Tensor, last: tuple | None) -> tuple:
        """(anchor, context) of a fine stage: the ``num_fine`` fine tokens nearest ``anchor`` (or every coarse
        token with ``fine_context="global_coarse"``); ``last``'s context again when its anchor is this one."""
        if self.config.fine_context == "global_coarse":
            return anchor, scene.coarse
        if last is not None and last[0] is anchor:
            return last
        tokens, pos, mask = self._nearest_fine_tokens(scene, anchor)
        return anchor, self._context(tokens, pos, mask, scene.proprio, scene.language)

    def _score_ghost_points(self, s: int, ghost: torch.Tensor, query: torch.Tensor, query_pos: torch.Tensor | None,
                            context: Context) -> tuple[torch.Tensor, torch.Tensor]:
        """Ghost points (B, N, 3) and the query (B, 1, C) attend to ``context`` with stage ``s``'s modules (one
        module for every stage with weight tying): -> the new query (B, 1, C) and the ghost scores (B, N)."""
        B, N, C = ghost.shape[0], ghost.shape[1], self.config.embedding_dim
        module = 0 if self.config.weight_tying else s
        ghost_feat, ghost_rot = self._encode_position(self.ghost_embed.expand(B, N, C), ghost)
        ghost_feat = self.ghost_attention[module](ghost_feat, ghost_rot, context)
        query_in, query_rot = (query, None) if query_pos is None else self._encode_position(query, query_pos)
        query = self.query_attention[module](query_in, query_rot, context)
        return query, (ghost_feat @ query.transpose(1, 2))[..., 0]

    def _decode(self, query: torch.Tensor, stages: list[StageOutput]) -> Act3DOutput:
        """The final query (B, 1, C) -> rotation, gripper and collision logits; position = the last selection."""
        cfg = self.config
        head = self.action_head(query[:, 0])
        rotation_logits = None
        if cfg.rotation_bins:
            rotation_logits = head[:, :self.rotation_size].unflatten(-1, (3, cfg.rotation_bins))
            quat = logits_to_quat(rotation_logits)
        else:
            quat = torch.nn.functional.normalize(head[:, :4], dim=-1)
        grip, collide = head[:, self.rotation_size], head[:, self.rotation_size + 1]
        return Act3DOutput(stages[-1].selected, quat, grip, collide, stages, rotation_logits)

    # -- building blocks --------------------------------------------------------------------------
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

    def _nearest_fine_tokens(self, scene: SceneTokens, anchor: torch.Tensor):
        """The ``scene.num_fine`` fine tokens nearest ``anchor`` (B, 3), conditioned on language: features
        (B, K, C), positions (B, K, 3), mask (B, K)."""
        B = anchor.shape[0]
        dist = (scene.fine_pos - anchor[:, None]).norm(dim=-1).masked_fill(~scene.fine_valid, float("inf"))
        K = min(scene.num_fine, dist.shape[1])
        idx = dist.topk(K, dim=1, largest=False).indices  # (B, K) over n_cam * Hf * Wf
        hw = scene.fine.shape[2] * scene.fine.shape[3]
        image = torch.arange(B, device=idx.device)[:, None] * scene.n_cam + idx // hw
        feats = self.token_norm(scene.fine.gather(image, idx % hw))
        positions = torch.gather(scene.fine_pos, 1, idx[..., None].expand(-1, -1, 3))
        mask = torch.gather(scene.fine_valid, 1, idx)
        if scene.fine_rgb is not None:
            colours = torch.gather(scene.fine_rgb, 1, idx[..., None].expand(-1, -1, scene.fine_rgb.shape[-1]))
            feats = feats + self.colour_embed(colours)
        return self._condition_on_language(feats, scene.language), positions, mask

    # -- on disk (act3d.model.pretrained) ---------------------------------------------------------
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``config.json`` + ``model.safetensors`` into ``directory`` atomically."""
        return pretrained.save_pretrained(self, directory)

    @classmethod
    def from_pretrained(cls, directory: str | Path, config: Act3DConfig | None = None,
                        map_location: str = "cpu") -> Act3D:
        """Load a model saved by :meth:`save_pretrained` (:func:`act3d.model.pretrained.load_pretrained`)."""
        return pretrained.load_pretrained(cls, directory, config, map_location)
