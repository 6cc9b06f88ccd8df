"""Input checks for the visualisation entry points (numpy only: no model import). Views are checked by
the one view validator (:mod:`act3d.views`, :class:`~act3d.errors.FieldError`); keyposes, ghost points and
boxes raise :class:`~act3d.errors.VizError`. Every message names the offending field."""

from __future__ import annotations

import numpy as np

from act3d import geometry
from act3d.errors import VizError
from act3d.types import Keypose, Observation
from act3d.views import check_camera, check_rgb, check_view

__all__ = ["VizError", "check_bounds", "check_camera", "check_keypose", "check_observation", "check_position",
           "check_rgb", "check_stages", "check_view"]


def check_observation(obs: Observation, name: str = "observation") -> None:
    """Every camera view, the instruction and the proprioception of ``obs``."""
    if not isinstance(obs, Observation):
        raise VizError(f"{name}: expected an Observation, got {type(obs).__name__}")
    if not obs.cameras:
        raise VizError(f"{name}.cameras: empty")
    for cam, view in obs.cameras.items():
        check_view(view, f"{name}.cameras[{cam!r}]")
    if not isinstance(obs.instruction, str):
        raise VizError(f"{name}.instruction: expected a string, got {type(obs.instruction).__name__}")
    check_position(obs.ee_position, f"{name}.ee_position")
    q = np.asarray(obs.ee_quat, dtype=np.float64)
    if q.shape != (4,) or not geometry.is_unit_quat(q, atol=1e-2):
        raise VizError(f"{name}.ee_quat: expected a unit quaternion (x, y, z, w), got {q.tolist()}")


def check_position(position, name: str) -> np.ndarray:
    """(3,) finite float64 metres, or :class:`VizError`."""
    p = np.asarray(position, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise VizError(f"{name}: expected 3 finite numbers (metres), got {p.tolist()}")
    return p


def check_keypose(keypose: Keypose, name: str) -> None:
    """Position (3,) finite and quat (4,) unit xyzw."""
    if not isinstance(keypose, Keypose):
        raise VizError(f"{name}: expected a Keypose, got {type(keypose).__name__}")
    check_position(keypose.position, f"{name}.position")
    q = np.asarray(keypose.quat, dtype=np.float64)
    if q.shape != (4,) or not geometry.is_unit_quat(q, atol=1e-2):
        raise VizError(f"{name}.quat: expected a unit quaternion (x, y, z, w), got {q.tolist()}")


def check_stages(stages, name: str) -> list[dict]:
    """Per-stage ``{"ghost_points": (N, 3), "scores": (N,), "selected": (3,)}`` as float64 arrays."""
    if not isinstance(stages, list | tuple):
        raise VizError(f"{name}: expected a list of per-stage dicts, got {type(stages).__name__}")
    out = []
    for i, s in enumerate(stages):
        where = f"{name}[{i}]"
        if not isinstance(s, dict) or not {"ghost_points", "scores", "selected"} <= set(s):
            raise VizError(f"{where}: expected a dict with ghost_points, scores and selected")
        g = np.asarray(s["ghost_points"], dtype=np.float64)
        sc = np.asarray(s["scores"], dtype=np.float64)
        if g.ndim != 2 or g.shape[1] != 3 or g.shape[0] == 0:
            raise VizError(f"{where}['ghost_points']: expected (N, 3) with N > 0, got {g.shape}")
        if sc.shape != (g.shape[0],):
            raise VizError(f"{where}['scores']: expected ({g.shape[0]},), got {sc.shape}")
        out.append({"ghost_points": g, "scores": sc, "selected": check_position(s["selected"], f"{where}['selected']")})
    return out


def check_bounds(lower, upper, name: str = "workspace") -> tuple[np.ndarray, np.ndarray]:
    """Box corners (3,), (3,) metres with lower < upper, or :class:`VizError`."""
    lo = check_position(lower, f"{name} lower")
    hi = check_position(upper, f"{name} upper")
    if np.any(lo >= hi):
        raise VizError(f"{name}: lower {lo.tolist()} must be below upper {hi.tolist()} on every axis")
    return lo, hi
