"""Import RLBench demonstrations without RLBench or PyRep installed.

An RLBench episode folder holds ``<cam>_rgb/<i>.png``, ``<cam>_depth/<i>.png`` (i = control step),
``low_dim_obs.pkl`` (an ``rlbench.demo.Demo`` of ``rlbench.backend.observation.Observation``, images
stripped), ``variation_descriptions.pkl`` (list of str) and ``variation_number.pkl`` (int; older
datasets keep the descriptions in the ``variation<N>`` folder and the number in its name). Layout:
``<task>/variation<N>/episodes/episode<M>/`` or ``<task>/all_variations/episodes/episode<M>/``.

Conversions, each tested:
- Pickles are read by :mod:`act3d.data.rlbench_pickle`: restricted (RLBench's two classes map to plain
  stand-ins, a few numpy reconstructors are allowed, anything else is refused with the class named)
  and bounded by its ``MAX_*`` limits, so no allowed type can become a memory bomb.
- Every field read is checked (type, shape, finite values) before numpy sees it; a malformed one
  raises :class:`DataError` naming the episode, the observation and the field.
- Depth PNG: RGB encodes a 24-bit integer ``R << 16 | G << 8 | B`` = round(d * (2^24 - 1)) with d the
  depth normalised over the camera's clip range; metres = near + d * (far - near), with near / far
  from ``misc['<cam>_camera_near' / '_far']`` of that step's observation. PNG sizes are checked
  before decoding.
- Cameras: ``misc['<cam>_camera_intrinsics']`` (3, 3) and ``misc['<cam>_camera_extrinsics']`` (4, 4,
  camera-to-world). PyRep's intrinsics have negative focal lengths: its camera frame is CoppeliaSim's
  (x left, y up, z forward). For each negative focal length we negate it and the matching camera axis
  (column of the rotation), which gives OpenCV axes and the same pixels.
- Quaternions: ``gripper_pose`` is (x, y, z, qx, qy, qz, qw); RLBench is xyzw like this project, so
  the quaternion is copied unchanged (normalised).
- ``ignore_collisions``: PerAct's RLBench fork records it in every observation; upstream RLBench's
  ``Observation`` has no such attribute. An episode without it gets ``default_ignore_collisions``
  (default False: upstream RLBench plans a waypoint with collision checking unless the task marks it
  ``ignore_collision``, so checking is what most recorded steps did, and it is the safe value to
  replay); :class:`ImportSummary` lists those episodes so the caller reports it once.
"""

from __future__ import annotations

import os
import re
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from act3d.data.keyposes import KeyposeConfig, detect_keyposes
from act3d.data.rlbench_pickle import RLBenchDemo, RLBenchObservation, first_line, load_pickle
from act3d.data.schema import CameraFrames, DataError, Demo, validate_demo
from act3d.data.store import DemoReader, DemoWriter
from act3d.geometry import is_rigid_transform, quat_normalize
from act3d.progress import progress_bar

DEPTH_SCALE = 2**24 - 1

MAX_FIELD_VALUES = 4096  # numbers in one observation field (gripper_pose, a misc matrix, ...)
MAX_PNG_PIXELS = 4096 * 4096  # width x height of one PNG, read from its header before decoding

# ----------------------------------------------------------------------------------------------
# Fields
# ----------------------------------------------------------------------------------------------

_NUMBER_TYPES = (bool, int, float, np.bool_, np.integer, np.floating)


def _what(value) -> str:
    """``value`` in a few words, for messages (never its repr: it may be huge)."""
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape} dtype {value.dtype}"
    name = type(value).__name__
    article = "an" if name[0] in "aeiou" else "a"
    return f"{article} {name} of {len(value)}" if isinstance(value, list | tuple) else f"{article} {name}"


def _plain_numbers(value) -> bool:
    """True when ``value`` is a number, a numeric array or a list / tuple of those at most two levels
    deep, with at most MAX_FIELD_VALUES numbers. Checked before numpy sees the value: numpy's shape
    discovery walks shared references as a tree, so a 13 KB pickle could make it allocate gigabytes."""
    count = 0
    todo = [(value, 0)]
    while todo:
        item, level = todo.pop()
        if isinstance(item, _NUMBER_TYPES):
            count += 1
        elif isinstance(item, np.ndarray):
            if item.dtype.kind not in "biuf" or item.ndim > 2 - level:
                return False
            count += item.size
        elif isinstance(item, list | tuple) and level < 2:
            if count + len(item) > MAX_FIELD_VALUES:
                return False
            todo.extend((x, level + 1) for x in item)
        else:
            return False
        if count > MAX_FIELD_VALUES:
            return False
    return True


def _numbers(value, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """One field -> float64 array of ``shape`` (``()``: one number, which may come as a size-1 array;
    ``None``: any size). Raises :class:`DataError` starting with ``name`` for anything else."""
    want = {(): "a number", (None,): "a vector of numbers"}.get(shape) or (
        f"{shape[0]} numbers" if len(shape) == 1 else f"a {'x'.join(map(str, shape))} matrix of numbers"
    )
    arr = None
    if _plain_numbers(value):
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (ValueError, TypeError, OverflowError):
            arr = None
    if arr is not None and shape == () and arr.size == 1:
        arr = arr.reshape(())
    if (
        arr is None
        or arr.ndim != len(shape)
        or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True))
    ):
        raise DataError(f"{name}: must be {want}, got {_what(value)}")
    if shape == (None,) and arr.size == 0:
        raise DataError(f"{name}: must be {want}, got an empty one")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{name}: has non-finite values")
    return arr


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
        if not isinstance(number, int | np.integer) or isinstance(number, bool | np.bool_):
            raise DataError(f"{where}: {path.name}: must hold an int, got {_what(number)}")
        if not 0 <= number < 2**31:
            raise DataError(f"{where}: {path.name}: variation must lie in [0, 2**31), got {number}")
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
            if (
                not isinstance(desc, list | tuple)
                or not desc
                or not all(isinstance(s, str) and s for s in desc)
            ):
                raise DataError(f"{where}: {path}: must hold a non-empty list of non-empty strings")
            return list(desc)
    raise DataError(
        f"{where}: missing variation_descriptions.pkl (looked in the episode and variation folders)"
    )


def _load_png(path: Path, where: str, shape: tuple[int, int] | None) -> np.ndarray:
    """(H, W, 3) uint8; the size is checked from the header (against MAX_PNG_PIXELS and ``shape``)
    before any pixel is decoded."""
    name = f"{where}: {path}"
    if not path.is_file():
        raise DataError(f"{name}: missing image" if not path.exists() else f"{name}: not a regular file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path, formats=["PNG"]) as im:
                w, h = im.size
                if w * h > MAX_PNG_PIXELS:
                    raise DataError(f"{name}: {w}x{h} (WxH) is over the limit of {MAX_PNG_PIXELS:,} pixels")
                if shape is not None and (h, w) != shape:
                    raise DataError(f"{name} is {w}x{h} (WxH), expected {shape[1]}x{shape[0]}")
                arr = np.asarray(im.convert("RGB") if im.mode in ("RGBA", "P") else im)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as err:
        raise DataError(f"{name}: refused as a decompression bomb ({err})") from None
    except (OSError, ValueError, SyntaxError, EOFError, struct.error) as err:
        if isinstance(err, DataError):
            raise
        raise DataError(f"{name}: cannot read image: {first_line(err)}") from None
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise DataError(f"{name} must be an 8-bit RGB PNG, got shape {arr.shape} {arr.dtype}")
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


class _Observations:
    """The checked observations of one episode; every error names the episode, step and field."""

    def __init__(self, raw, where: str):
        self.where = f"{where}: low_dim_obs.pkl"
        if not isinstance(raw, RLBenchDemo):
            raise DataError(f"{self.where}: holds {_what(raw)}, expected an rlbench.demo.Demo")
        obs = vars(raw).get("_observations", None)
        if not isinstance(obs, list | tuple):
            raise DataError(f"{self.where}: _observations: must be a list of observations, got {_what(obs)}")
        if not obs:
            raise DataError(f"{where}: low_dim_obs.pkl holds no observations (zero frames)")
        for t, o in enumerate(obs):
            if not isinstance(o, RLBenchObservation):
                raise DataError(f"{self.where}: observation {t}: is {_what(o)}, expected an Observation")
        self.obs = list(obs)

    def __len__(self) -> int:
        return len(self.obs)

    def has(self, t: int, name: str) -> bool:
        return name in vars(self.obs[t])

    def get(self, t: int, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
        if not self.has(t, name):
            raise DataError(f"{self.where}: observation {t}: {name}: missing")
        return _numbers(vars(self.obs[t])[name], f"{self.where}: observation {t}: {name}", shape)

    def stack(self, name: str, size: int | None) -> np.ndarray:
        """(T, size) float64 of one per-step vector (``size`` None: that of step 0, the same at every step)."""
        rows = [self.get(0, name, (size,))]
        for t in range(1, len(self)):
            rows.append(self.get(t, name, (rows[0].shape[0],)))
        return np.stack(rows)

    def flags(self, name: str) -> np.ndarray:
        """(T,) float64 of a per-step number in [0, 1] (gripper_open, ignore_collisions)."""
        values = []
        for t in range(len(self)):
            v = float(self.get(t, name, ()))
            if not 0 <= v <= 1:
                raise DataError(f"{self.where}: observation {t}: {name}: must lie in [0, 1], got {v:g}")
            values.append(v)
        return np.array(values)

    def misc(self, t: int, key: str, shape: tuple[int, ...]) -> np.ndarray:
        misc = vars(self.obs[t]).get("misc", None)
        name = f"{self.where}: observation {t}: misc"
        if not isinstance(misc, dict):
            raise DataError(f"{name}: must be a dict, got {_what(misc)}")
        if key not in misc:
            raise DataError(f"{name}[{key!r}]: missing")
        return _numbers(misc[key], f"{name}[{key!r}]", shape)

    def camera(self, t: int, cam: str) -> tuple[float, float, np.ndarray, np.ndarray]:
        """near, far (m), K (3, 3) and T_world_camera (4, 4) as PyRep stores them, checked."""
        key = f"{cam}_camera"
        near, far = (float(self.misc(t, f"{key}_{n}", ())) for n in ("near", "far"))
        if not 0 <= near < far:
            raise DataError(
                f"{self.where}: observation {t}: misc[{key + '_near'!r}] / misc[{key + '_far'!r}]: "
                f"need 0 <= near < far, got near {near}, far {far}"
            )
        K = self.misc(t, f"{key}_intrinsics", (3, 3))
        if K[0, 0] == 0 or K[1, 1] == 0 or not np.allclose(K[2], [0, 0, 1]):
            raise DataError(
                f"{self.where}: observation {t}: misc[{key + '_intrinsics'!r}]: need non-zero "
                "focal lengths and last row [0, 0, 1]"
            )
        T_wc = self.misc(t, f"{key}_extrinsics", (4, 4))
        if not is_rigid_transform(T_wc):
            raise DataError(
                f"{self.where}: observation {t}: misc[{key + '_extrinsics'!r}]: not a rigid transform"
            )
        return near, far, K, T_wc

    def ignore_collisions(self) -> np.ndarray | None:
        """(T,) recorded values, or None when no observation records it (upstream RLBench)."""
        present = [self.has(t, "ignore_collisions") for t in range(len(self))]
        if not any(present):
            return None
        if not all(present):
            t = present.index(False)
            raise DataError(
                f"{self.where}: observation {t}: ignore_collisions: missing (other observations have it)"
            )
        return self.flags("ignore_collisions")


def load_episode(
    episode: str | os.PathLike,
    cameras: list[str] | None = None,
    task: str | None = None,
    all_frames: bool = False,
    keypose_config: KeyposeConfig | None = None,
    default_ignore_collisions: bool = False,
) -> Demo:
    """One RLBench episode folder -> :class:`Demo` (frames at step 0 and every keypose, or every step).

    ``default_ignore_collisions`` fills ``ignore_collisions`` when the episode records none (upstream
    RLBench); ``metadata['ignore_collisions_recorded']`` says which happened.
    """
    episode = Path(episode)
    where = f"episode {episode}"
    task = _task_name(episode, task)
    obs = _Observations(load_pickle(episode / "low_dim_obs.pkl", where), where)

    pose = obs.stack("gripper_pose", 7)
    with np.errstate(over="ignore"):
        quat_norm = np.linalg.norm(pose[:, 3:], axis=1)
    if not np.all((quat_norm > 1e-6) & np.isfinite(quat_norm)):
        t = int(np.argmin((quat_norm > 1e-6) & np.isfinite(quat_norm)))
        raise DataError(
            f"{obs.where}: observation {t}: gripper_pose: quaternion (qx, qy, qz, qw) has zero norm"
        )
    grip = obs.flags("gripper_open").astype(np.float32)
    joint_vel = obs.stack("joint_velocities", None)
    joint_pos = obs.stack("joint_positions", joint_vel.shape[1])
    ignore = obs.ignore_collisions()
    recorded = ignore is not None
    if not recorded:
        ignore = np.full(len(obs), float(default_ignore_collisions))
    keyposes = detect_keyposes(grip, joint_vel, keypose_config)
    frames = np.arange(len(obs)) if all_frames else np.unique(np.concatenate([[0], keyposes]))

    cams = {}
    for cam in _cameras(episode, cameras, where):
        rgb, depth, Ks, Ts = [], [], [], []
        shape = None
        for t in frames:
            near, far, K, T_wc = obs.camera(int(t), cam)
            rgb.append(_load_png(episode / f"{cam}_rgb" / f"{t}.png", where, shape))
            shape = rgb[-1].shape[:2]
            depth.append(
                decode_depth(_load_png(episode / f"{cam}_depth" / f"{t}.png", where, shape), near, far)
            )
            K, T_wc = to_opencv_camera(K, T_wc)
            Ks.append(K)
            Ts.append(T_wc)
        cams[cam] = CameraFrames(np.stack(rgb), np.stack(depth), np.stack(Ks), np.stack(Ts))

    demo = Demo(
        task=task,
        variation=_variation(episode, where),
        instructions=_descriptions(episode, where),
        ee_position=pose[:, :3],
        ee_quat=quat_normalize(pose[:, 3:]),
        gripper_open=grip,
        joint_positions=joint_pos,
        joint_velocities=joint_vel,
        ignore_collisions=ignore.astype(np.float32),
        frame_indices=frames.astype(np.int64),
        cameras=cams,
        keypose_indices=keyposes,
        metadata={
            "source": str(episode.resolve()),
            "importer": "rlbench",
            "ignore_collisions_recorded": recorded,
        },
    )
    problems = validate_demo(demo)  # what no field check above covers (e.g. a camera folder's name)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise DataError(f"{where}: converted demo: {problems[0]}{more}")
    return demo


@dataclass
class ImportSummary:
    written: list[int] = field(default_factory=list)  # demo indices in the destination
    skipped: list[str] = field(default_factory=list)  # episodes already imported
    # written episodes that record no ignore_collisions (upstream RLBench): they got the default
    ignore_collisions_defaulted: list[str] = field(default_factory=list)


def import_rlbench(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    cameras: list[str] | None = None,
    task: str | None = None,
    all_frames: bool = False,
    keypose_config: KeyposeConfig | None = None,
    progress: bool = True,
    default_ignore_collisions: bool = False,
) -> ImportSummary:
    """Convert every RLBench episode under ``src`` and append it to the demo file ``dst``.

    Episodes already in ``dst`` (same source folder) are skipped, so an interrupted import resumes.
    A bad episode raises :class:`DataError` naming it; demos written before it stay in ``dst``.
    Episodes without ``ignore_collisions`` get ``default_ignore_collisions`` (see the module doc) and
    are listed in ``ImportSummary.ignore_collisions_defaulted``.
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
            demo = load_episode(episode, cameras, task, all_frames, keypose_config, default_ignore_collisions)
            summary.written.append(writer.append(demo))
            if not demo.metadata["ignore_collisions_recorded"]:
                summary.ignore_collisions_defaulted.append(str(episode))
    return summary
