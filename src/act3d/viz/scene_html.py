"""The interactive page for one observation and one prediction: the lifted scene point cloud in
colour, the ghost points of every stage coloured by score, the point selected at each stage, the
predicted and true keyposes drawn as grippers, the workspace box and the instruction."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from act3d import geometry
from act3d.types import Keypose, Observation
from act3d.viz.checks import VizError, check_bounds, check_keypose, check_observation, check_stages
from act3d.viz.html import write_page
from act3d.viz.traces import box_trace, ghost_point_traces, gripper_traces, lift_views, point_cloud_trace, scene_layout

PREDICTED_COLOUR = "rgb(255,140,0)"  # the same as act3d.viz.project.PREDICTED_COLOUR
TRUE_COLOUR = "rgb(0,200,80)"
CURRENT_COLOUR = "rgb(120,120,255)"


def keypose_summary(predicted: Keypose, truth: Keypose | None) -> list[str]:
    """Plain-text lines: the predicted keypose and, with ``truth``, its errors (cm, degrees)."""
    p = np.asarray(predicted.position, dtype=np.float64)
    lines = [f"predicted: position ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, gripper "
             f"{'open' if predicted.gripper_open else 'closed'}, ignore collisions {bool(predicted.ignore_collisions)}"]
    if truth is not None:
        err = 100 * float(np.linalg.norm(p - np.asarray(truth.position, dtype=np.float64)))
        ang = float(np.degrees(geometry.quat_angle(predicted.quat, truth.quat)))
        grip = "right" if bool(predicted.gripper_open) == bool(truth.gripper_open) else "wrong"
        lines.append(f"vs true: position error {err:.1f} cm, rotation error {ang:.1f} deg, gripper state {grip}")
    return lines


def scene_figure(
    obs: Observation,
    predicted: Keypose,
    truth: Keypose | None = None,
    workspace: tuple | None = None,
    max_points: int = 30000,
    crop_margin: float | None = 0.2,
) -> go.Figure:
    """The 3D figure of :func:`write_scene_html`.

    obs: the observation the policy saw. predicted: its keypose; ``predicted.info["stages"]`` (as
    written by ``Act3DPolicy.predict_batch(..., with_stages=True)``), when present, adds the ghost
    points. truth: the ground-truth keypose, if known. workspace: (lower (3,), upper (3,)) metres.
    max_points: scene points kept (random subset). crop_margin: with a workspace, scene points
    farther than this (metres) outside the box are hidden (unless that hides them all); the title
    says how many were hidden, or that all lie outside. None keeps them all."""
    check_observation(obs)
    check_keypose(predicted, "predicted")
    if truth is not None:
        check_keypose(truth, "truth")
    stages = check_stages(predicted.info["stages"], "predicted.info['stages']") if "stages" in predicted.info else []
    bounds = None
    if workspace is not None:
        if len(workspace) != 2:
            raise VizError("workspace: expected (lower, upper)")
        lo, hi = check_bounds(*workspace)
        if crop_margin is not None:
            bounds = (lo - crop_margin, hi + crop_margin)
    cloud = lift_views(obs.cameras, max_points=max_points, bounds=bounds)
    title = html.escape(obs.instruction)
    if cloud.outside:
        share = 100 * cloud.outside / cloud.valid
        title += f"<br><sup>{share:.0f}% of the scene points (over {crop_margin} m outside the workspace) hidden</sup>"
    elif bounds is not None and cloud.valid and not np.all((cloud.xyz >= bounds[0]) & (cloud.xyz <= bounds[1])):
        title += "<br><sup>every scene point lies outside the workspace: check the workspace and calibration</sup>"
    traces = [point_cloud_trace(cloud.xyz, cloud.rgb)]
    if workspace is not None:
        traces.append(box_trace(lo, hi))
    traces += ghost_point_traces(stages)
    current = Keypose(np.asarray(obs.ee_position), np.asarray(obs.ee_quat), bool(obs.gripper_open >= 0.5))
    traces += gripper_traces(current, "current gripper", CURRENT_COLOUR)
    if truth is not None:
        traces += gripper_traces(truth, "true keypose", TRUE_COLOUR)
    traces += gripper_traces(predicted, "predicted keypose", PREDICTED_COLOUR)
    return go.Figure(traces, layout=scene_layout(title))


def write_scene_html(
    path: str | Path,
    obs: Observation,
    predicted: Keypose,
    truth: Keypose | None = None,
    workspace: tuple | None = None,
    max_points: int = 30000,
    notes: list[str] = (),
) -> Path:
    """Write the self-contained interactive page (see :func:`scene_figure`) to ``path``; returns it.
    ``notes`` are extra plain-text lines under the heading (e.g. the data source)."""
    fig = scene_figure(obs, predicted, truth, workspace, max_points)
    lines = [*notes, *keypose_summary(predicted, truth),
             "drag to rotate, scroll to zoom; click legend entries to hide or show them"]
    return write_page(path, fig, f"Act3D: {obs.instruction}", lines)
