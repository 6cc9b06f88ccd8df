"""``act3d data viz``: one demo at a glance. An interactive page with its keyposes as a 3D path over
the first stored frame's point cloud, and a strip of the camera images at the keyposes (also saved
as a PNG). Needs no model: importing this module never imports torch or the model."""

from __future__ import annotations

import base64
import html
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from PIL import Image, ImageDraw, ImageFont

from act3d import geometry
from act3d.data.store import DemoReader, DemoView
from act3d.types import Keypose
from act3d.viz.checks import VizError
from act3d.viz.demo_sample import stored_frame
from act3d.viz.html import write_page
from act3d.viz.project import TRUE_COLOUR, annotate_frame, save_png
from act3d.viz.traces import gripper_traces, lift_views, point_cloud_trace, scene_layout

OPEN_COLOUR = "rgb(0,170,70)"
CLOSED_COLOUR = "rgb(220,40,40)"
HEADER = 16  # pixels of column label above each strip column


@dataclass
class DemoViz:
    """html: the interactive page; strip: the PNG of camera images at the keyposes."""

    html: Path
    strip: Path


def _steps(view: DemoView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return view.step("ee_position"), view.step("ee_quat"), view.step("gripper_open")


def demo_figure(view: DemoView, max_points: int = 30000) -> go.Figure:
    """3D figure: point cloud of the first stored frame (every camera), the whole end-effector
    trajectory (thin line), the keypose path from step 0 (markers coloured open / closed, labelled
    k0, k1, ...), and a small gripper at each keypose."""
    pos, quat, grip = _steps(view)
    keyposes = np.asarray(view.keypose_indices, dtype=np.int64)
    cloud = lift_views({c: view.frame(c, 0) for c in view.cameras}, max_points=max_points)
    steps = np.unique(np.concatenate([[0], keyposes]))  # the start, then every keypose
    index = {int(s): i for i, s in enumerate(keyposes)}
    labels = [f"k{index[int(s)]}" if int(s) in index else "start" for s in steps]
    colours = {int(s): OPEN_COLOUR if grip[s] >= 0.5 else CLOSED_COLOUR for s in steps}
    path = pos[steps]
    traces = [
        point_cloud_trace(cloud.xyz, cloud.rgb, name=f"scene at step {int(view.frame_indices[0])}"),
        go.Scatter3d(x=pos[:, 0], y=pos[:, 1], z=pos[:, 2], mode="lines", name="trajectory (every step)",
                     line={"color": "rgba(60,60,200,0.5)", "width": 2}, hoverinfo="skip"),
        go.Scatter3d(
            x=path[:, 0], y=path[:, 1], z=path[:, 2], mode="lines+markers+text", name="keypose path",
            line={"color": "black", "width": 4}, marker={"size": 5, "color": [colours[int(s)] for s in steps]},
            text=labels, textposition="top center",
            hovertext=[f"{lab}: step {s}, gripper {'open' if grip[s] >= 0.5 else 'closed'}"
                       for lab, s in zip(labels, steps, strict=True)], hoverinfo="text",
        ),
    ]
    for i, s in enumerate(keyposes):
        kp = Keypose(pos[s], geometry.quat_normalize(quat[s]), bool(grip[s] >= 0.5))
        for t in gripper_traces(kp, f"k{i} gripper", colours[int(s)], scale=0.6):
            t.update(legendgroup="keypose grippers", showlegend=(i == 0 and t.mode == "lines"), name="keypose grippers")
            traces.append(t)
    title = f"{view.task} (variation {view.variation}): {view.instructions[0]}"
    return go.Figure(traces, layout=scene_layout(html.escape(title)))


def _tile(view: DemoView, cam: str, step: int, height: int) -> Image.Image:
    H, W = view.image_size(cam)
    width = max(1, round(height * W / H))
    j = stored_frame(view, step)
    if j is None:
        tile = Image.new("RGB", (width, height), (90, 90, 90))
        ImageDraw.Draw(tile).text((4, height // 2), "no frame stored", fill=(255, 255, 255))
        return tile
    f = view.frame(cam, j)
    pos, quat, grip = view.step("ee_position")[step], view.step("ee_quat")[step], view.step("gripper_open")[step]
    scale = max(1, round(height / H))
    img = annotate_frame(f.rgb, f.intrinsics, f.extrinsics, pos, geometry.quat_normalize(quat),
                         bool(grip >= 0.5), colour=TRUE_COLOUR, label=cam, scale=scale)
    return Image.fromarray(img).resize((width, height), Image.Resampling.BILINEAR)


def keypose_strip(view: DemoView, tile_height: int = 160) -> np.ndarray:
    """(rows, cols) grid as one (H, W, 3) uint8 image: a row per camera, a column for step 0 and
    each keypose; the gripper at that step is drawn over each image (green), a label above each
    column names the keypose, its step and the gripper state."""
    if tile_height < 16:
        raise VizError(f"tile_height: expected >= 16 pixels, got {tile_height}")
    keyposes = np.asarray(view.keypose_indices, dtype=np.int64)
    grip = view.step("gripper_open")
    columns = [(0, "step 0")] + [(int(s), f"k{i} step {int(s)}") for i, s in enumerate(keyposes)]
    if keyposes.size and keyposes[0] == 0:
        columns = columns[1:]
    grid = [[_tile(view, cam, s, tile_height) for s, _ in columns] for cam in view.cameras]
    widths = [max(row[c].width for row in grid) for c in range(len(columns))]
    strip = Image.new("RGB", (sum(widths) + 2 * len(widths), HEADER + len(grid) * (tile_height + 2)), (255, 255, 255))
    draw = ImageDraw.Draw(strip)
    font = ImageFont.load_default()
    x = 0
    for c, (s, label) in enumerate(columns):
        state = "open" if grip[s] >= 0.5 else "closed"
        draw.text((x + 2, 2), f"{label} {state}", fill=(0, 0, 0), font=font)
        for r, row in enumerate(grid):
            strip.paste(row[c], (x, HEADER + r * (tile_height + 2)))
        x += widths[c] + 2
    return np.asarray(strip)


def write_demo_viz(path: str | Path, demo: int, out_dir: str | Path, max_points: int = 30000) -> DemoViz:
    """Write ``out_dir/demo_<demo>.html`` (3D keypose path + image strip) and
    ``out_dir/demo_<demo>_keyposes.png`` (the strip) for demo index ``demo`` of the file at ``path``."""
    out_dir = Path(out_dir)
    with DemoReader(path) as reader:
        if not 0 <= demo < len(reader):
            raise VizError(f"demo: {demo} out of range, {path} holds {len(reader)} demos (0..{len(reader) - 1})")
        view = reader[demo]
        fig = demo_figure(view, max_points)
        strip = keypose_strip(view)
        png = save_png(strip, out_dir / f"demo_{demo}_keyposes.png")
        buf = io.BytesIO()
        Image.fromarray(strip).save(buf, format="PNG")
        img = base64.b64encode(buf.getvalue()).decode("ascii")
        extra = f'<h2>Camera images at the keyposes</h2>\n<img alt="keypose strip" src="data:image/png;base64,{img}">'
        keys = ", ".join(str(int(k)) for k in view.keypose_indices)
        notes = [f"{path} demo {demo}: {view.num_steps} steps, keyposes at steps {keys}",
                 "keypose markers: green = gripper open, red = closed; drag to rotate, scroll to zoom"]
        page = write_page(out_dir / f"demo_{demo}.html", fig, f"{view.task}: {view.instructions[0]}", notes, extra)
    return DemoViz(page, png)
