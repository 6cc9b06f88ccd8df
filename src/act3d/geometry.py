"""The project's geometric conventions, in one place.

- Units: metres and radians. World frame = robot base frame.
- Quaternions: (x, y, z, w), scalar last, unit norm. Convert at the edges with
  :func:`quat_wxyz_to_xyzw` / :func:`quat_xyzw_to_wxyz`, never ad hoc.
- Cameras: intrinsics ``K`` (3, 3) in pixels; extrinsics ``T_world_camera`` (4, 4), camera-to-world,
  OpenCV camera axes (x right, y down, z forward). Depth: float32 metres, 0 or non-finite = invalid.

All functions take numpy arrays and broadcast over leading dimensions.
"""

from __future__ import annotations

import numpy as np

# ----------------------------------------------------------------------------------------------
# Quaternions (x, y, z, w)
# ----------------------------------------------------------------------------------------------


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """(..., 4) scalar-last -> scalar-first (MuJoCo / robosuite internals)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """(..., 4) scalar-first -> scalar-last (this project, RLBench)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> unit quaternion with w >= 0 (a canonical sign; q and -q are the same rotation)."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("quaternion has zero norm")
    q = q / n
    return np.where(q[..., 3:4] < 0, -q, q)


def is_unit_quat(q: np.ndarray, atol: float = 1e-3) -> bool:
    """True when every (..., 4) quaternion has norm 1 within ``atol``."""
    q = np.asarray(q, dtype=np.float64)
    return bool(np.all(np.isfinite(q)) and np.all(np.abs(np.linalg.norm(q, axis=-1) - 1) <= atol))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (..., 4) xyzw quaternions (apply b first, then a)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit (..., 4) xyzw quaternion."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (radians, in [0, pi]) between unit quaternions a and b, sign-invariant."""
    a = quat_normalize(a)
    b = quat_normalize(b)
    dot = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    return 2.0 * np.arccos(dot)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw unit quaternion -> (..., 3, 3) rotation matrix."""
    q = quat_normalize(q)
    x, y, z, w = np.moveaxis(q, -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrix -> (..., 4) xyzw unit quaternion with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    for i, r in enumerate(m):
        tr = np.trace(r)
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
        elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            out[i] = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
        elif r[1, 1] > r[2, 2]:
            s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            out[i] = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            out[i] = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    return quat_normalize(out).reshape(R.shape[:-2] + (4,))


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation of ``angle`` radians about unit ``axis`` (..., 3) -> (..., 4) xyzw."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1)


def yaw_quat(yaw: float) -> np.ndarray:
    """Rotation about the world z axis by ``yaw`` radians, (4,) xyzw."""
    return quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)


# ----------------------------------------------------------------------------------------------
# Rigid transforms (4, 4)
# ----------------------------------------------------------------------------------------------


def make_transform(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """Position (3,) + orientation (4,) xyzw -> (4, 4) homogeneous transform."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(quat_xyzw)
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a (..., 4, 4) rigid transform."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def is_rigid_transform(T: np.ndarray, atol: float = 1e-4) -> bool:
    """True when every (..., 4, 4) matrix is finite, has a rotation block and a [0 0 0 1] last row."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[..., :3, :3]
    eye = np.eye(3)
    orthonormal = np.allclose(np.einsum("...ji,...jk->...ik", R, R), eye, atol=atol)
    proper = np.allclose(np.linalg.det(R), 1.0, atol=atol)
    last_row = np.allclose(T[..., 3, :], [0, 0, 0, 1], atol=atol)
    return bool(orthonormal and proper and last_row)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (..., 3) points."""
    T = np.asarray(T, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


# ----------------------------------------------------------------------------------------------
# Cameras
# ----------------------------------------------------------------------------------------------


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole K (3, 3) for a vertical field of view in degrees, square pixels, centred principal point."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def valid_depth_mask(depth: np.ndarray) -> np.ndarray:
    """(..., H, W) bool: depth is finite and positive."""
    depth = np.asarray(depth)
    return np.isfinite(depth) & (depth > 0)


def lift_depth(
    depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel world xyz from a depth image.

    Args:
        depth: (H, W) metres along the camera z axis; 0 / non-finite = invalid.
        K: (3, 3) intrinsics in pixels. T_world_camera: (4, 4) camera-to-world, OpenCV axes.
    Returns:
        xyz: (H, W, 3) float32 world coordinates in metres (0 where invalid); valid: (H, W) bool.
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    valid = valid_depth_mask(depth)
    d = np.where(valid, depth, 0.0)
    H, W = depth.shape
    v, u = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    K = np.asarray(K, dtype=np.float64)
    x = (u - K[0, 2]) / K[0, 0] * d
    y = (v - K[1, 2]) / K[1, 1] * d
    cam = np.stack([x, y, d], axis=-1)
    world = transform_points(T_world_camera, cam)
    world[~valid] = 0.0
    return world.astype(np.float32), valid


def project_points(
    points_world: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) world points to pixels.

    Returns:
        uv: (N, 2) pixel coordinates (u = column, v = row; pixel centres at integers);
        depth: (N,) metres along the camera z axis (<= 0 means behind the camera).
    """
    cam = transform_points(invert_transform(T_world_camera), points_world)
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = cam[..., :2] / z[..., None]
    K = np.asarray(K, dtype=np.float64)
    uv = uv * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
    return uv, z


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera (4, 4) for an OpenCV camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-8:  # looking along up: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T
