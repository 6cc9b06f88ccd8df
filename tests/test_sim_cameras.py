"""Cameras: calibration in the project's conventions, checked against the simulator's own geometry."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("robosuite")

from act3d.geometry import is_rigid_transform, lift_depth, project_points  # noqa: E402
from act3d.sim.world.cameras import (  # noqa: E402
    CAMERA_NAMES,
    DEFAULT_CAMERAS,
    SWING_AXIS_XY,
    CameraRenderer,
    perturb_cameras,
    set_camera_pose,
    swing_cameras,
)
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


def _front_view(scene, specs):
    """The front camera's view with the cameras at ``specs`` (the default poses restored after)."""
    for s in specs:
        set_camera_pose(scene.model, s)
    scene.forward()
    r = CameraRenderer(scene.model, ["front"], 96, 96)
    v = r.render(scene.data)["front"]
    r.close()
    for s in DEFAULT_CAMERAS:
        set_camera_pose(scene.model, s)
    scene.forward()
    return v


def _lifts_the_block_top(v) -> bool:
    """The pixel at the projection of the block's top-face centre lifts back to that point (1 cm)."""
    top = np.array([0.55, 0.05, TABLE_TOP_Z + 2 * HALF])
    uv, z = project_points(top[None], v.intrinsics, v.extrinsics)
    u, row = int(round(uv[0, 0])), int(round(uv[0, 1]))
    xyz, valid = lift_depth(v.depth, v.intrinsics, v.extrinsics)
    return bool(z[0] > 0 and 0 <= u < 96 and 0 <= row < 96 and valid[row, u]
                and np.linalg.norm(xyz[row, u] - top) < 0.01)


def test_perturbed_cameras_move_and_keep_calibration_consistent(scene):
    specs = perturb_cameras(DEFAULT_CAMERAS, np.random.default_rng(0), 0.05, 0.03)
    assert specs[3] == DEFAULT_CAMERAS[3]  # the wrist camera is rigidly mounted
    v = _front_view(scene, specs)
    assert np.allclose(v.extrinsics[:3, 3], specs[0].eye, atol=1e-6)
    assert _lifts_the_block_top(v)


def _turn_about_axis(point) -> float:
    """Angle (degrees) of ``point``'s horizontal offset from the swing axis."""
    dx, dy = np.asarray(point[:2]) - np.asarray(SWING_AXIS_XY)
    return float(np.degrees(np.arctan2(dy, dx)))


@pytest.mark.parametrize("degrees,lift", [(30.0, 0.05), (45.0, 0.0), (10.0, -0.02)])
def test_swung_cameras_turn_about_the_workspace_axis_and_keep_looking_at_it(degrees, lift):
    specs = swing_cameras(DEFAULT_CAMERAS, np.random.default_rng(3), degrees, lift)
    assert specs[3] == DEFAULT_CAMERAS[3]  # the wrist camera is mounted on the hand: unchanged
    for old, new in zip(DEFAULT_CAMERAS[:3], specs[:3], strict=True):
        turned = (_turn_about_axis(new.eye) - _turn_about_axis(old.eye) + 180) % 360 - 180
        assert np.isclose(abs(turned), degrees, atol=1e-6), (old.name, turned)
        radius = lambda p: np.linalg.norm(np.asarray(p[:2]) - SWING_AXIS_XY)  # noqa: E731
        assert np.isclose(radius(new.eye), radius(old.eye)) and np.isclose(new.eye[2], old.eye[2] + lift)
        assert np.isclose(new.target[2], old.target[2])  # the look-at point stays at table height
        # the optical axis still passes within 6 cm of the axis point at the target's height
        eye, target = np.array(new.eye), np.array(new.target)
        ray = (target - eye) / np.linalg.norm(target - eye)
        centre = np.array([*SWING_AXIS_XY, target[2]])
        assert np.linalg.norm(np.cross(centre - eye, ray)) < 0.06
    signs = {np.sign((_turn_about_axis(n.eye) - _turn_about_axis(o.eye) + 180) % 360 - 180)
             for seed in range(12) for o, n in zip(DEFAULT_CAMERAS[:3], swing_cameras(
                 DEFAULT_CAMERAS, np.random.default_rng(seed), degrees, lift)[:3], strict=True)}
    assert signs == {-1.0, 1.0}  # both directions occur
    assert swing_cameras(DEFAULT_CAMERAS, np.random.default_rng(3), degrees, lift) == specs  # seeded


class _Draws:
    """A stand-in for a numpy Generator whose ``random()`` returns ``value`` (< 0.5: +degrees, else -degrees)."""

    def __init__(self, value: float):
        self.value = value

    def random(self) -> float:
        return self.value


@pytest.mark.parametrize("draw", [0.2, 0.8])
def test_a_swung_camera_still_lifts_the_block_where_it_is(scene, draw):
    """Depth from the swung front camera (either way) lifts to the same world points: the 3D scene does not move
    with the camera."""
    specs = swing_cameras(DEFAULT_CAMERAS, _Draws(draw), 40.0, 0.05)
    v = _front_view(scene, specs)
    assert np.allclose(v.extrinsics[:3, 3], specs[0].eye, atol=1e-6)
    assert _lifts_the_block_top(v)
    xyz, valid = lift_depth(v.depth, v.intrinsics, v.extrinsics)
    red = (v.rgb[..., 0] > 150) & (v.rgb[..., 1] < 80) & valid
    inside = np.all(np.abs(xyz[red] - [0.55, 0.05, TABLE_TOP_Z + HALF]) < HALF + 0.01, axis=1)
    assert red.sum() > 5 and inside.mean() > 0.95


def test_camera_swing_moves_the_cameras_of_the_same_episode():
    """--camera-swing: the objects are placed exactly as without it (the signs have their own random stream);
    only the fixed cameras move; a bad value is refused naming the field."""
    from act3d.errors import ConfigError
    from act3d.sim.env import EnvConfig, SimEnv

    plain, swung = SimEnv("push_button", EnvConfig(image_size=32)), SimEnv("push_button", EnvConfig(
        image_size=32, camera_swing=30.0, camera_lift=0.05))
    try:
        a, b = plain.reset(1_000_007, 0), swung.reset(1_000_007, 0)
        assert np.array_equal(plain.scene.data.qpos, swung.scene.data.qpos)
        assert a.instruction == b.instruction
        for name in ("front", "left_shoulder", "right_shoulder"):
            moved = b.cameras[name].extrinsics[:3, 3] - a.cameras[name].extrinsics[:3, 3]
            assert np.linalg.norm(moved[:2]) > 0.1 and np.isclose(moved[2], 0.05, atol=1e-6), name
        assert np.allclose(a.cameras["wrist"].extrinsics, b.cameras["wrist"].extrinsics)
    finally:
        plain.close()
        swung.close()
    for field, value in (("camera_swing", -5.0), ("camera_swing", float("nan")), ("camera_lift", 3.0)):
        with pytest.raises(ConfigError, match=field):
            EnvConfig(**{field: value})
