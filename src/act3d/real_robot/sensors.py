"""Real RGB-D sensors to :class:`~act3d.types.CameraObservation`: depth units, hand-eye extrinsics, cropping
to the model's aspect ratio (:func:`act3d.views.fit_view`), and the check that a scene lies inside the workspace
a model was trained on.

Conventions (as everywhere in act3d, see :mod:`act3d.geometry`): depth in metres along the camera z axis,
0 / non-finite = invalid; intrinsics (3, 3) in pixels with pixel centres at integers; extrinsics (4, 4)
T_world_camera with OpenCV camera axes (x right, y down, z forward); quaternions xyzw; the world frame is
the robot base frame the end-effector pose is given in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from act3d import geometry
from act3d.errors import FieldError, OutOfWorkspaceError
from act3d.types import CameraObservation, Observation
from act3d.views import check_view

#: Depth units a sensor may deliver: uint16 millimetres (Azure Kinect, RealSense at 1 mm scale) or float metres.
DEPTH_UNITS = ("mm", "m")


def depth_to_metres(depth: np.ndarray, unit: str, field: str = "depth") -> np.ndarray:
    """(H, W) depth in ``unit`` -> (H, W) float32 metres (0 / non-finite stays invalid).

    ``"mm"``: uint16 millimetres (0 = no return). ``"m"``: float32 / float64 metres.
    """
    depth = np.asarray(depth)
    if unit not in DEPTH_UNITS:
        raise FieldError(f"{field}_unit", f"expected one of {DEPTH_UNITS}, got {unit!r}")
    if depth.ndim != 2:
        raise FieldError(field, f"expected an (H, W) image, got shape {depth.shape}")
    if unit == "mm":
        if depth.dtype != np.uint16:
            raise FieldError(field, f"unit 'mm' needs uint16 millimetres, got {depth.dtype}")
        return depth.astype(np.float32) / np.float32(1000.0)
    if depth.dtype not in (np.float32, np.float64):
        raise FieldError(field, f"unit 'm' needs float32 or float64 metres, got {depth.dtype}")
    return depth.astype(np.float32, copy=False)


def depth_to_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) float metres -> (H, W) uint16 millimetres, rounded; invalid or beyond 65.535 m -> 0.
    Half the bytes of float32 on the wire, 0.5 mm quantisation."""
    mm = np.rint(np.asarray(depth_m, dtype=np.float32) * np.float32(1000.0))
    return np.where((mm > 0) & (mm <= 65535), mm, 0).astype(np.uint16)  # NaN compares False -> 0


def transform_from_translation_quat(translation: Sequence[float], quat_xyzw: Sequence[float],
                                    field: str = "extrinsics") -> np.ndarray:
    """A hand-eye calibration result (translation (3,) metres, rotation quaternion (4,) xyzw) -> (4, 4).

    The quaternion must be unit to 1e-2 (a calibration tool prints one); it is then renormalised.
    Quaternion order is x, y, z, w: tools printing w first (e.g. some ROS wrappers' ``w x y z``) must be reordered.
    """
    t = np.asarray(translation, dtype=np.float64)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise FieldError(f"{field}.translation", f"expected 3 finite numbers (metres), got {t.tolist()}")
    if q.shape != (4,) or not geometry.is_unit_quat(q, atol=1e-2):
        raise FieldError(f"{field}.quat", f"expected a unit quaternion (x, y, z, w), got {q.tolist()}")
    return geometry.make_transform(t, geometry.quat_normalize(q))


def wrist_camera_extrinsics(ee_position: Sequence[float], ee_quat: Sequence[float],
                            T_ee_camera: np.ndarray) -> np.ndarray:
    """Eye-in-hand: T_world_camera (4, 4) = T_world_ee (from the current end-effector pose, xyzw) @ T_ee_camera
    (the hand-eye result). Eye-to-hand (a fixed camera) needs no composition: its result is T_world_camera."""
    T_ee_camera = np.asarray(T_ee_camera, dtype=np.float64)
    if not geometry.is_rigid_transform(T_ee_camera):
        raise FieldError("T_ee_camera", "not a rigid (4, 4) transform")
    return transform_from_translation_quat(ee_position, ee_quat, field="ee_pose") @ T_ee_camera


def camera_view(rgb: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray,
                depth_unit: str = "m", name: str = "camera") -> CameraObservation:
    """One sensor frame -> a validated :class:`CameraObservation` (depth converted to float32 metres).

    rgb: (H, W, 3) uint8 (registered to depth: same size, same pixels). depth: (H, W) in ``depth_unit``.
    intrinsics: (3, 3) pixels of this resolution. extrinsics: (4, 4) T_world_camera, OpenCV axes.
    Errors name the field as ``cameras[name].<field>``.
    """
    field = f"cameras[{name!r}]"
    view = CameraObservation(
        rgb=np.asarray(rgb),
        depth=depth_to_metres(depth, depth_unit, f"{field}.depth"),
        intrinsics=np.asarray(intrinsics, dtype=np.float64),
        extrinsics=np.asarray(extrinsics, dtype=np.float64),
    )
    return check_view(view, field)  # FieldError "cameras['name'].<field>: ..."


@dataclass(frozen=True)
class WorkspaceCheck:
    """Limits for :func:`check_workspace`. lower / upper: (3,) metres, the model's workspace box.
    ee_margin: how far (metres) the end effector may be outside the box. min_inside_fraction: the least
    fraction of valid lifted points (all cameras together) that must fall inside the box."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    ee_margin: float = 0.1
    min_inside_fraction: float = 0.1

    def __post_init__(self):
        lo, hi = np.asarray(self.lower, dtype=np.float64), np.asarray(self.upper, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise FieldError("workspace", f"expected lower < upper, 3 numbers each, got {self.lower} .. {self.upper}")
        if not self.ee_margin >= 0:
            raise FieldError("ee_margin", f"expected metres >= 0, got {self.ee_margin}")
        if not 0 <= self.min_inside_fraction <= 1:
            raise FieldError("min_inside_fraction", f"expected a fraction in [0, 1], got {self.min_inside_fraction}")


def check_workspace(obs: Observation, limits: WorkspaceCheck) -> float:
    """Raise :class:`OutOfWorkspaceError` when ``obs`` lies outside the model's workspace; return the fraction
    of valid points inside it. Catches wrong depth units, uncalibrated or inverted extrinsics and a robot
    base frame that is not the one the model was trained in, before they become a confident wrong keypose."""
    lo, hi = np.asarray(limits.lower, dtype=np.float64), np.asarray(limits.upper, dtype=np.float64)
    box = f"[{', '.join(f'{v:.2f}' for v in lo)}] .. [{', '.join(f'{v:.2f}' for v in hi)}] m"
    ee = np.asarray(obs.ee_position, dtype=np.float64)
    if ee.shape != (3,) or not np.all(np.isfinite(ee)):
        raise FieldError("ee_position", f"expected 3 finite numbers, got {ee.tolist()}")
    if np.any(ee < lo - limits.ee_margin) or np.any(ee > hi + limits.ee_margin):
        raise OutOfWorkspaceError(
            "ee_position", f"{np.round(ee, 3).tolist()} lies outside the model's workspace {box} "
            f"(margin {limits.ee_margin} m): is it in the robot base frame, in metres?")
    valid = inside = 0
    for view in obs.cameras.values():
        points, mask = geometry.lift_depth(view.depth, view.intrinsics, view.extrinsics)
        p = points[mask]
        valid += len(p)
        inside += int(np.count_nonzero(np.all((p >= lo) & (p <= hi), axis=1)))
    if valid == 0:
        raise OutOfWorkspaceError("cameras", "no valid depth in any camera (all zero or non-finite)")
    fraction = inside / valid
    if fraction < limits.min_inside_fraction:
        raise OutOfWorkspaceError(
            "cameras", f"only {fraction:.1%} of the valid depth points lie inside the model's workspace {box} "
            f"(need {limits.min_inside_fraction:.0%}): check the depth unit and the extrinsics "
            "(T_world_camera, camera to robot base)")
    return fraction
