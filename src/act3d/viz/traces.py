"""plotly 3D traces for the visualisation pages. Positions in world metres.

Every function returns plotly ``graph_objects`` traces; :mod:`act3d.viz.scene_html` and
:mod:`act3d.viz.demo_viz` put them together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go

from act3d import geometry
from act3d.errors import ConfigError
from act3d.types import CameraObservation, Keypose
from act3d.viz.gripper import gripper_segments

STAGE_COLOURSCALES = ("Viridis", "Plasma", "Cividis", "Turbo")


@dataclass
class PointCloud:
    """xyz (M, 3) float64 world metres, rgb (M, 3) uint8; valid: valid-depth pixels before cropping;
    outside: how many of those lay outside the crop box."""

    xyz: np.ndarray
    rgb: np.ndarray
    valid: int
    outside: int


def lift_views(
    views: dict[str, CameraObservation],
    max_points: int = 30000,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    seed: int = 0,
) -> PointCloud:
    """Every valid depth pixel of ``views`` as a world point with its colour, kept inside ``bounds``
    (lower (3,), upper (3,) metres) when given, unless none is (then all are kept: a misplaced box
    must not hide the scene), then randomly subsampled to at most ``max_points`` (reproducible for
    a given ``seed``)."""
    if max_points < 1:
        raise ConfigError(f"max_points: expected >= 1, got {max_points}")
    xyz, rgb = [np.zeros((0, 3))], [np.zeros((0, 3), np.uint8)]
    for view in views.values():
        p, valid = geometry.lift_depth(view.depth, view.intrinsics, view.extrinsics)
        xyz.append(p[valid].astype(np.float64))
        rgb.append(np.asarray(view.rgb)[valid])
    xyz, rgb = np.concatenate(xyz), np.concatenate(rgb)
    valid, outside = len(xyz), 0
    if bounds is not None:
        keep = np.all((xyz >= bounds[0]) & (xyz <= bounds[1]), axis=1)
        if keep.any():
            xyz, rgb, outside = xyz[keep], rgb[keep], int(valid - keep.sum())
    if len(xyz) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(len(xyz), max_points, replace=False))
        xyz, rgb = xyz[idx], rgb[idx]
    return PointCloud(xyz, rgb, valid, outside)


def point_cloud_trace(xyz: np.ndarray, rgb: np.ndarray, name: str = "scene") -> go.Scatter3d:
    """Coloured points: xyz (M, 3) metres, rgb (M, 3) uint8."""
    colours = [f"rgb({r},{g},{b})" for r, g, b in np.asarray(rgb, dtype=int)]
    return go.Scatter3d(
        x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], mode="markers", name=name,
        marker={"size": 1.5, "color": colours}, hoverinfo="skip",
    )


def ghost_point_traces(stages: list[dict]) -> list[go.Scatter3d]:
    """Per stage: the ghost points (N, 3) coloured by score (N,), each stage with its own colour scale
    and colour bar, and the selected point (3,) as a large diamond."""
    traces = []
    for i, s in enumerate(stages):
        g, sc = s["ghost_points"], s["scores"]
        order = np.argsort(sc)  # draw the best-scoring points last (on top)
        group = f"stage {i}"
        traces.append(go.Scatter3d(
            x=g[order, 0], y=g[order, 1], z=g[order, 2], mode="markers", name=f"stage {i} ghost points",
            legendgroup=group,
            marker={"size": 2 + i, "color": sc[order], "colorscale": STAGE_COLOURSCALES[i % len(STAGE_COLOURSCALES)],
                    "opacity": 0.6, "colorbar": {"title": {"text": f"stage {i}<br>score"}, "x": 1.0 + 0.1 * i,
                                                 "len": 0.5, "thickness": 12}},
            text=[f"score {v:.3f}" for v in sc[order]], hoverinfo="text",
        ))
        p = s["selected"]
        traces.append(go.Scatter3d(
            x=[p[0]], y=[p[1]], z=[p[2]], mode="markers", name=f"stage {i} selected", legendgroup=group,
            marker={"size": 6, "symbol": "diamond", "color": "black", "line": {"color": "white", "width": 1}},
            text=[f"stage {i} selected ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})"], hoverinfo="text",
        ))
    return traces


def segments_trace(segments: np.ndarray, name: str, colour: str, width: float = 6, **kwargs) -> go.Scatter3d:
    """Line segments (M, 2, 3) metres as one trace (segments separated by gaps)."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    pts = np.concatenate([seg, np.full((len(seg), 1, 3), np.nan)], axis=1).reshape(-1, 3)
    xs, ys, zs = ([None if np.isnan(v) else float(v) for v in pts[:, k]] for k in range(3))
    return go.Scatter3d(x=xs, y=ys, z=zs, mode="lines", name=name, line={"color": colour, "width": width},
                        hoverinfo="skip", **kwargs)


def gripper_traces(keypose: Keypose, name: str, colour: str, scale: float = 1.0) -> list[go.Scatter3d]:
    """A keypose drawn as a gripper wireframe plus a marker at its position with the numbers on hover."""
    p, q = np.asarray(keypose.position, dtype=np.float64), np.asarray(keypose.quat, dtype=np.float64)
    seg = gripper_segments(p, q, keypose.gripper_open, scale)
    state = "open" if keypose.gripper_open else "closed"
    text = (f"{name}: position ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, quat xyzw "
            f"({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}, {q[3]:.3f}), gripper {state}")
    return [
        segments_trace(seg, name, colour, legendgroup=name),
        go.Scatter3d(x=[p[0]], y=[p[1]], z=[p[2]], mode="markers", name=f"{name} position", legendgroup=name,
                     showlegend=False, marker={"size": 4, "color": colour}, text=[text], hoverinfo="text"),
    ]


def box_trace(lower, upper, name: str = "workspace") -> go.Scatter3d:
    """The 12 edges of an axis-aligned box with corners ``lower`` (3,) and ``upper`` (3,) metres."""
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return segments_trace(corners[np.array(edges)], name, "rgba(90,90,90,0.8)", width=3)


def scene_layout(title: str) -> dict:
    """Layout shared by the pages: equal axis scales, metres, legend top-left."""
    return {
        "title": {"text": title},
        "scene": {"aspectmode": "data", "xaxis": {"title": {"text": "x (m)"}},
                  "yaxis": {"title": {"text": "y (m)"}}, "zaxis": {"title": {"text": "z (m)"}}},
        "legend": {"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.5)"},
        "margin": {"l": 0, "r": 0, "t": 40, "b": 0},
    }
