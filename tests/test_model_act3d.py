"""The Act3D network: invariants of the method, bad input, checkpoints, configuration."""

import json

import pytest
import torch

import act3d.model.act3d as act3d_module
from act3d.model import Act3D, Act3DConfig, Act3DInputs, ConfigError, InputError

B, N_CAM, S = 2, 2, 64


def small_config(**overrides) -> Act3DConfig:
    base = dict(backbone="none", language="none", embedding_dim=24, num_heads=2,
                num_ghost_points_train=90, num_ghost_points_eval=300,
                workspace_lower=(-0.4, -0.4, 0.0), workspace_upper=(0.4, 0.4, 0.6))
    base.update(overrides)
    return Act3DConfig(**base)


def random_inputs(seed=0, language=None) -> Act3DInputs:
    g = torch.Generator().manual_seed(seed)
    xyz = torch.rand(B, N_CAM, 3, S, S, generator=g) * 0.6 - 0.3
    xyz[:, :, 2] += 0.3
    valid = torch.rand(B, N_CAM, S, S, generator=g) > 0.1
    q = torch.randn(B, 4, generator=g)
    tokens, mask = (None, None) if language is None else language
    return Act3DInputs(
        rgb=torch.rand(B, N_CAM, 3, S, S, generator=g), xyz=xyz, valid=valid,
        ee_position=torch.rand(B, 3, generator=g) * 0.2, ee_quat=q / q.norm(dim=-1, keepdim=True),
        gripper_open=torch.tensor([1.0, 0.0]), instruction_tokens=tokens, instruction_mask=mask,
    )


def translated(inputs: Act3DInputs, t: torch.Tensor) -> Act3DInputs:
    xyz = inputs.xyz + t.view(1, 1, 3, 1, 1)
    return Act3DInputs(inputs.rgb, xyz, inputs.valid, inputs.ee_position + t, inputs.ee_quat,
                       inputs.gripper_open, inputs.instruction_tokens, inputs.instruction_mask)


def run(model, inputs, seed=0, **kw):
    model.eval()
    with torch.no_grad():
        return model(inputs, generator=torch.Generator().manual_seed(seed), **kw)


def model_with_bounds(model: Act3D, shift: torch.Tensor) -> Act3D:
    cfg = Act3DConfig.from_dict({
        **model.config.to_dict(),
        "workspace_lower": (torch.tensor(model.config.workspace_lower) + shift).tolist(),
        "workspace_upper": (torch.tensor(model.config.workspace_upper) + shift).tolist(),
    })
    other = Act3D(cfg)
    other.load_state_dict(model.state_dict())
    return other


@pytest.fixture(scope="module")
def minilm_model():
    torch.manual_seed(0)
    return Act3D(small_config(language="minilm"))


def test_translating_the_scene_translates_the_prediction(minilm_model):
    model = minilm_model
    inputs = random_inputs(language=model.encode_instructions(["open the top drawer", "push the red button"]))
    t = torch.tensor([0.31, -0.22, 0.13])
    out = run(model, inputs)
    out_t = run(model_with_bounds(model, t), translated(inputs, t))
    for s, (a, b) in enumerate(zip(out.stages, out_t.stages, strict=True)):
        assert torch.allclose(a.ghost_points + t, b.ghost_points, atol=1e-5), f"stage {s} ghost points"
        assert torch.allclose(a.scores, b.scores, atol=1e-3, rtol=1e-3), f"stage {s} scores"
    assert torch.allclose(out.position + t, out_t.position, atol=1e-5)
    assert torch.allclose(out.quat, out_t.quat, atol=1e-4)


@pytest.mark.parametrize("token_norm", [False, True])
def test_token_colour_is_translation_invariant_too(token_norm):
    torch.manual_seed(0)
    model = Act3D(small_config(token_colour=True, token_norm=token_norm))
    inputs, t = random_inputs(), torch.tensor([-0.17, 0.26, 0.09])
    out, out_t = run(model, inputs), run(model_with_bounds(model, t), translated(inputs, t))
    assert torch.allclose(out.stages[0].scores, out_t.stages[0].scores, atol=1e-3, rtol=1e-3)
    assert torch.allclose(out.position + t, out_t.position, atol=1e-5)


@pytest.mark.parametrize("token_colour", [False, True])
def test_token_colour_reaches_the_model_past_cached_backbone_features(token_colour):
    """Given precomputed (cached) backbone maps, the pixel colours still matter with token_colour, and
    only then."""
    torch.manual_seed(0)
    model = Act3D(small_config(token_colour=token_colour)).eval()
    inputs = random_inputs()
    with torch.no_grad():
        cached = model.backbone(inputs.rgb.flatten(0, 1))
    recoloured = Act3DInputs(1 - inputs.rgb, inputs.xyz, inputs.valid, inputs.ee_position, inputs.ee_quat,
                             inputs.gripper_open)
    a = run(model, inputs, backbone_features=cached).stages[0].scores
    b = run(model, recoloured, backbone_features=cached).stages[0].scores
    assert torch.equal(a, b) != token_colour


@pytest.mark.parametrize("token_norm", [False, True])
def test_token_norm_makes_the_prediction_independent_of_the_fpn_output_scale(token_norm):
    """With token_norm the visual tokens are layer-normalised FPN features, so scaling the FPN's two output
    convs (weights and biases) by 7 changes nothing; without it the scores change."""
    torch.manual_seed(0)
    model = Act3D(small_config(token_colour=True, token_norm=token_norm))
    with torch.no_grad():
        for conv in (model.fpn.coarse_block, model.fpn.fine_block):
            conv.bias.uniform_(-0.5, 0.5)  # biases start at 0: give the scaling something to reach
    scaled = Act3D(small_config(token_colour=True, token_norm=token_norm))
    scaled.load_state_dict(model.state_dict())
    with torch.no_grad():
        for conv in (scaled.fpn.coarse_block, scaled.fpn.fine_block):
            conv.weight.mul_(7.0)
            conv.bias.mul_(7.0)
    inputs = random_inputs()
    out, out_scaled = run(model, inputs), run(scaled, inputs)
    same = [torch.allclose(a.scores, b.scores, atol=1e-4, rtol=1e-4)
            for a, b in zip(out.stages, out_scaled.stages, strict=True)]
    assert all(same) == token_norm and any(same) == token_norm, same
    if token_norm:
        assert torch.allclose(out.position, out_scaled.position, atol=1e-6)


def test_token_norm_normalises_each_token_over_its_channels():
    torch.manual_seed(0)
    model = Act3D(small_config(token_norm=True)).eval()
    seen = []
    model.token_norm.register_forward_hook(lambda module, args, out: seen.append(out))
    run(model, random_inputs())
    coarse, fine = seen[0], seen[1]  # coarse tokens (B, N, C), then the fine tokens near stage 1's anchor
    for tokens in (coarse, fine):
        assert torch.allclose(tokens.mean(-1), torch.zeros(()), atol=1e-5)
        assert torch.allclose(tokens.var(-1, unbiased=False), torch.ones(()), atol=1e-3)


def test_points_outside_the_cropped_workspace_are_ignored():
    """With scene_crop_margin, moving pixels around outside workspace + margin changes nothing;
    pixels inside the margin, or any pixel without the crop, do change the scores."""
    inputs = random_inputs()

    def top_rows_at(x: float) -> Act3DInputs:  # the first 16 pixel rows of every view moved to x
        xyz = inputs.xyz.clone()
        xyz[:, :, 0, :16] = x
        return Act3DInputs(inputs.rgb, xyz, inputs.valid, inputs.ee_position, inputs.ee_quat, inputs.gripper_open)

    torch.manual_seed(0)
    cropped = Act3D(small_config(scene_crop_margin=0.05))  # workspace x in [-0.4, 0.4]
    uncropped = Act3D(small_config(scene_crop_margin=None))
    uncropped.load_state_dict(cropped.state_dict())

    def scores(model, x):
        return torch.cat([s.scores for s in run(model, top_rows_at(x)).stages], dim=1)

    assert torch.equal(scores(cropped, 1.5), scores(cropped, -3.0))
    assert not torch.allclose(scores(cropped, 1.5), scores(cropped, 0.43), atol=1e-4)  # 0.43 is inside the margin
    assert not torch.allclose(scores(uncropped, 1.5), scores(uncropped, -3.0), atol=1e-4)


def test_absolute_position_ablation_is_not_translation_equivariant():
    torch.manual_seed(0)
    model = Act3D(small_config(position_encoding="absolute"))
    inputs = random_inputs()
    t = torch.tensor([0.31, -0.22, 0.13])
    a = run(model, inputs).stages[0].scores
    b = run(model_with_bounds(model, t), translated(inputs, t)).stages[0].scores
    assert (a - b).abs().max() > 1e-2


def test_a_ghost_points_score_does_not_depend_on_the_other_ghost_points(monkeypatch):
    torch.manual_seed(0)
    model = Act3D(small_config(num_stages=1, ball_diameters=()))
    g = torch.Generator().manual_seed(3)
    lo, hi = model.workspace_lower, model.workspace_upper
    fixed = lo + torch.rand(B, 50, 3, generator=g) * (hi - lo)
    extra = lo + torch.rand(B, 250, 3, generator=g) * (hi - lo)
    inputs = random_inputs()
    monkeypatch.setattr(act3d_module, "sample_in_box", lambda *a, **k: fixed)
    alone = run(model, inputs, num_ghost_points=50).stages[0].scores
    monkeypatch.setattr(act3d_module, "sample_in_box", lambda *a, **k: torch.cat([extra, fixed], dim=1))
    crowd = run(model, inputs, num_ghost_points=300).stages[0].scores[:, 250:]
    assert torch.allclose(alone, crowd, atol=1e-5)


def test_training_uses_ground_truth_anchor_and_eval_uses_selection():
    torch.manual_seed(0)
    model = Act3D(small_config())
    inputs = random_inputs()
    target = torch.tensor([[0.1, 0.1, 0.2], [-0.2, 0.0, 0.1]])
    model.train()
    out = model(inputs, target_position=target)
    assert all(torch.allclose(s.anchor, target) for s in out.stages[1:])
    assert out.stages[0].ghost_points.shape == (B, 30, 3)  # 90 training points over 3 stages
    ev = run(model, inputs, target_position=target)
    assert torch.allclose(ev.stages[1].anchor, ev.stages[0].selected)
    assert ev.stages[0].ghost_points.shape == (B, 100, 3)
    # the last stage's points lie within its 4 cm ball
    r = (ev.stages[2].ghost_points - ev.stages[2].anchor[:, None]).norm(dim=-1)
    assert r.max() <= 0.02 + 1e-6


def test_anchor_outside_workspace_is_clamped_not_hanging():
    torch.manual_seed(0)
    model = Act3D(small_config())
    model.train()
    far = torch.tensor([[5.0, 5.0, 5.0], [-9.0, 0.0, 0.0]])
    out = model(random_inputs(), target_position=far)
    hi = model.workspace_upper
    assert torch.allclose(out.stages[1].anchor[0], hi)


def test_ablation_switches_build_and_run():
    torch.manual_seed(0)
    for overrides in (dict(weight_tying=False), dict(fine_context="global_coarse"),
                      dict(num_stages=2, ball_diameters=(0.16,)),
                      dict(num_stages=4, ball_diameters=(0.16, 0.04, 0.01), num_ghost_points_eval=400),
                      dict(rotation_bins=72)):
        model = Act3D(small_config(**overrides))
        out = run(model, random_inputs())
        assert len(out.stages) == model.config.num_stages
        assert out.position.shape == (B, 3) and torch.allclose(out.quat.norm(dim=-1), torch.ones(B))
        bins = model.config.rotation_bins
        assert (out.rotation_logits is None) if not bins else out.rotation_logits.shape == (B, 3, bins)
    untied = Act3D(small_config(weight_tying=False))
    tied = Act3D(small_config())
    assert untied.num_trainable_parameters() > tied.num_trainable_parameters()


BAD_INPUTS = {
    "rgb shape": (lambda x: setattr(x, "rgb", x.rgb[:, :, :2]), "rgb"),
    "rgb range": (lambda x: setattr(x, "rgb", x.rgb * 255), "rgb"),
    "rgb nan": (lambda x: x.rgb.__setitem__((0, 0, 0, 0, 0), float("nan")), "rgb"),
    "xyz nan": (lambda x: (x.xyz.__setitem__((0, 0, 0, 0, 0), float("nan")),
                           x.valid.__setitem__((0, 0, 0, 0), True)), "xyz"),
    "xyz shape": (lambda x: setattr(x, "xyz", x.xyz[:, :1]), "xyz"),
    "valid dtype": (lambda x: setattr(x, "valid", x.valid.float()), "valid"),
    "all invalid depth": (lambda x: x.valid.__setitem__(1, False), "valid"),
    "quat not unit": (lambda x: setattr(x, "ee_quat", x.ee_quat * 2), "ee_quat"),
    "gripper shape": (lambda x: setattr(x, "gripper_open", x.gripper_open[:, None]), "gripper_open"),
    "ee inf": (lambda x: x.ee_position.__setitem__((0, 0), float("inf")), "ee_position"),
    "size not /32": (lambda x: (setattr(x, "rgb", x.rgb[..., :48, :48]), setattr(x, "xyz", x.xyz[..., :48, :48]),
                                setattr(x, "valid", x.valid[..., :48, :48])), "multiples of 32"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_rejected_with_its_name(case):
    model = Act3D(small_config())
    inputs = random_inputs()
    inputs.validate(model.needs_language)  # well-formed before the change
    mutate, name = BAD_INPUTS[case]
    mutate(inputs)
    with pytest.raises(InputError, match=name):
        inputs.validate(model.needs_language)


def test_language_inputs_are_required_and_checked(minilm_model):
    model = minilm_model
    assert model.needs_language
    with pytest.raises(InputError, match="instruction_tokens"):
        random_inputs().validate(model.needs_language)
    with pytest.raises(ValueError, match="empty batch"):
        model.encode_instructions([])
    with pytest.raises(ValueError, match=r"instructions\[1\]"):
        model.encode_instructions(["push the button", "  "])
    tokens, mask = model.encode_instructions(["go", "open the middle drawer slowly"])
    assert mask[0].sum() < mask[1].sum() and (tokens[0][~mask[0]] == 0).all()
    assert "go" in model.text_encoder._cache


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path, minilm_model):
    model = minilm_model
    inputs = random_inputs(language=model.encode_instructions(["stack two blocks", "stack three blocks"]))
    before = run(model, inputs)
    model.save_pretrained(tmp_path / "ckpt")
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == ["config.json", "model.safetensors"]
    loaded = Act3D.from_pretrained(tmp_path / "ckpt")
    after = run(loaded, inputs)
    assert torch.equal(before.position, after.position)
    assert torch.equal(before.quat, after.quat)
    for a, b in zip(before.stages, after.stages, strict=True):
        assert torch.equal(a.scores, b.scores)
    # saving again over the same directory replaces it cleanly
    model.save_pretrained(tmp_path / "ckpt")
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]


def test_a_rotation_bins_model_round_trips_through_a_checkpoint(tmp_path):
    from act3d.model.rotation_bins import logits_to_quat

    torch.manual_seed(0)
    model = Act3D(small_config(rotation_bins=36))
    before = run(model, random_inputs())
    model.save_pretrained(tmp_path / "ckpt")
    loaded = Act3D.from_pretrained(tmp_path / "ckpt")
    after = run(loaded, random_inputs())
    assert loaded.config.rotation_bins == 36
    assert torch.equal(before.quat, after.quat) and torch.equal(before.rotation_logits, after.rotation_logits)
    assert torch.allclose(after.quat, logits_to_quat(after.rotation_logits))


def test_checkpoint_with_mismatched_config_names_the_field(tmp_path):
    model = Act3D(small_config())
    model.save_pretrained(tmp_path / "m")
    with pytest.raises(ConfigError, match="embedding_dim"):
        Act3D.from_pretrained(tmp_path / "m", config=small_config(embedding_dim=36))
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    cfg["num_ghost_points_evals"] = 3
    (tmp_path / "m" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ConfigError, match="num_ghost_points_evals"):
        Act3D.from_pretrained(tmp_path / "m")
    with pytest.raises(FileNotFoundError, match="not an Act3D checkpoint"):
        Act3D.from_pretrained(tmp_path)
    (tmp_path / "m" / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="model.safetensors"):
        Act3D.from_pretrained(tmp_path / "m")


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("backbone", "resnet", "backbone"),
        ("embedding_dim", 50, "embedding_dim"),
        ("num_heads", 5, "num_heads"),
        ("num_stages", 3, "ball_diameters"),
        ("workspace_upper", (0.4, -0.5, 0.6), "workspace_lower"),
        ("num_ghost_points_train", 2, "num_ghost_points_train"),
        ("scene_crop_margin", -0.1, "scene_crop_margin"),
        ("target_temperature", (0.01, 0.01), "target_temperature"),
        ("target_temperature", 0.0, "target_temperature"),
        ("refine_passes", -1, "refine_passes"),
        ("rotation_bins", 4, "rotation_bins"),
        ("rotation_bins", -72, "rotation_bins"),
        ("rotation_bins", True, "rotation_bins"),
        ("anchor_noise", -0.001, "anchor_noise"),
        ("anchor_noise", 0.02, r"anchor_noise=0.02: must be >= 0 and below its fine ball's radius \(0.02 m"),
        ("anchor_noise", (0.05, 0.02), r"anchor_noise=\(0.05, 0.02\): must be .* radius \(0.02 m"),
        ("anchor_noise", (0.08, 0.01), r"anchor_noise=\(0.08, 0.01\): must be .* radius \(0.08 m"),
        ("anchor_noise", (0.05, 0.01, 0.01), "anchor_noise=.*needs one value, or 2"),
    ],
)
def test_invalid_config_names_the_field(field, value, message):
    overrides = {field: value}
    if field == "num_stages":
        overrides["ball_diameters"] = (0.16,)
    with pytest.raises(ConfigError, match=message):
        small_config(**overrides)


def test_config_json_types_are_checked():
    d = small_config().to_dict()
    with pytest.raises(ConfigError, match="weight_tying"):
        Act3DConfig.from_dict({**d, "weight_tying": "yes"})
    with pytest.raises(ConfigError, match="embedding_dim"):
        Act3DConfig.from_dict({**d, "embedding_dim": 24.5})
    assert Act3DConfig.from_dict(d) == small_config()


def _empty_hf_cache(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("HF_HOME", str(tmp_path))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))


def _count_connections(monkeypatch) -> list:
    """Every socket connect attempt from now on, recorded (address) and then carried out."""
    import socket

    attempts = []
    connect = socket.socket.connect

    def counted(sock, address):
        attempts.append(address)
        return connect(sock, address)

    monkeypatch.setattr(socket.socket, "connect", counted)
    return attempts


def test_clip_weights_missing_offline_fails_fast_with_alternatives(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    _empty_hf_cache(monkeypatch, tmp_path)
    attempts = _count_connections(monkeypatch)
    with pytest.raises(FileNotFoundError, match="efficientnet_lite0") as err:
        Act3D(small_config(backbone="clip_rn50"))
    assert "backbone_weights" in str(err.value)
    assert attempts == []  # offline: the network is never tried
    with pytest.raises(FileNotFoundError, match="backbone_weights"):
        Act3D(small_config(backbone="clip_rn50", backbone_weights=str(tmp_path / "nope.bin")))


def test_clip_weights_missing_with_the_hub_unreachable_fails_fast(monkeypatch, tmp_path):
    """No HF_HUB_OFFLINE, but the hub cannot be reached (here: a closed local port): no minute of retries."""
    from act3d.model.backbones import PROXY_VARIABLES

    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    for proxy in PROXY_VARIABLES:
        monkeypatch.delenv(proxy, raising=False)
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")
    _empty_hf_cache(monkeypatch, tmp_path)
    attempts = _count_connections(monkeypatch)
    with pytest.raises(FileNotFoundError, match="not reachable") as err:
        Act3D(small_config(backbone="clip_rn50"))
    assert "backbone_weights" in str(err.value) and "efficientnet_lite0" in str(err.value)
    assert attempts == [("127.0.0.1", 9)]  # one probe, no retries


def test_clip_backbone_and_text_share_one_model():
    model = Act3D(small_config(backbone="clip_rn50", language="clip", backbone_pretrained=False))
    assert model.backbone.trunk is model.text_encoder.clip.visual
    tokens, mask = model.encode_instructions(["put the ring on the peg"])
    assert tokens.shape[-1] == 1024 and 5 < mask.sum() < 20
    assert all(not p.requires_grad for p in model.backbone.parameters())
    assert model.num_trainable_parameters() < 600_000


def _same_weights(config_a: Act3DConfig, **switch) -> tuple[Act3D, Act3D]:
    """Two models with the same weights, the second with ``switch`` applied (missing heads stay random)."""
    torch.manual_seed(0)
    a = Act3D(config_a)
    b = Act3D(Act3DConfig.from_dict({**config_a.to_dict(), **switch}))
    b.load_state_dict(a.state_dict(), strict=False)
    return a, b


def test_fine_context_global_coarse_changes_what_fine_stages_attend_to():
    local, coarse = _same_weights(small_config(), fine_context="global_coarse")
    x, y = run(local, random_inputs()), run(coarse, random_inputs())
    assert torch.equal(x.stages[0].scores, y.stages[0].scores)  # stage 0 attends to the coarse tokens in both
    assert not torch.allclose(x.stages[1].scores, y.stages[1].scores)


def test_num_fine_tokens_changes_the_fine_context():
    default, few = _same_weights(small_config(), num_fine_tokens=3)
    x, y = run(default, random_inputs()), run(few, random_inputs())
    assert torch.equal(x.stages[0].scores, y.stages[0].scores)
    assert not torch.allclose(x.stages[1].scores, y.stages[1].scores)


def test_anchor_to_ground_truth_false_anchors_training_on_the_prediction():
    truth, predicted = _same_weights(small_config(), anchor_to_ground_truth=False)
    target = torch.tensor([[0.1, 0.0, 0.3], [-0.1, 0.1, 0.2]])
    for model in (truth, predicted):
        model.train()
    g = torch.Generator().manual_seed(0)
    x = truth(random_inputs(), target_position=target, generator=g)
    y = predicted(random_inputs(), target_position=target, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(x.stages[1].anchor, target)
    assert torch.allclose(y.stages[1].anchor, y.stages[0].selected) and not torch.allclose(y.stages[1].anchor, target)


def test_a_single_stage_model_has_no_fine_stage_to_refine():
    with pytest.raises(ConfigError, match="refine_passes=1.*single stage"):
        small_config(num_stages=1, ball_diameters=(), refine_passes=1)


@pytest.mark.parametrize("passes", [1, 2])
def test_refine_passes_rerun_the_fine_stages_at_the_previous_final_position(passes):
    plain, refined = _same_weights(small_config(token_colour=True), refine_passes=passes)
    inputs = random_inputs()
    a, b = run(plain, inputs), run(refined, inputs)
    # the coarse-to-fine stages are untouched; each pass appends the 2 fine stages, both anchored at the
    # previous final position, its ghost points within each stage's ball
    assert len(b.stages) == 3 + 2 * passes
    for x, y in zip(a.stages, b.stages[:3], strict=True):
        assert torch.equal(x.ghost_points, y.ghost_points) and torch.equal(x.scores, y.scores)
    for p in range(passes):
        first, second = b.stages[3 + 2 * p], b.stages[4 + 2 * p]
        previous_final = b.stages[2 + 2 * p].selected
        assert torch.allclose(first.anchor, previous_final) and torch.equal(second.anchor, first.anchor)
        for stage, diameter in ((first, 0.16), (second, 0.04)):
            assert (stage.ghost_points - stage.anchor[:, None]).norm(dim=-1).max() <= diameter / 2 + 1e-6
    assert torch.equal(b.position, b.stages[-1].selected)
    # the pass's query restarts from its stage-0 state: rotation and gripper are exactly what training's
    # forward (every fine stage at one anchor) gives with the previous final position as the anchor
    refined.train()
    with torch.no_grad():
        teacher = refined(inputs, target_position=b.stages[-3].selected, num_ghost_points=300,
                          generator=torch.Generator().manual_seed(5))
    assert len(teacher.stages) == 3  # training runs no refinement pass
    assert torch.allclose(teacher.quat, b.quat, atol=1e-5)
    assert torch.allclose(teacher.gripper_open_logit, b.gripper_open_logit, atol=1e-5)


def test_refined_prediction_is_still_translation_equivariant():
    torch.manual_seed(0)
    model = Act3D(small_config(refine_passes=1))
    inputs = random_inputs()
    t = torch.tensor([-0.17, 0.25, 0.08])
    out, moved = run(model, inputs), run(model_with_bounds(model, t), translated(inputs, t))
    for s, m in zip(out.stages, moved.stages, strict=True):
        assert torch.allclose(s.ghost_points + t, m.ghost_points, atol=1e-5)
    assert torch.allclose(out.position + t, moved.position, atol=1e-5)
    assert torch.allclose(out.quat, moved.quat, atol=1e-4)


def test_anchor_noise_moves_the_one_training_anchor_off_the_truth_within_its_radius():
    torch.manual_seed(0)
    model = Act3D(small_config(anchor_noise=0.01))
    model.train()
    target = torch.tensor([[0.1, 0.1, 0.2], [-0.2, 0.0, 0.1]])
    anchors = []
    for seed in range(20):
        out = model(random_inputs(), target_position=target, generator=torch.Generator().manual_seed(seed))
        assert torch.equal(out.stages[1].anchor, out.stages[2].anchor)  # one anchor (and context) per sample
        anchors.append(out.stages[1].anchor)
    offsets = (torch.stack(anchors) - target).norm(dim=-1)  # (20, B)
    assert offsets.max() <= 0.01 + 1e-6 and offsets.min() > 0 and offsets.mean() > 0.005  # uniform in the ball
    # evaluation is untouched: fine stages anchor at the previous selection
    ev = run(model, random_inputs(), target_position=target)
    assert torch.allclose(ev.stages[1].anchor, ev.stages[0].selected)


def test_per_stage_anchor_noise_draws_one_anchor_per_fine_stage_within_its_radius():
    torch.manual_seed(0)
    model = Act3D(small_config(anchor_noise=(0.05, 0.01)))
    model.train()
    target = torch.tensor([[0.1, 0.1, 0.2], [-0.2, 0.0, 0.1]])
    firsts, seconds = [], []
    for seed in range(20):
        out = model(random_inputs(), target_position=target, generator=torch.Generator().manual_seed(seed))
        firsts.append(out.stages[1].anchor)
        seconds.append(out.stages[2].anchor)
    first = (torch.stack(firsts) - target).norm(dim=-1)  # (20, B)
    second = (torch.stack(seconds) - target).norm(dim=-1)
    assert first.max() <= 0.05 + 1e-6 and first.mean() > 0.025  # uniform in the 5 cm ball (mean 3.75 cm)
    assert second.max() <= 0.01 + 1e-6 and second.min() > 0 and second.mean() > 0.005
    # the fine stages' ghost points sit in their own anchor's ball, so the truth is inside each ball
    for s, diameter in ((1, 0.16), (2, 0.04)):
        assert ((out.stages[s].ghost_points - out.stages[s].anchor[:, None]).norm(dim=-1) <= diameter / 2 + 1e-6).all()
    # a shared value in a list is the one shared anchor's
    assert small_config(anchor_noise=[0.01]).anchor_noise == 0.01
    # evaluation is untouched: fine stages anchor at the previous selection
    ev = run(model, random_inputs(), target_position=target)
    assert torch.allclose(ev.stages[1].anchor, ev.stages[0].selected)
    assert torch.allclose(ev.stages[2].anchor, ev.stages[1].selected)


def test_training_mode_runs_no_refinement_pass_even_without_ground_truth_anchors():
    torch.manual_seed(0)
    model = Act3D(small_config(refine_passes=2, anchor_to_ground_truth=False))
    model.train()
    out = model(random_inputs(), target_position=torch.zeros(B, 3))
    assert len(out.stages) == 3  # the loss has one term per stage: a pass in training would not fit it
    assert len(run(model, random_inputs()).stages) == 3 + 2 * 2
