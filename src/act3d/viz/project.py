"""Positions and grippers drawn onto camera images: the per-camera PNGs of ``act3d viz`` and the
target-keypose overlay of evaluation videos (:func:`annotate_frame`). numpy + Pillow only (no model,
no plotly), so the simulator's evaluation code can import it.

Pixel conventions are those of :func:`act3d.geometry.project_points`: u = column, v = row, pixel
centres at integer coordinates. Images may be enlarged by an integer ``scale`` (nearest neighbour)
before drawing so markers and text stay readable on small renders; a point at (u, v) then lands on
((u + 0.5) * scale - 0.5, (v + 0.5) * scale - 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from act3d import geometry
from act3d.types import Keypose, Observation
from act3d.viz.checks import VizError, check_camera, check_keypose, check_observation, check_position, check_rgb
from act3d.viz.gripper import gripper_segments

PREDICTED_COLOUR = (255, 140, 0)  # orange
TRUE_COLOUR = (0, 200, 80)  # green
NEAR = 1e-3  # metres: points closer to (or behind) the camera plane are not drawn
MARKER_SHAPES = ("cross", "circle")


@dataclass
class Marker:
    """One thing to draw: a marker at ``position`` (3,) world metres, and a gripper wireframe too when
    ``quat`` (4,) xyzw is given. shape: "cross" or "circle". colour: RGB 0-255. label: legend text."""

    position: np.ndarray
    colour: tuple[int, int, int]
    shape: str = "cross"
    label: str | None = None
    quat: np.ndarray | None = None
    gripper_open: bool = True


def project_to_image(points, K, T_world_camera, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) world points into an image of ``size`` (H, W).

    Returns uv (N, 2) pixels (u = column, v = row) and visible (N,) bool: in front of the camera and
    inside the image (-0.5 <= u < W - 0.5, same for v)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    K, T = check_camera(K, T_world_camera)
    uv, z = geometry.project_points(points, K, T)
    H, W = size
    front = z > NEAR
    with np.errstate(invalid="ignore"):
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < H - 0.5)
    return uv, front & inside


def _scaled(uv: np.ndarray, scale: int) -> np.ndarray:
    return (uv + 0.5) * scale - 0.5


def _draw_gripper(draw: ImageDraw.ImageDraw, m: Marker, K, T, scale: int) -> None:
    seg = gripper_segments(m.position, m.quat, m.gripper_open).reshape(-1, 3)
    uv, z = geometry.project_points(seg, K, T)
    uv, z = _scaled(uv, scale).reshape(-1, 2, 2), z.reshape(-1, 2)
    for (a, b), (za, zb) in zip(uv, z, strict=True):
        if za > NEAR and zb > NEAR:  # segments reaching behind the camera are skipped, not clipped
            draw.line([tuple(a), tuple(b)], fill=m.colour, width=max(1, scale // 2))


def _draw_marker(draw: ImageDraw.ImageDraw, centre: np.ndarray, m: Marker, scale: int) -> None:
    x, y = (round(float(c)) for c in centre)
    r = 3 * scale
    if m.shape == "cross":
        draw.line([(x - r, y - r), (x + r, y + r)], fill=m.colour, width=scale)
        draw.line([(x - r, y + r), (x + r, y - r)], fill=m.colour, width=scale)
    else:
        draw.ellipse([(x - r, y - r), (x + r, y + r)], outline=m.colour, width=scale)


def _draw_label(draw: ImageDraw.ImageDraw, xy: tuple[int, int], text: str, colour) -> int:
    """Text on a black box at ``xy``; returns the y just below it."""
    box = draw.textbbox(xy, text, font=ImageFont.load_default())
    draw.rectangle([box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1], fill=(0, 0, 0))
    draw.text(xy, text, fill=colour, font=ImageFont.load_default())
    return box[3] + 3


def _with_legend(image: Image.Image, rows: list[tuple[str, tuple[int, int, int]]]) -> Image.Image:
    """``image`` with a black band below it listing ``rows`` (text, colour), so no label hides a marker."""
    line = ImageDraw.Draw(image).textbbox((0, 0), "Ag", font=ImageFont.load_default())[3] + 4
    out = Image.new("RGB", (image.width, image.height + line * len(rows) + 2), (0, 0, 0))
    out.paste(image, (0, 0))
    draw = ImageDraw.Draw(out)
    for i, (text, colour) in enumerate(rows):
        _draw_label(draw, (4, image.height + 2 + i * line), text, colour)
    return out


def draw_markers(
    rgb, K, T_world_camera, markers: list[Marker], scale: int = 1, legend: bool = False
) -> np.ndarray:
    """Draw ``markers`` onto a copy of ``rgb`` (H, W, 3) uint8, enlarged ``scale`` times.

    K (3, 3) and T_world_camera (4, 4, camera-to-world, OpenCV axes) are those of ``rgb`` at its own
    resolution. Markers behind the camera or outside the image are skipped. Returns
    (H * scale, W * scale, 3) uint8; with ``legend``, a band below the image lists the markers'
    labels (saying which are not in view), so the result is taller."""
    rgb = check_rgb(rgb)
    K, T = check_camera(K, T_world_camera)
    if not isinstance(scale, int) or scale < 1:
        raise VizError(f"scale: expected an integer >= 1, got {scale!r}")
    image = Image.fromarray(np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1))
    draw = ImageDraw.Draw(image)
    rows = []
    for i, m in enumerate(markers):
        if m.shape not in MARKER_SHAPES:
            raise VizError(f"markers[{i}].shape: expected one of {MARKER_SHAPES}, got {m.shape!r}")
        position = check_position(m.position, f"markers[{i}].position")
        uv, visible = project_to_image(position[None], K, T, rgb.shape[:2])
        if m.quat is not None:
            _draw_gripper(draw, m, K, T, scale)
        if visible[0]:
            _draw_marker(draw, _scaled(uv[0], scale), m, scale)
        if m.label:
            rows.append((m.label + ("" if visible[0] else " (not in view)"), m.colour))
    if legend and rows:
        image = _with_legend(image, rows)
    return np.asarray(image)


def annotate_frame(
    rgb,
    K,
    T_world_camera,
    keypose_position,
    keypose_quat=None,
    gripper_open: bool = True,
    colour: tuple[int, int, int] = PREDICTED_COLOUR,
    label: str | None = None,
    scale: int = 1,
) -> np.ndarray:
    """One evaluation-video frame with the target keypose drawn on it.

    rgb: (H, W, 3) uint8; K: (3, 3) pixels; T_world_camera: (4, 4) camera-to-world, OpenCV axes.
    keypose_position: (3,) world metres, drawn as a cross; with keypose_quat (4,) xyzw the gripper
    wireframe (opened or closed by ``gripper_open``) is drawn too. label: text in the top-left corner.
    Returns (H * scale, W * scale, 3) uint8, the frame size every video frame keeps (a new array;
    ``rgb`` is not modified)."""
    if keypose_quat is not None:
        check_keypose(Keypose(np.asarray(keypose_position), np.asarray(keypose_quat), bool(gripper_open)), "keypose")
    marker = Marker(np.asarray(keypose_position), colour, "cross", None, keypose_quat, bool(gripper_open))
    out = draw_markers(rgb, K, T_world_camera, [marker], scale=scale)
    if label:
        image = Image.fromarray(out)
        _draw_label(ImageDraw.Draw(image), (4, 2), label, colour)
        out = np.asarray(image)
    return out


def keypose_video_frame(view, keypose: Keypose, step: int) -> np.ndarray:
    """An evaluation-video frame: ``view``'s image (an :class:`act3d.types.CameraView`) with the keypose
    about to be executed (the ``step``-th of the episode, from 0) drawn and labelled. (H, W, 3) uint8."""
    label = f"keypose {step + 1}: gripper {'open' if keypose.gripper_open else 'closed'}"
    return annotate_frame(view.rgb, view.intrinsics, view.extrinsics, keypose.position, keypose.quat,
                          keypose.gripper_open, label=label)


def prediction_markers(predicted: Keypose, truth: Keypose | None = None) -> list[Marker]:
    """Predicted keypose (orange cross + gripper) and, if given, the true one (green circle + gripper)."""
    check_keypose(predicted, "predicted")
    p = predicted
    markers = [Marker(p.position, PREDICTED_COLOUR, "cross", "predicted", p.quat, p.gripper_open)]
    if truth is not None:
        check_keypose(truth, "truth")
        markers.append(Marker(truth.position, TRUE_COLOUR, "circle", "true", truth.quat, truth.gripper_open))
    return markers


def prediction_images(
    obs: Observation, predicted: Keypose, truth: Keypose | None = None, min_size: int = 256
) -> dict[str, np.ndarray]:
    """camera name -> uint8 image with predicted and true keyposes drawn and a legend band below;
    images are enlarged by an integer factor to at least ``min_size`` pixels on the short side."""
    check_observation(obs)
    markers = prediction_markers(predicted, truth)
    out = {}
    for cam, view in obs.cameras.items():
        scale = max(1, math.ceil(min_size / min(np.shape(view.rgb)[:2])))
        out[cam] = draw_markers(view.rgb, view.intrinsics, view.extrinsics, markers, scale=scale, legend=True)
    return out


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Write an (H, W, 3) uint8 image as PNG (parent folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(check_rgb(image, str(path))).save(path)
    return path
