"""Cameras: calibration in the project's conventions, checked against the simulator's own geometry."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("robosuite")

from act3d.geometry import is_rigid_transform, lift_depth, project_points  # noqa: E402
from act3d.sim.world.cameras import CAMERA_NAMES, DEFAULT_CAMERAS, CameraRenderer, perturb_cameras, set_camera_pose  # noqa: E402
from act3d.sim.world.scene import TABLE_TOP_Z, Scene, build_model  # noqa: E402

HALF = 0.03
BLOCK = (
    f'<body name="block" pos="0.55 0.05 {TABLE_TOP_Z + HALF}"><geom name="block_geom" type="box" '
    f'size="{HALF} {HALF} {HALF}" rgba="0.9 0.1 0.1 1"/></body>'
)


@pytest.fixture(scope="module")
def scene():
    s = Scene(build_model(BLOCK))
    s.reset_robot()
    return s


@pytest.fixture(scope="module")
def views(scene):
    r = CameraRenderer(scene.model, CAMERA_NAMES, 96, 96)
    out = r.render(scene.data)
    r.close()
    return out


def test_every_rlbench_camera_renders_in_project_conventions(views):
    assert set(views) == {"front", "left_shoulder", "right_shoulder", "wrist"}
    for v in views.values():
        assert v.rgb.shape == (96, 96, 3) and v.rgb.dtype == np.uint8
        assert v.depth.shape == (96, 96) and v.depth.dtype == np.float32
        assert is_rigid_transform(v.extrinsics)
        assert v.intrinsics[0, 0] > 0 and np.isclose(v.intrinsics[0, 2], 47.5)


@pytest.mark.parametrize("camera", ["front", "left_shoulder", "right_shoulder"])
def test_lifted_depth_finds_the_block_where_the_simulator_has_it(views, camera):
    """The pixel at the projection of the block's top-face centre lifts back to that point (1 cm)."""
    v = views[camera]
    top = np.array([0.55, 0.05, TABLE_TOP_Z + 2 * HALF])
    uv, z = project_points(top[None], v.intrinsics, v.extrinsics)
    assert z[0] > 0
    u, r = int(round(uv[0, 0])), int(round(uv[0, 1]))
    assert 0 <= u < 96 and 0 <= r < 96
    xyz, valid = lift_depth(v.depth, v.intrinsics, v.extrinsics)
    assert valid[r, u]
    assert np.linalg.norm(xyz[r, u] - top) < 0.01
    # the block is red in the image where it projects, the lifted points of red pixels lie on it
    red = (v.rgb[..., 0] > 150) & (v.rgb[..., 1] < 80) & valid
    pts = xyz[red]
    assert len(pts) > 5
    inside = np.all(np.abs(pts - [0.55, 0.05, TABLE_TOP_Z + HALF]) < HALF + 0.01, axis=1)
    assert inside.mean() > 0.95


def test_wrist_camera_rides_on_the_hand(scene):
    r = CameraRenderer(scene.model, ["wrist"], 32, 32)
    before = r.render(scene.data)["wrist"].extrinsics
    q = scene.arm_q()
    q[0] += 0.3
    scene.data.qpos[scene.arm_qpos] = q
    scene.forward()
    after = r.render(scene.data)["wrist"].extrinsics
    r.close()
    assert np.linalg.norm(after[:3, 3] - before[:3, 3]) > 0.05
    # looking along the fingers: camera z is the grip site's z
    R_site = scene.data.site_xmat[scene.grip_site].reshape(3, 3)
    assert after[:3, 2] @ R_site[:, 2] > 0.99
    scene.reset_robot()


def test_perturbed_cameras_move_and_keep_calibration_consistent(scene):
    specs = perturb_cameras(DEFAULT_CAMERAS, np.random.default_rng(0), 0.05, 0.03)
    assert specs[3] == DEFAULT_CAMERAS[3]  # the wrist camera is rigidly mounted
    for s in specs:
        set_camera_pose(scene.model, s)
    scene.forward()
    r = CameraRenderer(scene.model, ["front"], 96, 96)
    v = r.render(scene.data)["front"]
    r.close()
    assert np.allclose(v.extrinsics[:3, 3], specs[0].eye, atol=1e-6)
    top = np.array([0.55, 0.05, TABLE_TOP_Z + 2 * HALF])
    uv, _ = project_points(top[None], v.intrinsics, v.extrinsics)
    xyz, valid = lift_depth(v.depth, v.intrinsics, v.extrinsics)
    u, row = int(round(uv[0, 0])), int(round(uv[0, 1]))
    assert valid[row, u] and np.linalg.norm(xyz[row, u] - top) < 0.01
    for s in DEFAULT_CAMERAS:
        set_camera_pose(scene.model, s)
