import numpy as np
import pytest

from act3d import geometry as g


def random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_order_conversion_round_trip_and_identity():
    q = random_quats(10)
    assert np.allclose(g.quat_wxyz_to_xyzw(g.quat_xyzw_to_wxyz(q)), q)
    # identity is w=1: last in xyzw, first in wxyz
    assert np.allclose(g.quat_xyzw_to_wxyz([0, 0, 0, 1]), [1, 0, 0, 0])


def test_matrix_round_trip_and_sign_canonical():
    q = random_quats(50)
    back = g.matrix_to_quat(g.quat_to_matrix(q))
    assert np.all(g.quat_angle(q, back) < 1e-6)
    assert np.all(back[:, 3] >= 0)


def test_multiply_matches_matrix_product():
    a, b = random_quats(20, 1), random_quats(20, 2)
    Rab = g.quat_to_matrix(g.quat_multiply(a, b))
    assert np.allclose(Rab, g.quat_to_matrix(a) @ g.quat_to_matrix(b), atol=1e-9)


def test_yaw_quat_rotates_x_to_y():
    R = g.quat_to_matrix(g.yaw_quat(np.pi / 2))
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_quat_angle_sign_invariant():
    q = random_quats(5)
    assert np.allclose(g.quat_angle(q, -q), 0, atol=1e-6)


def test_zero_quaternion_rejected():
    with pytest.raises(ValueError, match="zero norm"):
        g.quat_normalize(np.zeros(4))


def test_transform_inverse_and_rigidity():
    T = g.make_transform([0.1, -0.2, 0.3], random_quats(1)[0])
    assert g.is_rigid_transform(T)
    assert np.allclose(T @ g.invert_transform(T), np.eye(4))
    bad = T.copy()
    bad[:3, :3] *= 1.1
    assert not g.is_rigid_transform(bad)


def test_lift_then_project_recovers_known_point():
    K = g.intrinsics_from_fovy(60, 64, 48)
    T = g.look_at(eye=[1.0, 0.0, 1.0], target=[0.0, 0.0, 0.0])
    point = np.array([0.05, 0.02, 0.03])
    uv, z = g.project_points(point[None], K, T)
    assert z[0] > 0
    u, v = np.round(uv[0]).astype(int)
    depth = np.zeros((48, 64), np.float32)
    # a fronto-parallel patch at the point's depth: the lifted pixel at (v, u) must be ~ the point
    depth[:] = z[0]
    xyz, valid = g.lift_depth(depth, K, T)
    assert valid.all()
    # pixel rounding moves the point by at most half a pixel at that depth
    half_pixel = 0.5 * z[0] / K[0, 0] * np.sqrt(2)
    assert np.linalg.norm(xyz[v, u] - point) <= half_pixel + 1e-6


def test_lift_masks_invalid_depth():
    K = g.intrinsics_from_fovy(60, 8, 8)
    depth = np.ones((8, 8), np.float32)
    depth[0, 0] = 0
    depth[1, 1] = np.nan
    depth[2, 2] = np.inf
    xyz, valid = g.lift_depth(depth, K, np.eye(4))
    assert valid.sum() == 61
    assert not valid[0, 0] and not valid[1, 1] and not valid[2, 2]
    assert np.all(np.isfinite(xyz))


def test_look_at_is_opencv():
    T = g.look_at(eye=[0, 0, 0], target=[1, 0, 0])
    assert np.allclose(T[:3, 2], [1, 0, 0])  # z forward
    assert np.allclose(T[:3, 0], [0, -1, 0])  # x right
    assert np.allclose(T[:3, 1], [0, 0, -1])  # y down
