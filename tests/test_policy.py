"""The shared inference path: Observation -> model inputs -> Keypose."""

import numpy as np
import pytest
import torch

from act3d import geometry
from act3d.errors import ConfigError, ObservationError
from act3d.model import Act3D, Act3DConfig
from act3d.policy import Act3DPolicy
from act3d.types import CameraObservation, Keypose, Observation
from act3d.views import resize_view

CAMERAS = ["front", "wrist"]


def make_view(size=(96, 128), seed=0) -> CameraObservation:
    rng = np.random.default_rng(seed)
    H, W = size
    K = geometry.intrinsics_from_fovy(60, W, H)
    T = geometry.look_at([0.6, 0.0, 0.6], [0.0, 0.0, 0.0])
    depth = rng.uniform(0.7, 0.9, size=(H, W)).astype(np.float32)
    depth[0, :5] = 0.0
    return CameraObservation(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), depth, K, T)


def make_observation(**kw) -> Observation:
    base = dict(cameras={c: make_view(seed=i) for i, c in enumerate(CAMERAS)}, instruction="push the red button",
                ee_position=np.array([0.0, 0.0, 0.3]), ee_quat=np.array([1.0, 0.0, 0.0, 0.0]), gripper_open=1.0)
    base.update(kw)
    return Observation(**base)


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    cfg = Act3DConfig(backbone="none", language="minilm", embedding_dim=24, num_heads=2, num_ghost_points_eval=300,
                      workspace_lower=(-0.5, -0.5, -0.2), workspace_upper=(0.5, 0.5, 0.6),
                      extra={"cameras": CAMERAS, "image_size": [64, 64]})
    return Act3DPolicy(Act3D(cfg))


def test_resize_keeps_every_pixel_on_its_ray():
    view = make_view(size=(96, 128))
    view.depth[:] = 0.8  # constant depth: the lifted plane must be the same surface after resizing
    small = resize_view(view, (48, 64))
    big_xyz, _ = geometry.lift_depth(view.depth, view.intrinsics, view.extrinsics)
    small_xyz, _ = geometry.lift_depth(small.depth, small.intrinsics, small.extrinsics)
    # small pixel (v, u) covers big pixels (2v..2v+1, 2u..2u+1): its ray passes through their centre
    centre = big_xyz.reshape(48, 2, 64, 2, 3).mean(axis=(1, 3))
    assert np.abs(small_xyz - centre).max() < 1e-4


def test_predict_returns_a_valid_keypose_and_is_reproducible(policy):
    obs = make_observation()
    a = policy.predict(obs)
    assert isinstance(a, Keypose) and a.position.shape == (3,) and geometry.is_unit_quat(a.quat)
    lo, hi = np.array(policy.model.config.workspace_lower), np.array(policy.model.config.workspace_upper)
    assert np.all(a.position >= lo - 0.03) and np.all(a.position <= hi + 0.03)
    policy.reset()
    b = policy.predict(obs)
    policy.reset()
    c = policy.predict(obs)
    assert np.array_equal(b.position, c.position)
    staged = policy.predict_batch([obs, obs], with_stages=True)
    assert len(staged) == 2 and len(staged[0].info["stages"]) == 3
    assert staged[0].info["stages"][0]["ghost_points"].shape == (100, 3)


def test_bf16_autocast_is_off_on_cpu_by_default_and_close_to_fp32_when_forced(policy):
    from act3d.errors import ConfigError

    assert policy.bf16 is False  # "auto" on a CPU
    forced = Act3DPolicy(policy.model, bf16="on")
    assert forced.bf16 is True
    obs = make_observation()
    policy.reset()
    fp32 = policy.predict_batch([obs], with_stages=True)[0]
    bf16 = forced.predict_batch([obs], with_stages=True)[0]
    # same seed, same ghost points; the scores are computed in bf16 (not bit-identical), the keypose is valid
    assert np.array_equal(fp32.info["stages"][0]["ghost_points"], bf16.info["stages"][0]["ghost_points"])
    assert not np.array_equal(fp32.info["stages"][0]["scores"], bf16.info["stages"][0]["scores"])
    assert np.allclose(fp32.info["stages"][0]["scores"], bf16.info["stages"][0]["scores"], atol=0.1)
    assert geometry.is_unit_quat(bf16.quat) and np.all(np.isfinite(bf16.position))
    with pytest.raises(ConfigError, match="bf16='fast'"):
        Act3DPolicy(policy.model, bf16="fast")


@pytest.mark.parametrize(
    "change,message",
    [
        (dict(cameras={"front": make_view()}), "missing"),
        (dict(ee_quat=np.array([0.0, 0.0, 0.0, 2.0])), "ee_quat"),
        (dict(ee_position=np.array([0.0, np.nan, 0.0])), "ee_position"),
        (dict(instruction=""), "instructions"),
    ],
)
def test_malformed_observations_are_rejected_by_name(policy, change, message):
    with pytest.raises(ValueError, match=message):
        policy.predict(make_observation(**change))


def test_malformed_camera_fields_are_named(policy):
    bad = make_view()
    bad.rgb = bad.rgb.astype(np.float32)
    with pytest.raises(ObservationError, match=r"cameras\['front'\].rgb"):
        policy.predict(make_observation(cameras={"front": bad, "wrist": make_view()}))
    bad = make_view()
    bad.extrinsics = bad.extrinsics * 2
    with pytest.raises(ObservationError, match="extrinsics"):
        policy.predict(make_observation(cameras={"front": make_view(), "wrist": bad}))


def test_a_repeated_observation_reuses_the_backbone_maps_and_predicts_what_recomputing_would(policy, monkeypatch):
    obs = make_observation()
    passes = []
    backbone_maps = policy.model.backbone_maps
    monkeypatch.setattr(policy.model, "backbone_maps", lambda rgb: passes.append(1) or backbone_maps(rgb))
    policy.reset()
    cached = [policy.predict(obs) for _ in range(3)]
    assert len(passes) == 1  # one backbone pass for three calls on the same images
    changed = make_observation(cameras={c: make_view(seed=i + 10) for i, c in enumerate(CAMERAS)})
    cached.append(policy.predict(changed))
    assert len(passes) == 2  # new images: a new pass
    policy.reset()
    policy.predict(changed)
    assert len(passes) == 3  # a new episode starts without the previous call's maps
    # the model run in full every time, with the same ghost-point generator, gives the same keyposes
    generator = torch.Generator().manual_seed(policy.seed)
    with torch.no_grad():
        full = [policy.model(policy.inputs([o]), num_ghost_points=policy.num_ghost_points, generator=generator)
                for o in (obs, obs, obs, changed)]
    for k, out in zip(cached, full, strict=True):
        assert np.array_equal(k.position, out.position[0].double().numpy())
    assert not np.array_equal(cached[0].position, cached[1].position)  # new ghost points each call


def test_refine_passes_override_the_config_and_are_checked(policy):
    obs = make_observation()
    refined = Act3DPolicy(policy.model, refine_passes=2)
    staged = refined.predict_batch([obs], with_stages=True)[0]
    assert len(staged.info["stages"]) == 3 + 2 * 2  # each pass re-runs the 2 fine stages
    assert np.allclose(staged.position, staged.info["stages"][-1]["selected"])
    assert len(policy.predict_batch([obs], with_stages=True)[0].info["stages"]) == 3  # the config's 0
    with pytest.raises(ConfigError, match="refine_passes=-1"):
        Act3DPolicy(policy.model, refine_passes=-1)


def test_ghost_point_count_is_checked_when_the_policy_is_built(policy):
    for count in (0, 2, -1):  # the tiny model has 3 stages
        with pytest.raises(ConfigError, match=rf"^num_ghost_points={count}: must be >= 3"):
            Act3DPolicy(policy.model, num_ghost_points=count)
    assert Act3DPolicy(policy.model, num_ghost_points=3).predict_batch([make_observation()])[0].position.shape == (3,)
