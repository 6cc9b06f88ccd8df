"""Real-sensor inputs: depth units, hand-eye extrinsics, crop / resize with intrinsics, workspace checks."""

from __future__ import annotations

import numpy as np
import pytest

from act3d import geometry
from act3d.errors import FieldError, ObservationError, OutOfWorkspaceError
from act3d.real_robot.sensors import (
    WorkspaceCheck,
    camera_view,
    check_workspace,
    depth_to_metres,
    depth_to_millimetres,
    transform_from_translation_quat,
    wrist_camera_extrinsics,
)
from act3d.types import CameraObservation, Observation
from act3d.views import crop_view, fit_view

WORKSPACE = WorkspaceCheck((-0.3, -0.5, -0.2), (0.9, 0.5, 0.6))


def kinect_like_view(H: int = 72, W: int = 128, marker=(0.55, 0.12, 0.0)) -> CameraObservation:
    """A wide (H x W) camera over a floor z = 0; a 5 cm red square around ``marker`` on the floor."""
    K = np.array([[0.9 * W, 0, (W - 1) / 2], [0, 0.9 * W, (H - 1) / 2], [0, 0, 1]])
    T = geometry.look_at((1.2, 0.0, 0.8), (0.5, 0.0, 0.0))
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1) @ T[:3, :3].T
    t = -T[2, 3] / rays[..., 2]
    hit = T[:3, 3] + t[..., None] * rays
    rgb = np.full((H, W, 3), 120, np.uint8)
    rgb[np.all(np.abs(hit[..., :2] - np.asarray(marker)[:2]) < 0.025, axis=-1)] = (220, 20, 20)
    return CameraObservation(rgb=rgb, depth=t.astype(np.float32), intrinsics=K, extrinsics=T)


def test_depth_units_convert_to_float_metres_and_reject_mismatched_dtypes():
    mm = np.array([[0, 1000], [1234, 65535]], np.uint16)
    m = depth_to_metres(mm, "mm")
    assert m.dtype == np.float32 and m[0, 0] == 0 and m[0, 1] == 1.0 and abs(m[1, 0] - 1.234) < 1e-6
    assert depth_to_metres(m.astype(np.float64), "m").dtype == np.float32
    with pytest.raises(FieldError, match=r"cameras\['front'\]\.depth: unit 'mm' needs uint16"):
        depth_to_metres(m, "mm", field="cameras['front'].depth")
    with pytest.raises(FieldError, match="unit 'm' needs float32 or float64"):
        depth_to_metres(mm, "m")
    with pytest.raises(FieldError, match=r"depth_unit: expected one of \('mm', 'm'\), got 'cm'"):
        depth_to_metres(mm, "cm")
    back = depth_to_millimetres(np.array([[0.0, np.nan], [1.2344, 70.0]], np.float32))
    assert back.dtype == np.uint16 and back.tolist() == [[0, 0], [1234, 0]]  # invalid / out of range -> 0


def test_hand_eye_translation_quaternion_gives_the_transform_and_wrist_composition():
    q = geometry.quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    T = transform_from_translation_quat([0.1, 0.2, 0.3], q)
    np.testing.assert_allclose(T, geometry.make_transform([0.1, 0.2, 0.3], q))
    with pytest.raises(FieldError, match=r"extrinsics\.quat: expected a unit quaternion \(x, y, z, w\)"):
        transform_from_translation_quat([0, 0, 0], [0, 0, 0, 2.0])
    with pytest.raises(FieldError, match=r"extrinsics\.translation"):
        transform_from_translation_quat([0, np.nan, 0], q)
    # eye-in-hand: a camera 5 cm along the gripper's z axis, gripper yawed 90 degrees at (0.4, 0, 0.3)
    T_ee_cam = transform_from_translation_quat([0, 0, 0.05], [0, 0, 0, 1])
    T_wc = wrist_camera_extrinsics([0.4, 0.0, 0.3], q, T_ee_cam)
    np.testing.assert_allclose(T_wc[:3, 3], [0.4, 0.0, 0.35], atol=1e-12)
    np.testing.assert_allclose(T_wc[:3, :3], geometry.quat_to_matrix(q), atol=1e-12)


def test_camera_view_validates_and_names_the_camera_field():
    v = kinect_like_view()
    ok = camera_view(v.rgb, depth_to_millimetres(v.depth), v.intrinsics, v.extrinsics, "mm", name="kinect")
    assert ok.depth.dtype == np.float32 and np.abs(ok.depth - v.depth).max() < 6e-4
    with pytest.raises(ObservationError, match=r"cameras\['kinect'\]\.rgb: expected \(H, W, 3\) uint8"):
        camera_view(v.rgb.astype(np.float32), v.depth, v.intrinsics, v.extrinsics, name="kinect")
    with pytest.raises(ObservationError, match=r"cameras\['kinect'\]\.extrinsics"):
        camera_view(v.rgb, v.depth, v.intrinsics, v.extrinsics * 2, name="kinect")


@pytest.mark.parametrize("mode", ["crop", "resize"])
def test_fit_view_keeps_every_pixel_on_its_ray(mode):
    """A floor marker projects, with the new intrinsics, onto the marker's pixels in the new image; lifted
    floor points stay on the floor."""
    marker = np.array([0.55, 0.12, 0.0])
    view = kinect_like_view(marker=marker)
    out = fit_view(view, (32, 32), mode)
    assert out.rgb.shape == (32, 32, 3) and out.depth.shape == (32, 32)
    uv, _ = geometry.project_points(marker[None], out.intrinsics, out.extrinsics)
    u, v = np.round(uv[0]).astype(int)
    assert out.rgb[v, u, 0] > 150 and out.rgb[v, u, 1] < 100  # red
    xyz, valid = geometry.lift_depth(out.depth, out.intrinsics, out.extrinsics)
    assert valid.all() and np.abs(xyz[..., 2]).max() < 0.03  # nearest depth: within a source pixel's ray spread
    if mode == "crop":  # square pixels stay square
        assert abs(out.intrinsics[0, 0] - out.intrinsics[1, 1]) < 1e-9


def test_crop_view_shifts_the_principal_point_and_rejects_boxes_outside():
    view = kinect_like_view()
    c = crop_view(view, 10, 20, 40, 50)
    assert c.rgb.shape == (40, 50, 3)
    np.testing.assert_allclose(c.intrinsics[:2, 2], view.intrinsics[:2, 2] - [20, 10])
    with pytest.raises(FieldError, match="crop: box"):
        crop_view(view, 0, 100, 72, 50)


def _obs(view: CameraObservation, ee=(0.4, 0.0, 0.3)) -> Observation:
    return Observation({"front": view}, "go", np.asarray(ee, float), np.array([0, 0, 0, 1.0]), 1.0)


def test_workspace_check_passes_a_scene_in_the_box_and_names_what_lies_outside():
    view = kinect_like_view()
    assert check_workspace(_obs(view), WORKSPACE) > 0.5
    with pytest.raises(OutOfWorkspaceError, match=r"ee_position: \[1.5, 0.0, 0.3\] lies outside the model's "
                                                   r"workspace \[-0.30, -0.50, -0.20\] \.\. \[0.90, 0.50, 0.60\] m"):
        check_workspace(_obs(view, ee=(1.5, 0.0, 0.3)), WORKSPACE)
    mm_as_m = CameraObservation(view.rgb, view.depth * 1000, view.intrinsics, view.extrinsics)  # unit mistake
    with pytest.raises(OutOfWorkspaceError, match=r"cameras: only 0\.0% of the valid depth points"):
        check_workspace(_obs(mm_as_m), WORKSPACE)
    inverted = CameraObservation(view.rgb, view.depth, view.intrinsics, geometry.invert_transform(view.extrinsics))
    with pytest.raises(OutOfWorkspaceError, match="check the depth unit and the extrinsics"):
        check_workspace(_obs(inverted), WORKSPACE)
    empty = CameraObservation(view.rgb, np.zeros_like(view.depth), view.intrinsics, view.extrinsics)
    with pytest.raises(OutOfWorkspaceError, match="cameras: no valid depth"):
        check_workspace(_obs(empty), WORKSPACE)
    assert check_workspace(_obs(view, ee=(1.5, 0, 0.3)), WorkspaceCheck(WORKSPACE.lower, WORKSPACE.upper, 1.0)) > 0
    with pytest.raises(FieldError, match="min_inside_fraction"):
        WorkspaceCheck(WORKSPACE.lower, WORKSPACE.upper, min_inside_fraction=2.0)
