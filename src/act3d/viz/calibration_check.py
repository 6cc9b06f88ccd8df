"""The calibration check of a live robot (``act3d viz --robot``): one observation's cameras lifted into the
base frame and fused, and the reported end-effector pose drawn into every camera image.

With right intrinsics and extrinsics, the clouds of all cameras overlap (one table, one copy of each
object; toggle a camera in the page's legend to compare) and the gripper wireframe in each image sits on
the real gripper. A camera whose cloud is offset, tilted or mirrored, or whose image shows the wireframe
away from the gripper, has wrong extrinsics (or depth in the wrong unit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from act3d.types import Keypose, Observation
from act3d.viz.checks import check_observation
from act3d.viz.html import write_page
from act3d.viz.project import Marker, draw_markers, save_png
from act3d.viz.scene_html import CURRENT_COLOUR
from act3d.viz.traces import gripper_traces, lift_views, point_cloud_trace, scene_layout

END_EFFECTOR_COLOUR = (120, 120, 255)  # the page's CURRENT_COLOUR


@dataclass
class CalibrationCheck:
    """page: the fused point cloud (HTML); images: camera -> PNG with the end effector drawn;
    points: camera -> valid depth pixels lifted."""

    page: Path
    images: dict[str, Path]
    points: dict[str, int]


def calibration_check(obs: Observation, out_dir: str | Path, max_points: int = 30000,
                      min_size: int = 256) -> CalibrationCheck:
    """Write ``out_dir/calibration.html`` (every camera's points in the base frame, one legend entry per
    camera, the end effector as a gripper) and ``out_dir/<camera>.png`` (the image, enlarged to at least
    ``min_size`` pixels on the short side, with the end effector's reported pose drawn)."""
    check_observation(obs)
    out = Path(out_dir)
    ee = Keypose(np.asarray(obs.ee_position, dtype=np.float64), np.asarray(obs.ee_quat, dtype=np.float64),
                 bool(obs.gripper_open > 0.5))
    traces, points = [], {}
    share = max(1, max_points // len(obs.cameras))
    for cam, view in obs.cameras.items():
        cloud = lift_views({cam: view}, share)
        points[cam] = cloud.valid
        traces.append(point_cloud_trace(cloud.xyz, cloud.rgb, name=f"{cam} ({cloud.valid:,} points)"))
    traces += gripper_traces(ee, "end effector (reported pose)", CURRENT_COLOUR)
    figure = go.Figure(traces, layout=scene_layout("every camera in the base frame"))
    notes = [f"{cam}: {n:,} valid depth pixels" for cam, n in points.items()]
    notes.append("The clouds of all cameras should overlap, and the gripper should sit on the gripper's points.")
    page = write_page(out / "calibration.html", figure, "Calibration check", notes)
    marker = Marker(ee.position, END_EFFECTOR_COLOUR, "cross", "end effector (reported pose)", ee.quat,
                    ee.gripper_open)
    images = {}
    for cam, view in obs.cameras.items():
        scale = max(1, math.ceil(min_size / min(np.shape(view.rgb)[:2])))
        drawn = draw_markers(view.rgb, view.intrinsics, view.extrinsics, [marker], scale=scale, legend=True)
        images[cam] = save_png(drawn, out / f"{cam}.png")
    return CalibrationCheck(page, images, points)
