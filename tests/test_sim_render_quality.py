"""Render quality presets: ``fast`` draws the same scene more cheaply, never changes the physics, and the
preset travels from the demos through training into the checkpoint and its evaluation."""

import mujoco
import numpy as np
import pytest
from fixtures_data import make_demo
from fixtures_train import CAMERAS, SIZE, tiny_config

import act3d.sim  # noqa: F401  (headless GL set-up before any rendering)
from act3d.data.store import DemoReader, DemoWriter
from act3d.errors import ConfigError
from act3d.sim.env import EnvConfig, SimEnv
from act3d.sim.runner.expert_demos import check_render_quality_matches, record_episode
from act3d.sim.world.render_quality import (
    DECIMATE_MIN_FACES,
    RENDER_QUALITIES,
    checkpoint_render_quality,
    render_quality,
)
from act3d.sim.world.scene import HIDDEN_GEOM_GROUP, build_model
from act3d.train.training_data import prepare_data


def _meshes(model):
    """mesh name -> (vertices (V, 3), faces (F, 3)) of a compiled model."""
    out = {}
    for m in range(model.nmesh):
        v0, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
        f0, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
        out[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, m)] = (
            model.mesh_vert[v0:v0 + nv].copy(), model.mesh_face[f0:f0 + nf].copy())
    return out


def _geom_meshes(model, visible: bool) -> set[str]:
    names = set()
    for g in range(model.ngeom):
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and (model.geom_group[g] != HIDDEN_GEOM_GROUP) == visible:
            names.add(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, model.geom_dataid[g]))
    return names


def test_fast_decimates_only_the_arm_visual_meshes():
    full, fast = build_model(""), build_model("", quality="fast")
    a, b = _meshes(full), _meshes(fast)
    assert a.keys() == b.keys()
    for name in _geom_meshes(full, visible=False):  # collision meshes: bit-identical
        assert np.array_equal(a[name][0], b[name][0]) and np.array_equal(a[name][1], b[name][1]), name
    decimated = [n for n in a if len(b[n][1]) < len(a[n][1])]
    assert decimated and all(n in _geom_meshes(full, visible=True) for n in decimated)
    assert not any(n.startswith("gripper0_") for n in decimated)  # the wrist camera's view stays whole
    for n in decimated:
        assert len(a[n][1]) > DECIMATE_MIN_FACES and len(b[n][1]) <= 0.2 * len(a[n][1]), n
    visible_faces = [sum(len(m[n][1]) for n in _geom_meshes(full, visible=True)) for m in (a, b)]
    assert visible_faces[1] < 0.3 * visible_faces[0]
    assert full.vis.quality.offsamples == 4 and fast.vis.quality.offsamples == 0
    assert full.mat_reflectance.max() > 0 and fast.mat_reflectance.max() == 0


def _ray_depth(model, data, cam, u: int, v: int) -> float:
    """Depth (m, along the camera axis) of the first drawn geom through pixel centre (u, v), by ray casting."""
    K, T = cam.intrinsics, cam.extrinsics
    ray = T[:3, :3] @ (np.linalg.inv(K) @ np.array([u, v, 1.0]))  # camera z = 1: distance is depth
    drawn = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)  # the renderer's geom groups
    return mujoco.mj_ray(model, data, T[:3, 3], ray, drawn, 1, -1, np.zeros(1, np.int32))


def test_fast_images_show_the_same_scene():
    envs = {q: SimEnv("stack_blocks", EnvConfig(image_size=64, render_quality=q)) for q in ("full", "fast")}
    try:
        obs = {q: e.reset(seed=3) for q, e in envs.items()}
        for cam in obs["full"].cameras:
            full, fast = obs["full"].cameras[cam], obs["fast"].cameras[cam]
            np.testing.assert_array_equal(full.intrinsics, fast.intrinsics)
            np.testing.assert_allclose(full.extrinsics, fast.extrinsics, atol=1e-12)
            assert np.abs(full.rgb.astype(int) - fast.rgb.astype(int)).max() > 0  # the preset draws differently
            # ... at edges and in shading, not in content: 4x4-pixel block means rarely differ by > 20 levels
            # (5% of blocks at most; another seed's scene moves 12-32% of them)
            blocks = [x.rgb.astype(float).reshape(16, 4, 16, 4, 3).mean((1, 3)) for x in (full, fast)]
            moved = (np.abs(blocks[0] - blocks[1]).max(-1) > 20).mean()
            assert moved < 0.05, (cam, moved)
        # without anti-aliasing, depth is the exact distance at each pixel centre of K (MSAA's resolved
        # depth is a few millimetres off on the sloped table)
        scene = envs["fast"].scene
        for name in ("front", "left_shoulder", "right_shoulder"):
            cam = obs["fast"].cameras[name]
            errors = [abs(cam.depth[v, u] - _ray_depth(scene.model, scene.data, cam, u, v))
                      for v in range(0, 64, 4) for u in range(0, 64, 4)]
            assert np.mean(np.array(errors) < 1e-3) > 0.98, name
    finally:
        for e in envs.values():
            e.close()


@pytest.mark.slow
def test_fast_leaves_the_physics_alone():
    """The same expert episode, with each preset: identical joint trajectories, bit for bit."""
    demos = {}
    for q in ("full", "fast"):
        env = SimEnv("open_drawer", EnvConfig(render_quality=q))
        try:
            r = record_episode(env, seed=1, render=False)
        finally:
            env.close()
        assert r.success, (q, r.reason)
        demos[q] = r.demo
    np.testing.assert_array_equal(demos["full"].joint_positions, demos["fast"].joint_positions)
    np.testing.assert_array_equal(demos["full"].keypose_indices, demos["fast"].keypose_indices)


def test_unknown_preset_is_refused_naming_the_field():
    with pytest.raises(ConfigError, match="render_quality: unknown render quality 'pretty'"):
        build_model("", quality="pretty")
    with pytest.raises(ConfigError, match="--render-quality: unknown render quality 'x'"):
        render_quality("x", "--render-quality")
    with pytest.raises(ConfigError, match="model.extra.render_quality"):
        checkpoint_render_quality({"render_quality": "bogus"})
    assert checkpoint_render_quality({}) == "full"  # checkpoints from before the presets
    assert checkpoint_render_quality({"render_quality": "fast"}) == "fast"
    assert set(RENDER_QUALITIES) == {"full", "fast"}


def _sim_demo(seed: int, quality: str | None):
    demo = make_demo(size=SIZE, cameras=CAMERAS, seed=seed)
    demo.metadata["source"] = "act3d.sim"
    if quality is not None:
        demo.metadata["render_quality"] = quality
    return demo


def _write(path, qualities):
    with DemoWriter(path) as w:
        for i, q in enumerate(qualities):
            w.append(_sim_demo(i, q))
    return path


def test_training_records_the_demos_preset(tmp_path):
    fast = _write(tmp_path / "fast.hdf5", ["fast"] * 3)
    config = tiny_config(fast, tmp_path / "o")
    prepare_data(config)
    assert config.model.extra["render_quality"] == "fast"
    old = _write(tmp_path / "old.hdf5", [None, "full"])  # a sim demo without the key was rendered 'full'
    config = tiny_config(old, tmp_path / "o2")
    prepare_data(config)
    assert config.model.extra["render_quality"] == "full"
    plain = tmp_path / "plain.hdf5"  # not from the simulator: nothing recorded
    with DemoWriter(plain) as w:
        w.append(make_demo(size=SIZE, cameras=CAMERAS))
    config = tiny_config(plain, tmp_path / "o3")
    prepare_data(config)
    assert "render_quality" not in config.model.extra


def test_training_refuses_demos_of_two_presets(tmp_path):
    config = tiny_config([_write(tmp_path / "a.hdf5", ["full"] * 2), _write(tmp_path / "b.hdf5", ["fast"] * 2)],
                         tmp_path / "o")
    with pytest.raises(ConfigError, match="data.paths: the simulator demos were rendered with different render "
                                          "qualities.*'full'.*'fast'"):
        prepare_data(config)


def test_recording_refuses_to_mix_presets_in_one_file(tmp_path):
    path = _write(tmp_path / "full.hdf5", [None, "full"])
    before = path.read_bytes()
    with pytest.raises(ConfigError, match="render_quality='fast'.*holds demos rendered with 'full'"):
        check_render_quality_matches(str(path), "fast")
    assert path.read_bytes() == before
    check_render_quality_matches(str(path), "full")  # the same preset may be appended
    check_render_quality_matches(str(tmp_path / "new.hdf5"), "fast")  # a new file takes any


@pytest.mark.slow
def test_recorded_demo_names_its_preset(tmp_path):
    env = SimEnv("reach_target", EnvConfig(image_size=32, render_quality="fast"))
    try:
        r = record_episode(env, seed=0)
    finally:
        env.close()
    assert r.success and r.demo.metadata["render_quality"] == "fast"
    with DemoWriter(tmp_path / "d.hdf5") as w:
        w.append(r.demo)
    with DemoReader(tmp_path / "d.hdf5") as reader:
        assert reader[0].metadata["render_quality"] == "fast"
