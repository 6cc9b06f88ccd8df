"""Render quality presets: how much of robosuite's scene the simulator's software renderer draws.

On a machine without a GPU, MuJoCo renders through Mesa's llvmpipe, and at 128 px three things
cost most of a frame: the floor's mirror reflection, a second pass over the whole scene (its
material reflects 1%); 4x multisample anti-aliasing; and the robot's 167k visual mesh faces, most
of them smaller than a pixel. ``full`` keeps all three, as robosuite ships them: every demo recorded
before this setting existed has ``full`` images. ``fast`` drops the reflection and the
anti-aliasing and keeps 15% of the faces of each large arm and mount mesh (quadric decimation; 39k
visible faces remain); the gripper's meshes, which fill the wrist camera's view, are left as they
are. Measured on a 2-core AMD EPYC (``benchmarks/bench_record.py --tasks peract18 --episodes 1
--render-quality full,fast``): rendering one demo of each peract18 task took 58 s with ``full`` and
9 s with ``fast``. ``fast`` frames differ from ``full`` at edges and in shading; their depth is the
exact distance at K's pixel centres, where the anti-aliased ``full`` depth is a few millimetres off.

A policy should be evaluated on the preset its training images came from: demos record the preset
in their metadata (``render_quality``), training copies it into the checkpoint's
``model.extra["render_quality"]``, and evaluation renders with it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from act3d.data.schema import SIM_RENDER_QUALITY_BEFORE_PRESETS
from act3d.errors import ConfigError

if TYPE_CHECKING:
    import mujoco


@dataclass(frozen=True)
class RenderQuality:
    """reflections: draw reflective materials' mirror pass. msaa_samples: offscreen multisample
    anti-aliasing samples per pixel (0 = off). mesh_face_fraction: fraction of faces kept in every
    robot arm and mount visual mesh of more than ``DECIMATE_MIN_FACES`` faces (``None`` = original
    meshes)."""

    reflections: bool
    msaa_samples: int
    mesh_face_fraction: float | None


RENDER_QUALITIES: dict[str, RenderQuality] = {
    "full": RenderQuality(reflections=True, msaa_samples=4, mesh_face_fraction=None),
    "fast": RenderQuality(reflections=False, msaa_samples=0, mesh_face_fraction=0.15),
}
#: the preset a simulator uses unless told (demos and checkpoints made before presets existed are
#: ``SIM_RENDER_QUALITY_BEFORE_PRESETS``, whatever this default becomes).
DEFAULT_RENDER_QUALITY = "full"
#: meshes with fewer faces are kept whole.
DECIMATE_MIN_FACES = 1000
#: bodies whose visual meshes are never decimated (the wrist camera looks at the gripper).
KEEP_WHOLE_BODY_PREFIXES = ("gripper0_",)


def render_quality(name: str, field: str = "render_quality") -> RenderQuality:
    """The preset called ``name``; an unknown name raises :class:`ConfigError` naming ``field``."""
    if name not in RENDER_QUALITIES:
        raise ConfigError(f"{field}: unknown render quality {name!r}; choose one of {', '.join(RENDER_QUALITIES)}")
    return RENDER_QUALITIES[name]


@cache
def decimated_mesh(path: str, fraction: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The mesh file at ``path`` reduced to about ``fraction`` of its faces: vertices (V, 3) float32
    in the file's units and frame, faces (F, 3) int32; ``None`` for a mesh of at most
    ``DECIMATE_MIN_FACES`` faces. Vertices that differ only in texture coordinates or normals are
    merged first, so the simplification sees one connected surface."""
    import fast_simplification
    import trimesh

    mesh = trimesh.load(path, force="mesh")
    if len(mesh.faces) <= DECIMATE_MIN_FACES:
        return None
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return fast_simplification.simplify(
        np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.int32),
        target_reduction=1.0 - fraction,
    )


def decimate_visual_meshes(root: ET.Element, fraction: float) -> int:
    """Replace, in the MJCF tree ``root``, every large visual-only mesh (used only by ``group="1"``
    geoms outside :data:`KEEP_WHOLE_BODY_PREFIXES` bodies) by an inline decimated copy. Collision
    meshes are never touched, so the physics is unchanged. Returns the number of meshes replaced."""
    visual, other = set(), set()
    for body in root.iter("body"):
        keep_whole = (body.get("name") or "").startswith(KEEP_WHOLE_BODY_PREFIXES)
        for geom in body.findall("geom"):
            mesh = geom.get("mesh")
            if mesh is not None:
                (visual if geom.get("group") == "1" and not keep_whole else other).add(mesh)
    replaced = 0
    for mesh in root.iter("mesh"):
        name, path = mesh.get("name"), mesh.get("file")
        if name not in visual or name in other or path is None:
            continue
        reduced = decimated_mesh(path, fraction)
        if reduced is None:
            continue
        vertices, faces = reduced
        del mesh.attrib["file"]
        mesh.set("vertex", " ".join(f"{v:.7g}" for v in vertices.reshape(-1)))
        mesh.set("face", " ".join(str(int(i)) for i in faces.reshape(-1)))
        replaced += 1
    return replaced


def apply_to_model(model: mujoco.MjModel, quality: RenderQuality) -> None:
    """Set the compiled model's renderer options (anti-aliasing, reflections) to ``quality``."""
    model.vis.quality.offsamples = quality.msaa_samples
    if not quality.reflections:
        model.mat_reflectance[:] = 0.0


def checkpoint_render_quality(extra: dict) -> str:
    """The preset a checkpoint's training images were rendered with, from its ``model.extra`` (a
    checkpoint trained before presets existed, or on demos not from the simulator, gets the one renderer
    of that time, ``full``)."""
    name = extra.get("render_quality", SIM_RENDER_QUALITY_BEFORE_PRESETS)
    render_quality(name, "model.extra.render_quality")
    return name
