"""Hand-eye calibration of an RGB-D camera from ChArUco board images, on OpenCV, and the calibration file.

Two set-ups (:data:`SETUPS`):

- ``eye-to-hand``: a fixed camera, the board held by the gripper -> ``T_base_camera`` (4, 4);
- ``eye-in-hand``: the wrist camera, the board fixed on the table -> ``T_ee_camera`` (4, 4), composed with
  the current end-effector pose by :func:`act3d.real_robot.sensors.wrist_camera_extrinsics`.

Per image: ChArUco corners (``cv2.aruco.CharucoDetector``), the board pose (``cv2.solvePnP``); intrinsics are
given or fitted to the same corners (``cv2.calibrateCamera``, pinhole: the images must be undistorted, as
RGB-D cameras deliver them); then ``cv2.calibrateHandEye`` (every method OpenCV has; the one with the lowest
reprojection error is kept). The check: board corners predicted through the whole chain (robot pose,
hand-eye result, the board's fitted pose) against the detected ones, in pixels per image.

Conventions as in :mod:`act3d.geometry`: metres, quaternions xyzw, OpenCV camera axes (x right, y down,
z forward), the base frame is the one the robot reports its end-effector pose in. OpenCV is imported only
by the functions that detect and calibrate (without it, ``act3d calibrate`` says ``pip install
'act3d[calibrate]'``): reading a calibration file (:func:`camera_calibration`) needs numpy only.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from act3d import geometry
from act3d.atomic import write_text
from act3d.errors import ConfigError, DataError
from act3d.real_robot.sensors import transform_from_translation_quat, wrist_camera_extrinsics

#: eye-to-hand: a fixed camera, board on the gripper; eye-in-hand: the wrist camera, board on the table
SETUPS = ("eye-to-hand", "eye-in-hand")
FORMAT = "act3d.calibration"
VERSION = 1
#: corners an image needs for its board pose to count
MIN_CORNERS = 6


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: squares_x x squares_y squares of square_length metres, ArUco markers of marker_length
    metres from OpenCV's predefined ``dictionary`` (e.g. ``DICT_5X5_100``). The default prints on A4
    (28 x 20 cm); measure the printed squares and give the measured length."""

    squares_x: int = 7
    squares_y: int = 5
    square_length: float = 0.04
    marker_length: float = 0.03
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self):
        for name in ("squares_x", "squares_y"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 3):
                raise ConfigError(f"board.{name}: expected an integer >= 3, got {getattr(self, name)!r}")
        if not 0 < self.square_length < 1:
            raise ConfigError(f"board.square_length: expected metres in (0, 1), got {self.square_length}")
        if not 0 < self.marker_length < self.square_length:
            raise ConfigError(f"board.marker_length: expected metres in (0, square_length={self.square_length}), "
                              f"got {self.marker_length}")
        if not (isinstance(self.dictionary, str) and self.dictionary.startswith("DICT_")):
            raise ConfigError(f"board.dictionary: expected an OpenCV ArUco dictionary name such as DICT_5X5_100, "
                              f"got {self.dictionary!r}")

    def board(self):
        """The ``cv2.aruco.CharucoBoard`` (OpenCV >= 4.6 layout)."""
        import cv2
        if not hasattr(cv2.aruco, self.dictionary):
            raise ConfigError(f"board.dictionary: not an OpenCV ArUco dictionary: {self.dictionary!r} "
                              "(e.g. DICT_4X4_50, DICT_5X5_100, DICT_6X6_250)")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_length, self.marker_length,
                                      dictionary)


@dataclass(frozen=True)
class View:
    """One board image: ``name`` (its file name), ``image`` (H, W) uint8 grey or (H, W, 3) uint8 BGR,
    ``T_base_ee`` (4, 4) the end-effector pose at which it was taken."""

    name: str
    image: np.ndarray
    T_base_ee: np.ndarray


@dataclass
class Calibration:
    """A calibrated camera. ``T`` is T_base_camera (eye-to-hand) or T_ee_camera (eye-in-hand), OpenCV axes;
    ``T_board`` the board's fitted pose (T_ee_board, resp. T_base_board). Per image (by file name):
    ``reprojection_px`` RMS pixel error of the corners predicted through robot pose + ``T`` + ``T_board``,
    ``pnp_reprojection_px`` that of the image's own board pose, ``residual_mm`` / ``residual_deg`` how far the
    image's board pose, carried through the chain, lies from ``T_board``."""

    camera: str
    setup: str
    K: np.ndarray
    T: np.ndarray
    image_size: tuple[int, int]
    T_board: np.ndarray
    intrinsics: str
    method: str
    board: BoardSpec
    reprojection_px: dict[str, float]
    pnp_reprojection_px: dict[str, float]
    residual_mm: dict[str, float]
    residual_deg: dict[str, float]

    @property
    def rms_reprojection_px(self) -> float:
        return float(np.sqrt(np.mean(np.square(list(self.reprojection_px.values())))))

    def extrinsics(self, ee_position=None, ee_quat=None) -> np.ndarray:
        """(4, 4) T_base_camera; eye-in-hand needs the current end-effector pose (position (3,) m, quat xyzw)."""
        if self.setup == "eye-to-hand":
            return self.T.copy()
        if ee_position is None or ee_quat is None:
            raise ConfigError(f"{self.camera}: an eye-in-hand calibration needs the end-effector pose "
                              "(ee_position, ee_quat) to give T_base_camera")
        return wrist_camera_extrinsics(ee_position, ee_quat, self.T)


# -- input -------------------------------------------------------------------------------------------


def _read_json(path: Path, what: str):
    """The parsed JSON of ``path``; a missing file stays FileNotFoundError, anything unreadable is a
    DataError naming the file ("not a readable <what>")."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: not a readable {what} ({err})") from err


def read_poses(path: str | Path) -> dict[str, np.ndarray]:
    """A poses file -> image file name -> T_base_ee (4, 4).

    JSON object: ``{"000.png": {"position": [x, y, z], "quat": [x, y, z, w]}, ...}``, the end-effector pose
    (metres, unit quaternion xyzw) in the robot base frame, as ``Robot.get_observation`` reports it.
    """
    path = Path(path)
    raw = _read_json(path, "JSON file")
    if not isinstance(raw, dict) or not raw:
        raise DataError(f"{path}: expected an object image name -> {{'position': [3], 'quat': [4]}}")
    poses = {}
    for name, pose in raw.items():
        if not isinstance(pose, dict) or set(pose) != {"position", "quat"}:
            raise DataError(f"{path}: {name}: expected {{'position': [x, y, z], 'quat': [x, y, z, w]}}, got {pose!r}")
        try:
            poses[name] = transform_from_translation_quat(pose["position"], pose["quat"], field=name)
        except (ValueError, TypeError) as err:
            raise DataError(f"{path}: {err}") from err
    return poses


def read_views(folder: str | Path, poses_path: str | Path | None = None) -> list[View]:
    """Every ``*.png`` in ``folder`` (sorted by name) with its pose from ``poses_path`` (default
    ``folder/poses.json``, see :func:`read_poses`); each image must have a pose and each pose an image."""
    import cv2
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: not a folder of board images")
    poses = read_poses(folder / "poses.json" if poses_path is None else poses_path)
    images = sorted(p.name for p in folder.glob("*.png"))
    missing = [n for n in images if n not in poses]
    if missing:
        raise DataError(f"{folder / missing[0]}: no pose in the poses file ({len(missing)} images without one)")
    orphans = [n for n in poses if n not in images]
    if orphans:
        raise DataError(f"{folder / orphans[0]}: in the poses file but no such image ({len(orphans)} poses "
                        f"without an image, {len(images)} images)")
    views = []
    for name in images:
        image = cv2.imread(str(folder / name), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DataError(f"{folder / name}: not a readable image")
        views.append(View(name, image, poses[name]))
    return views


# -- calibration -------------------------------------------------------------------------------------


def _detect(views: list[View], board: BoardSpec) -> tuple[list, list, list[str]]:
    """Object points (N, 3) and image points (N, 2) per view with >= MIN_CORNERS corners; names of the others."""
    import cv2
    cv_board = board.board()
    detector = cv2.aruco.CharucoDetector(cv_board)
    found, bad = [], []
    size = None
    for v in views:
        image = np.asarray(v.image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise DataError(f"{v.name}: expected an (H, W) or (H, W, 3) uint8 image, got {image.dtype} {image.shape}")
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if size is None:
            size = gray.shape[::-1]
        elif gray.shape[::-1] != size:
            raise DataError(f"{v.name}: image size {gray.shape[1]}x{gray.shape[0]} differs from the first "
                            f"image's {size[0]}x{size[1]}")
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < MIN_CORNERS:
            bad.append(v.name)
            continue
        obj, img = cv_board.matchImagePoints(corners, ids)
        found.append((v, obj.reshape(-1, 3).astype(np.float64), img.reshape(-1, 2).astype(np.float64)))
    return found, bad, size


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.reshape(t, 3)
    return T


def _mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    """Average of rigid transforms: mean translation, sign-aligned normalised mean quaternion."""
    q = geometry.matrix_to_quat(np.stack([T[:3, :3] for T in Ts]))
    q = q * np.sign(np.sum(q * q[:1], axis=-1, keepdims=True))
    return geometry.make_transform(np.mean([T[:3, 3] for T in Ts], axis=0), geometry.quat_normalize(q.mean(axis=0)))


def _rms_px(cv2, obj, img, T_camera_board, K) -> float:
    rvec, _ = cv2.Rodrigues(T_camera_board[:3, :3])
    projected, _ = cv2.projectPoints(obj, rvec, T_camera_board[:3, 3], K, None)
    return float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img) ** 2, axis=1))))


def calibrate(views: list[View], setup: str, camera: str, board: BoardSpec | None = None,
              K: np.ndarray | None = None, min_views: int = 5, max_error_px: float = 2.0) -> Calibration:
    """Hand-eye calibration from board views (see the module docstring). ``K`` (3, 3) pixels, or None to fit
    it. Raises :class:`DataError` when fewer than ``min_views`` images show the board (naming those that do
    not) or when an image's chain reprojection error exceeds ``max_error_px`` (naming the bad images)."""
    import cv2
    board = board or BoardSpec()
    if setup not in SETUPS:
        raise ConfigError(f"setup: expected one of {SETUPS}, got {setup!r}")
    if min_views < 3:
        raise ConfigError(f"min_views: hand-eye calibration needs at least 3 views, got {min_views}")
    found, bad, size = _detect(views, board)
    if len(found) < min_views:
        raise DataError(f"{camera}: the board ({board.squares_x}x{board.squares_y} {board.dictionary}) is found in "
                        f"{len(found)} of {len(views)} images, need {min_views}; not found in: "
                        f"{', '.join(bad) or '-'}")
    if K is None:
        flags = (cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
        _, K, _, _, _ = cv2.calibrateCamera([o.astype(np.float32) for _, o, _ in found],
                                            [i.astype(np.float32) for _, _, i in found], size, None,
                                            np.zeros(5), flags=flags)
        intrinsics = "calibrated"
    else:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ConfigError(f"intrinsics: expected a (3, 3) matrix with fx, fy > 0, got {K.tolist()}")
        intrinsics = "given"
    T_camera_board, pnp_px = [], {}
    for v, obj, img in found:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, None)
        if not ok:
            raise DataError(f"{v.name}: no board pose (cv2.solvePnP failed)")
        T_camera_board.append(_pose(cv2.Rodrigues(rvec)[0], tvec))
        pnp_px[v.name] = _rms_px(cv2, obj, img, T_camera_board[-1], K)
    # eye-in-hand solves AX = XB with A from T_base_ee; eye-to-hand the same with T_ee_base (the board rides
    # on the gripper, the camera is fixed): X = T_ee_camera, resp. T_base_camera
    T_robot = [v.T_base_ee if setup == "eye-in-hand" else geometry.invert_transform(v.T_base_ee)
               for v, _, _ in found]
    R_a, t_a = [T[:3, :3] for T in T_robot], [T[:3, 3] for T in T_robot]
    R_b, t_b = [T[:3, :3] for T in T_camera_board], [T[:3, 3] for T in T_camera_board]
    best = None
    methods = {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK,
               "horaud": cv2.CALIB_HAND_EYE_HORAUD, "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
               "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}
    for method, flag in methods.items():
        R, t = cv2.calibrateHandEye(R_a, t_a, R_b, t_b, method=flag)
        if R is None or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
            continue
        X = _pose(R, t)
        # the board pose each image implies (T_base_board, resp. T_ee_board), and their consensus
        T_board_each = [A @ X @ B for A, B in zip(T_robot, T_camera_board, strict=True)]
        T_board = _mean_pose(T_board_each)
        px = {v.name: _rms_px(cv2, obj, img, geometry.invert_transform(A @ X) @ T_board, K)
              for (v, obj, img), A in zip(found, T_robot, strict=True)}
        rms = float(np.sqrt(np.mean(np.square(list(px.values())))))
        if best is None or rms < best[0]:
            best = (rms, method, X, T_board, T_board_each, px)
    if best is None:
        raise DataError(f"{camera}: cv2.calibrateHandEye found no solution (are the poses varied enough?)")
    _, method, X, T_board, T_board_each, px = best
    residual_mm, residual_deg = {}, {}
    for (v, _, _), T in zip(found, T_board_each, strict=True):
        residual_mm[v.name] = float(np.linalg.norm(T[:3, 3] - T_board[:3, 3]) * 1000)
        R = T_board[:3, :3].T @ T[:3, :3]
        residual_deg[v.name] = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    too_poor = [name for name, e in px.items() if e > max_error_px]
    if too_poor:
        worst = ", ".join(f"{n} ({px[n]:.2f} px)" for n in sorted(too_poor, key=px.get, reverse=True))
        raise DataError(f"{camera}: reprojection error above {max_error_px} px in {len(too_poor)} of {len(px)} "
                        f"images: {worst}; retake or drop them (robot pose and image out of step, board moved, "
                        "blur)")
    return Calibration(camera=camera, setup=setup, K=K, T=X, image_size=tuple(int(s) for s in size), T_board=T_board,
                       intrinsics=intrinsics, method=method, board=board, reprojection_px=px,
                       pnp_reprojection_px=pnp_px, residual_mm=residual_mm, residual_deg=residual_deg)


# -- the calibration file ----------------------------------------------------------------------------


def _target_key(setup: str) -> tuple[str, str]:
    """(key of the camera transform, key of the board transform) in the file."""
    return ("T_base_camera", "T_ee_board") if setup == "eye-to-hand" else ("T_ee_camera", "T_base_board")


def write_calibration(path: str | Path, calib: Calibration) -> None:
    """Write ``calib`` as JSON (atomically): format, version, camera, setup, image_size [W, H], K (3, 3),
    T_base_camera (eye-to-hand) or T_ee_camera (eye-in-hand) (4, 4), the board and its fitted pose, and the
    per-image errors."""
    camera_key, board_key = _target_key(calib.setup)
    doc = {
        "format": FORMAT, "version": VERSION, "camera": calib.camera, "setup": calib.setup,
        "image_size": list(calib.image_size), "K": calib.K.tolist(), camera_key: calib.T.tolist(),
        "intrinsics": calib.intrinsics, "method": calib.method, "board": asdict(calib.board),
        board_key: calib.T_board.tolist(),
        "reprojection_px": {"rms": calib.rms_reprojection_px, "per_image": calib.reprojection_px},
        "pnp_reprojection_px": calib.pnp_reprojection_px,
        "residuals": {"translation_mm": calib.residual_mm, "rotation_deg": calib.residual_deg},
    }
    write_text(Path(path), json.dumps(doc, indent=1) + "\n")


def _matrix(path: Path, doc: dict, key: str, shape: tuple[int, int]) -> np.ndarray:
    try:
        M = np.asarray(doc[key], dtype=np.float64)
    except KeyError:
        raise DataError(f"{path}: {key}: missing") from None
    except (TypeError, ValueError):
        raise DataError(f"{path}: {key}: expected a {shape} matrix of numbers") from None
    if M.shape != shape or not np.all(np.isfinite(M)):
        raise DataError(f"{path}: {key}: expected a finite {shape} matrix, got shape {M.shape}")
    return M


def read_calibration(path: str | Path) -> Calibration:
    """Read a file written by :func:`write_calibration`; numpy only. Errors name the file and the field."""
    path = Path(path)
    doc = _read_json(path, "calibration file")
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise DataError(f"{path}: format: expected {FORMAT!r} (a file written by `act3d calibrate`)")
    if doc.get("version") != VERSION:
        raise DataError(f"{path}: version: expected {VERSION}, got {doc.get('version')!r}")
    setup = doc.get("setup")
    if setup not in SETUPS:
        raise DataError(f"{path}: setup: expected one of {SETUPS}, got {setup!r}")
    if not isinstance(doc.get("camera"), str) or not doc["camera"]:
        raise DataError(f"{path}: camera: expected a camera name, got {doc.get('camera')!r}")
    camera_key, board_key = _target_key(setup)
    K = _matrix(path, doc, "K", (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"{path}: K: fx and fy must be > 0, got {K[0, 0]}, {K[1, 1]}")
    T = _matrix(path, doc, camera_key, (4, 4))
    if not geometry.is_rigid_transform(T):
        raise DataError(f"{path}: {camera_key}: not a rigid transform")
    size = doc.get("image_size")
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(s, int) and s > 0 for s in size)):
        raise DataError(f"{path}: image_size: expected [width, height] in pixels, got {size!r}")
    residuals = doc.get("residuals") or {}
    try:
        return Calibration(
            camera=doc["camera"], setup=setup, K=K, T=T, image_size=(size[0], size[1]),
            T_board=_matrix(path, doc, board_key, (4, 4)), intrinsics=str(doc.get("intrinsics", "")),
            method=str(doc.get("method", "")), board=BoardSpec(**doc["board"]),
            reprojection_px=dict(doc["reprojection_px"]["per_image"]),
            pnp_reprojection_px=dict(doc["pnp_reprojection_px"]),
            residual_mm=dict(residuals["translation_mm"]), residual_deg=dict(residuals["rotation_deg"]))
    except (KeyError, TypeError, ConfigError) as err:
        raise DataError(f"{path}: malformed calibration record ({err})") from err


def camera_calibration(path: str | Path, ee_position=None, ee_quat=None) -> tuple[np.ndarray, np.ndarray]:
    """A calibration file -> (K (3, 3), T_base_camera (4, 4)), the ``intrinsics`` and ``extrinsics`` of
    :func:`act3d.real_robot.sensors.camera_view`. An eye-in-hand (wrist) camera needs the end-effector pose the
    frame was taken at (position (3,) metres, quat (4,) xyzw)."""
    calib = read_calibration(path)
    return calib.K, calib.extrinsics(ee_position, ee_quat)
