"""A parallel-jaw gripper as a wireframe of line segments, posed by a keypose.

Gripper frame (robosuite / RLBench grip site): the origin is the grip point between the fingertips,
z points along the fingers (the approach direction), the fingers open along y.
"""

from __future__ import annotations

import numpy as np

from act3d import geometry

FINGER_LENGTH = 0.05  # metres, fingertip to palm
STEM_LENGTH = 0.05  # metres, palm to wrist
OPEN_WIDTH = 0.08  # metres between the fingers when open (Franka Panda)
CLOSED_WIDTH = 0.01  # drawn slightly apart so a closed gripper still reads as two fingers

#: names of the segments returned by :func:`gripper_segments`, in order.
SEGMENT_NAMES = ("palm", "left finger", "right finger", "approach axis")


def gripper_segments_local(gripper_open: bool, scale: float = 1.0) -> np.ndarray:
    """(4, 2, 3) segment end points in the gripper frame, metres: palm, two fingers, approach axis
    (wrist -> grip point)."""
    half = 0.5 * (OPEN_WIDTH if gripper_open else CLOSED_WIDTH)
    L, S = FINGER_LENGTH, STEM_LENGTH
    seg = np.array(
        [
            [[0.0, -half, -L], [0.0, half, -L]],
            [[0.0, -half, -L], [0.0, -half, 0.0]],
            [[0.0, half, -L], [0.0, half, 0.0]],
            [[0.0, 0.0, -L - S], [0.0, 0.0, 0.0]],
        ]
    )
    return seg * scale


def gripper_segments(position, quat, gripper_open: bool, scale: float = 1.0) -> np.ndarray:
    """(4, 2, 3) world-frame segments (metres) of a gripper at ``position`` (3,) with orientation
    ``quat`` (4,) xyzw; see :data:`SEGMENT_NAMES`. ``scale`` shrinks or grows the drawing."""
    position = np.asarray(position, dtype=np.float64)
    quat = np.asarray(quat, dtype=np.float64)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise ValueError(f"position: expected 3 finite numbers, got {position}")
    if quat.shape != (4,) or not geometry.is_unit_quat(quat, atol=1e-2):
        raise ValueError(f"quat: expected a unit quaternion (x, y, z, w), got {quat}")
    T = geometry.make_transform(position, quat)
    return geometry.transform_points(T, gripper_segments_local(gripper_open, scale))
