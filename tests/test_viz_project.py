"""act3d.viz.project and act3d.viz.gripper: markers land on the right pixels of a known camera,
points behind the camera are skipped, and malformed input is rejected by name."""

import numpy as np
import pytest

from act3d import geometry
from act3d.types import CameraObservation, Keypose, Observation
from act3d.viz.checks import VizError
from act3d.viz.gripper import CLOSED_WIDTH, FINGER_LENGTH, OPEN_WIDTH, gripper_segments
from act3d.viz.project import (
    PREDICTED_COLOUR,
    TRUE_COLOUR,
    Marker,
    annotate_frame,
    draw_markers,
    prediction_images,
    project_to_image,
)

H, W = 48, 64
K = np.array([[80.0, 0.0, 30.0], [0.0, 90.0, 22.0], [0.0, 0.0, 1.0]])  # fx != fy, off-centre principal point
T_WC = geometry.look_at((0.9, -0.6, 0.8), (0.3, 0.1, 0.05))
RED = (255, 0, 0)


def world_point(u: float, v: float, depth: float) -> np.ndarray:
    """The world point that the camera sees at pixel (u = column, v = row), by hand (not via geometry)."""
    cam = np.array([(u - K[0, 2]) / K[0, 0] * depth, (v - K[1, 2]) / K[1, 1] * depth, depth])
    return T_WC[:3, :3] @ cam + T_WC[:3, 3]


def colour_pixels(img: np.ndarray, colour) -> np.ndarray:
    """(M, 2) (row, col) of pixels of exactly ``colour``."""
    return np.argwhere(np.all(img == np.array(colour, np.uint8), axis=-1))


@pytest.mark.parametrize(("u", "v"), [(10, 7), (41, 30), (0, 0), (63, 47)])
def test_cross_is_centred_on_the_true_pixel(u, v):
    img = draw_markers(np.zeros((H, W, 3), np.uint8), K, T_WC, [Marker(world_point(u, v, 0.9), RED)])
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert tuple(img[v, u]) == RED  # u = column, v = row, pixel centres at integers
    if 3 <= u < W - 3 and 3 <= v < H - 3:  # whole cross inside: symmetric around the pixel
        assert np.allclose(colour_pixels(img, RED).mean(axis=0), [v, u])


def test_circle_and_scaled_image_keep_the_centre():
    p = world_point(20, 15, 1.3)
    img = draw_markers(np.zeros((H, W, 3), np.uint8), K, T_WC, [Marker(p, RED, "circle")])
    assert tuple(img[15, 20]) == (0, 0, 0)  # a ring: empty centre
    assert np.allclose(colour_pixels(img, RED).mean(axis=0), [15, 20], atol=0.25)
    big = draw_markers(np.zeros((H, W, 3), np.uint8), K, T_WC, [Marker(p, RED)], scale=3)
    assert big.shape == (3 * H, 3 * W, 3)
    assert tuple(big[3 * 15 + 1, 3 * 20 + 1]) == RED  # pixel (u, v) becomes the 3x3 block centred at 3u + 1
    assert np.allclose(colour_pixels(big, RED).mean(axis=0), [3 * 15 + 1, 3 * 20 + 1], atol=0.5)


def test_project_to_image_matches_hand_computation_and_flags_visibility():
    behind = 2 * T_WC[:3, 3] - world_point(30, 20, 1.0)  # mirrored through the camera centre: z < 0
    pts = np.stack([world_point(12.3, 40.6, 0.7), world_point(-3.0, 5.0, 1.0), behind])
    uv, visible = project_to_image(pts, K, T_WC, (H, W))
    assert np.allclose(uv[0], [12.3, 40.6]) and np.allclose(uv[1], [-3.0, 5.0])
    assert visible.tolist() == [True, False, False]


def test_points_behind_or_outside_the_camera_are_not_drawn():
    behind = 2 * T_WC[:3, 3] - world_point(30, 20, 1.0)
    outside = world_point(W + 10, 10, 1.0)
    blank = np.full((H, W, 3), 7, np.uint8)
    markers = [Marker(behind, RED, label="behind"), Marker(outside, TRUE_COLOUR, label="outside")]
    img = draw_markers(blank, K, T_WC, markers)
    assert np.array_equal(img, blank)
    with_legend = draw_markers(blank, K, T_WC, markers, legend=True)
    assert with_legend.shape[0] > H and np.array_equal(with_legend[:H], blank)  # legend below, image untouched


def test_annotate_frame_draws_the_target_and_gripper_without_touching_the_input():
    rgb = np.full((H, W, 3), 50, np.uint8)
    before = rgb.copy()
    target = world_point(32, 24, 0.8)
    plain = annotate_frame(rgb, K, T_WC, target, colour=RED)
    assert plain.shape == rgb.shape and plain.dtype == np.uint8 and tuple(plain[24, 32]) == RED
    assert np.array_equal(rgb, before)
    quat = geometry.matrix_to_quat(T_WC[:3, :3])  # gripper z along the camera's viewing direction
    with_gripper = annotate_frame(rgb, K, T_WC, target, quat, gripper_open=True, colour=RED, label="target")
    assert with_gripper.shape == rgb.shape  # video frames keep their size, label included
    assert len(colour_pixels(with_gripper, RED)) > len(colour_pixels(plain, RED))
    assert annotate_frame(rgb, K, T_WC, target, scale=2).shape == (2 * H, 2 * W, 3)


def test_prediction_images_show_predicted_and_true_positions_per_camera():
    view = CameraObservation(np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32), K, T_WC)
    obs = Observation({"front": view, "left": view}, "do it", np.zeros(3), np.array([0, 0, 0, 1.0]), 1.0)
    q = geometry.matrix_to_quat(T_WC[:3, :3])
    pred = Keypose(world_point(20, 20, 0.9), q, True)
    truth = Keypose(world_point(40, 30, 0.9), q, False)
    images = prediction_images(obs, pred, truth, min_size=96)
    assert set(images) == {"front", "left"}
    img = images["front"]
    assert img.shape[1] == 2 * W and img.shape[0] > 2 * H  # enlarged x2 to reach 96 px, legend band below
    c = round((20 + 0.5) * 2 - 0.5)  # where pixel 20 lands at scale 2
    assert tuple(img[c, c]) == PREDICTED_COLOUR  # the cross centre
    ring = colour_pixels(img[2 * 30 - 8: 2 * 30 + 9, 2 * 40 - 8: 2 * 40 + 9], TRUE_COLOUR) + [2 * 30 - 8, 2 * 40 - 8]
    assert np.allclose(ring.mean(axis=0), [2 * 30 + 0.5, 2 * 40 + 0.5], atol=1.0)

def test_gripper_geometry_follows_the_keypose():
    q = geometry.quat_from_axis_angle(np.array([1.0, 0, 0]), np.pi)  # fingers pointing down (-z)
    p = np.array([0.4, 0.1, 0.2])
    seg = gripper_segments(p, q, gripper_open=True)
    tips = seg[1:3, 1]  # finger segments end at the fingertips
    assert np.allclose(tips.mean(axis=0), p)  # the grip point lies between the fingertips
    assert np.isclose(np.linalg.norm(tips[0] - tips[1]), OPEN_WIDTH)
    assert np.allclose(seg[1, 0] - seg[1, 1], [0, 0, FINGER_LENGTH])  # palm above the tips: approach is -z
    closed = gripper_segments(p, q, gripper_open=False)
    assert np.isclose(np.linalg.norm(closed[1, 1] - closed[2, 1]), CLOSED_WIDTH)


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: draw_markers(np.zeros((H, W, 3)), K, T_WC, []), "rgb"),
        (lambda: draw_markers(np.zeros((H, W, 3), np.uint8), np.eye(2), T_WC, []), "intrinsics"),
        (lambda: draw_markers(np.zeros((H, W, 3), np.uint8), K, np.ones((4, 4)), []), "extrinsics"),
        (lambda: draw_markers(np.zeros((H, W, 3), np.uint8), K, T_WC, [Marker(np.zeros(2), RED)]), "position"),
        (lambda: draw_markers(np.zeros((H, W, 3), np.uint8), K, T_WC, [Marker(np.ones(3), RED, "star")]), "shape"),
        (lambda: draw_markers(np.zeros((H, W, 3), np.uint8), K, T_WC, [], scale=0), "scale"),
        (lambda: annotate_frame(np.zeros((H, W, 3), np.uint8), K, T_WC, np.ones(3), np.ones(4)), "quat"),
        (lambda: gripper_segments(np.full(3, np.nan), np.array([0, 0, 0, 1.0]), True), "position"),
    ],
)
def test_malformed_input_is_rejected_by_name(call, field):
    with pytest.raises(ValueError, match=field):
        call()


def test_viz_error_is_a_value_error():
    assert issubclass(VizError, ValueError)
