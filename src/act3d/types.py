"""Plain data types shared by data, simulation, policy and server: what a robot observes, what it
is told to do next. Conventions (units, quaternion order, camera frames) are in :mod:`act3d.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class CameraObservation:
    """One calibrated RGB-D view.

    rgb: (H, W, 3) uint8. depth: (H, W) float32 metres, 0 / non-finite = invalid.
    intrinsics: (3, 3) pixels. extrinsics: (4, 4) T_world_camera, OpenCV camera axes.
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    extrinsics: np.ndarray


@dataclass
class Observation:
    """Everything the policy gets at one decision point.

    cameras: name -> view (names as in RLBench: front, left_shoulder, right_shoulder, wrist).
    ee_position: (3,) metres, world frame. ee_quat: (4,) xyzw. gripper_open: 1.0 open, 0.0 closed.
    """

    cameras: dict[str, CameraObservation]
    instruction: str
    ee_position: np.ndarray
    ee_quat: np.ndarray
    gripper_open: float


@dataclass
class Keypose:
    """The next end-effector keypose: where to go and how.

    position: (3,) metres, world frame. quat: (4,) xyzw unit. gripper_open: True = open.
    ignore_collisions: True lets the motion planner accept contacts while reaching it.
    info: free-form extras (e.g. a policy's per-stage ghost points, timing).
    """

    position: np.ndarray
    quat: np.ndarray
    gripper_open: bool
    ignore_collisions: bool = False
    info: dict = field(default_factory=dict)

    def as_vector(self) -> np.ndarray:
        """(9,) float64: position (3), quat xyzw (4), gripper_open, ignore_collisions."""
        return np.concatenate(
            [
                np.asarray(self.position, dtype=np.float64),
                np.asarray(self.quat, dtype=np.float64),
                [float(self.gripper_open), float(self.ignore_collisions)],
            ]
        )
