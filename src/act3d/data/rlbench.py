"""Import RLBench demonstrations without RLBench or PyRep installed.

An RLBench episode folder holds ``<cam>_rgb/<i>.png``, ``<cam>_depth/<i>.png`` (i = control step),
``low_dim_obs.pkl`` (an ``rlbench.demo.Demo`` of ``rlbench.backend.observation.Observation``, images
stripped), ``variation_descriptions.pkl`` (list of str) and ``variation_number.pkl`` (int; older
datasets keep the descriptions in the ``variation<N>`` folder and the number in its name). Layout:
``<task>/variation<N>/episodes/episode<M>/`` or ``<task>/all_variations/episodes/episode<M>/``.

Conversions, each tested:
- Pickles are read with a restricted unpickler: RLBench's two classes map to plain stand-ins, a few
  numpy reconstructors are allowed, anything else is refused with the class named.
- Depth PNG: RGB encodes a 24-bit integer ``R << 16 | G << 8 | B`` = round(d * (2^24 - 1)) with d the
  depth normalised over the camera's clip range; metres = near + d * (far - near), with near / far
  from ``misc['<cam>_camera_near' / '_far']`` of that step's observation.
- Cameras: ``misc['<cam>_camera_intrinsics']`` (3, 3) and ``misc['<cam>_camera_extrinsics']`` (4, 4,
  camera-to-world). PyRep's intrinsics have negative focal lengths: its camera frame is CoppeliaSim's
  (x left, y up, z forward). For each negative focal length we negate it and the matching camera axis
  (column of the rotation), which gives OpenCV axes and the same pixels.
- Quaternions: ``gripper_pose`` is (x, y, z, qx, qy, qz, qw); RLBench is xyzw like this project, so
  the quaternion is copied unchanged (normalised).
"""

from __future__ import annotations

import importlib
import os
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from act3d.data.keyposes import KeyposeConfig, detect_keyposes
from act3d.data.schema import CameraFrames, DataError, Demo
from act3d.data.store import DemoReader, DemoWriter
from act3d.geometry import quat_normalize
from act3d.progress import progress_bar

DEPTH_SCALE = 2**24 - 1


class RLBenchDemo:
    """Stand-in for ``rlbench.demo.Demo``: a list of observations in ``_observations``."""

    @property
    def observations(self) -> list:
        return list(self.__dict__.get("_observations", []))


class RLBenchObservation:
    """Stand-in for ``rlbench.backend.observation.Observation`` (attributes restored from the pickle)."""


_CLASSES = {
    ("rlbench.demo", "Demo"): RLBenchDemo,
    ("rlbench.backend.observation", "Observation"): RLBenchObservation,
}
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("copyreg", "_reconstructor"),
    ("_codecs", "encode"),  # protocol-2 pickles encode bytes through it
    ("builtins", "object"),
}


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _CLASSES:
            return _CLASSES[module, name]
        canonical = module.replace("numpy._core", "numpy.core", 1)  # pickles written by numpy >= 2
        if (canonical, name) in _ALLOWED:
            return getattr(importlib.import_module(canonical), name)
        raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name} (not an RLBench or numpy type)")


def load_pickle(path: Path, where: str):
    """Unpickle an RLBench file with the restricted unpickler; errors name ``where`` and the file."""
    try:
        with open(path, "rb") as f:
            return _RestrictedUnpickler(f).load()
    except FileNotFoundError:
        raise DataError(f"{where}: missing {path.name} ({path})") from None
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError, ValueError) as err:
        raise DataError(f"{where}: cannot read {path}: {err}") from None


def decode_depth(png_rgb: np.ndarray, near: float, far: float) -> np.ndarray:
    """RLBench depth PNG (H, W, 3) uint8 -> (H, W) float32 metres (see module doc)."""
    c = png_rgb.astype(np.int64)
    normalised = (c[..., 0] << 16 | c[..., 1] << 8 | c[..., 2]) / DEPTH_SCALE
    return (near + normalised * (far - near)).astype(np.float32)


def to_opencv_camera(K: np.ndarray, T_world_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PyRep (K, T_world_camera) -> OpenCV convention: positive focal lengths, axes flipped to match."""
    K = np.array(K, dtype=np.float64)
    T = np.array(T_world_camera, dtype=np.float64)
    for axis in (0, 1):
        if K[axis, axis] < 0:
            K[axis, axis] *= -1
            T[:3, axis] *= -1
    return K, T


# ----------------------------------------------------------------------------------------------
# One episode
# ----------------------------------------------------------------------------------------------

_VARIATION_DIR = re.compile(r"^variation(\d+)$")


def _natural_key(path: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def find_episodes(src: Path) -> list[Path]:
    """Every folder under ``src`` (or ``src`` itself) holding a ``low_dim_obs.pkl``, naturally sorted."""
    if (src / "low_dim_obs.pkl").exists():
        return [src]
    return sorted((p.parent for p in src.rglob("low_dim_obs.pkl")), key=_natural_key)


def _task_name(episode: Path, task: str | None) -> str:
    if task:
        return task
    var_dir = episode.parent.parent
    if episode.parent.name == "episodes" and (
        _VARIATION_DIR.match(var_dir.name) or var_dir.name == "all_variations"
    ):
        return var_dir.parent.name
    raise DataError(
        f"{episode}: cannot infer the task name (expected <task>/variation<N>/episodes/episode<M>); "
        "pass the task name explicitly"
    )


def _variation(episode: Path, where: str) -> int:
    path = episode / "variation_number.pkl"
    if path.exists():
        number = load_pickle(path, where)
        if not isinstance(number, int | np.integer):
            raise DataError(f"{where}: {path} must hold an int, got {type(number).__name__}")
        return int(number)
    match = _VARIATION_DIR.match(episode.parent.parent.name)
    if match:
        return int(match.group(1))
    raise DataError(f"{where}: no variation_number.pkl and no variation<N> folder above the episode")


def _descriptions(episode: Path, where: str) -> list[str]:
    for folder in (episode, episode.parent.parent):
        path = folder / "variation_descriptions.pkl"
        if path.exists():
            desc = load_pickle(path, where)
            if not isinstance(desc, list | tuple) or not desc or not all(isinstance(s, str) for s in desc):
                raise DataError(f"{where}: {path} must hold a non-empty list of strings")
            return list(desc)
    raise DataError(
        f"{where}: missing variation_descriptions.pkl (looked in the episode and variation folders)"
    )


def _load_png(path: Path, where: str, shape: tuple[int, int] | None) -> np.ndarray:
    try:
        with Image.open(path) as im:
            arr = np.asarray(im.convert("RGB") if im.mode in ("RGBA", "P") else im)
    except FileNotFoundError:
        raise DataError(f"{where}: missing image {path}") from None
    except OSError as err:
        raise DataError(f"{where}: cannot read image {path}: {err}") from None
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise DataError(f"{where}: {path} must be an 8-bit RGB PNG, got shape {arr.shape} {arr.dtype}")
    if shape is not None and arr.shape[:2] != shape:
        raise DataError(
            f"{where}: {path} is {arr.shape[1]}x{arr.shape[0]} (WxH), expected {shape[1]}x{shape[0]}"
        )
    return arr


def _cameras(episode: Path, cameras: list[str] | None, where: str) -> list[str]:
    found = sorted(
        p.name[: -len("_rgb")] for p in episode.glob("*_rgb") if (episode / f"{p.name[:-4]}_depth").is_dir()
    )
    if cameras is None:
        if not found:
            raise DataError(f"{where}: no <camera>_rgb / <camera>_depth folders")
        return found
    missing = [c for c in cameras if c not in found]
    if missing:
        raise DataError(f"{where}: camera(s) {missing} not found (has {found})")
    return list(cameras)


def _attr(obs, name: str, where: str, step: int):
    if not hasattr(obs, name):
        raise DataError(f"{where}: observation {step} has no {name!r}")
    return getattr(obs, name)


def _misc(obs, key: str, where: str, step: int):
    misc = _attr(obs, "misc", where, step)
    if not isinstance(misc, dict) or key not in misc:
        raise DataError(f"{where}: observation {step} misc has no {key!r}")
    return misc[key]


def load_episode(
    episode: str | os.PathLike,
    cameras: list[str] | None = None,
    task: str | None = None,
    all_frames: bool = False,
    keypose_config: KeyposeConfig | None = None,
) -> Demo:
    """One RLBench episode folder -> :class:`Demo` (frames at step 0 and every keypose, or every step)."""
    episode = Path(episode)
    where = f"episode {episode}"
    task = _task_name(episode, task)
    raw = load_pickle(episode / "low_dim_obs.pkl", where)
    if not isinstance(raw, RLBenchDemo):
        raise DataError(f"{where}: low_dim_obs.pkl holds {type(raw).__name__}, expected rlbench.demo.Demo")
    observations = raw.observations
    if not observations or not all(isinstance(o, RLBenchObservation) for o in observations):
        raise DataError(f"{where}: low_dim_obs.pkl holds no observations (zero frames)")

    def stack(name: str, dim: int | None) -> np.ndarray:
        vals = [
            np.asarray(_attr(o, name, where, t), dtype=np.float64).reshape(-1)
            for t, o in enumerate(observations)
        ]
        shapes = {v.shape for v in vals}
        if len(shapes) != 1 or (dim is not None and shapes != {(dim,)}):
            raise DataError(
                f"{where}: {name!r} has sizes {sorted(shapes)} across steps, expected {dim or 'one size'}"
            )
        return np.stack(vals)

    pose = stack("gripper_pose", 7)
    grip = stack("gripper_open", 1)[:, 0].astype(np.float32)
    joint_vel = stack("joint_velocities", None)
    keyposes = detect_keyposes(grip, joint_vel, keypose_config)
    T = len(observations)
    frames = np.arange(T) if all_frames else np.unique(np.concatenate([[0], keyposes]))

    cams = {}
    for cam in _cameras(episode, cameras, where):
        rgb, depth, Ks, Ts = [], [], [], []
        shape = None
        for t in frames:
            obs = observations[t]
            rgb.append(_load_png(episode / f"{cam}_rgb" / f"{t}.png", where, shape))
            shape = rgb[-1].shape[:2]
            near = float(_misc(obs, f"{cam}_camera_near", where, t))
            far = float(_misc(obs, f"{cam}_camera_far", where, t))
            depth.append(
                decode_depth(_load_png(episode / f"{cam}_depth" / f"{t}.png", where, shape), near, far)
            )
            K, T_wc = to_opencv_camera(
                _misc(obs, f"{cam}_camera_intrinsics", where, t),
                _misc(obs, f"{cam}_camera_extrinsics", where, t),
            )
            Ks.append(K)
            Ts.append(T_wc)
        cams[cam] = CameraFrames(np.stack(rgb), np.stack(depth), np.stack(Ks), np.stack(Ts))

    return Demo(
        task=task,
        variation=_variation(episode, where),
        instructions=_descriptions(episode, where),
        ee_position=pose[:, :3],
        ee_quat=quat_normalize(pose[:, 3:]),
        gripper_open=grip,
        joint_positions=stack("joint_positions", joint_vel.shape[1]),
        joint_velocities=joint_vel,
        ignore_collisions=stack("ignore_collisions", 1)[:, 0].astype(np.float32),
        frame_indices=frames.astype(np.int64),
        cameras=cams,
        keypose_indices=keyposes,
        metadata={"source": str(episode.resolve()), "importer": "rlbench"},
    )


@dataclass
class ImportSummary:
    written: list[int] = field(default_factory=list)  # demo indices in the destination
    skipped: list[str] = field(default_factory=list)  # episodes already imported


def import_rlbench(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    cameras: list[str] | None = None,
    task: str | None = None,
    all_frames: bool = False,
    keypose_config: KeyposeConfig | None = None,
    progress: bool = True,
) -> ImportSummary:
    """Convert every RLBench episode under ``src`` and append it to the demo file ``dst``.

    Episodes already in ``dst`` (same source folder) are skipped, so an interrupted import resumes.
    A bad episode raises :class:`DataError` naming it; demos written before it stay in ``dst``.
    """
    src = Path(src)
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such folder")
    episodes = find_episodes(src)
    if not episodes:
        raise DataError(f"{src}: no RLBench episode (no low_dim_obs.pkl below it)")
    done = set()
    if Path(dst).exists():
        with DemoReader(dst) as reader:
            done = {view.metadata.get("source") for view in reader}
    summary = ImportSummary()
    with DemoWriter(dst) as writer:
        for episode in progress_bar(episodes, desc="import rlbench", unit="episode", disable=not progress):
            if str(episode.resolve()) in done:
                summary.skipped.append(str(episode))
                continue
            demo = load_episode(episode, cameras, task, all_frames, keypose_config)
            summary.written.append(writer.append(demo))
    return summary
