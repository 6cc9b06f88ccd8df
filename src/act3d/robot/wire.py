"""What the policy server and its clients send each other: msgpack messages carrying numpy arrays, and the
request / response schema with its validation.

Arrays travel as the msgpack-numpy convention of current robot-learning policy servers: a map
``{"__ndarray__": True, "dtype": "<f4", "shape": [H, W], "data": <raw C-order bytes>}``. Only plain numeric
dtypes decode (no object arrays, so no pickle).

Requests (one msgpack map per WebSocket binary message)::

    {"type": "info"}
    {"type": "predict", "id": <optional, echoed>,
     "cameras": {name: {"rgb": uint8 (H, W, 3), "depth": (H, W) uint16 if depth_unit == "mm" else float32/64,
                        "depth_unit": "mm" | "m", "intrinsics": (3, 3) pixels,
                        "extrinsics": (4, 4) T_world_camera (OpenCV axes)}},
     "instruction": str, "ee_position": (3,) metres, "ee_quat": (4,) xyzw, "gripper_open": 0..1}

Responses: ``{"ok": True, "type": ..., ...}`` (see :func:`keypose_response`, the server's info) or
``{"ok": False, "id": ..., "error": {"code", "field", "message"}}`` with ``code`` one of :data:`ERROR_CODES`.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

from act3d import geometry
from act3d.errors import FieldError, ObservationError, OutOfWorkspaceError
from act3d.robot.sensors import DEPTH_UNITS, depth_to_metres, depth_to_millimetres
from act3d.types import CameraObservation, Keypose, Observation
from act3d.views import check_view

PROTOCOL_VERSION = 1
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_MAX_SIZE = 64 * 2**20  # bytes: four 1280x720 RGB + uint16 depth views are ~18 MiB
TOKEN_ENV = "ACT3D_TOKEN"  # environment variable holding the shared secret (a bearer token)
REQUEST_TYPES = ("info", "predict")
ERROR_CODES = ("bad_message", "bad_request", "out_of_workspace", "internal")
#: dtypes an array on the wire may have (little-endian or byte-order free).
WIRE_DTYPES = tuple(np.dtype(t) for t in ("bool", "uint8", "uint16", "int32", "int64", "float32", "float64"))
_CAMERA_KEYS = ("rgb", "depth", "depth_unit", "intrinsics", "extrinsics")
_PREDICT_KEYS = ("type", "id", "cameras", "instruction", "ee_position", "ee_quat", "gripper_open")


# ----------------------------------------------------------------------------------------------
# msgpack with numpy arrays
# ----------------------------------------------------------------------------------------------


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.newbyteorder("<") not in WIRE_DTYPES:
            raise TypeError(f"array dtype {obj.dtype} cannot go on the wire (allowed: {[str(d) for d in WIRE_DTYPES]})")
        arr = np.ascontiguousarray(obj, dtype=obj.dtype.newbyteorder("<"))
        return {"__ndarray__": True, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _decode(obj: dict) -> Any:
    if obj.get("__ndarray__") is not True:
        return obj
    try:
        dtype = np.dtype(obj["dtype"])
        shape = tuple(int(s) for s in obj["shape"])
        data = obj["data"]
    except (KeyError, TypeError, ValueError) as err:
        raise FieldError("message", f"malformed array (needs dtype, shape, data): {err}") from None
    if dtype not in WIRE_DTYPES or dtype.byteorder == ">":
        raise FieldError("message", f"array dtype {obj['dtype']!r} not allowed ({[d.str for d in WIRE_DTYPES]})")
    if not isinstance(data, bytes) or any(s < 0 for s in shape) or len(data) != math.prod(shape) * dtype.itemsize:
        raise FieldError("message", f"array data does not hold shape {list(shape)} of {dtype}")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()  # writable, owned


def pack(obj: Any) -> bytes:
    """Python / numpy object -> msgpack bytes (arrays as ``__ndarray__`` maps)."""
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def unpack(data: bytes) -> Any:
    """msgpack bytes -> object; raises :class:`FieldError` (field ``message``) on anything undecodable."""
    if not isinstance(data, bytes):
        raise FieldError("message", f"expected a binary msgpack message, got {type(data).__name__}")
    try:
        return msgpack.unpackb(data, object_hook=_decode, raw=False)
    except FieldError:
        raise
    except Exception as err:  # msgpack raises several unrelated types for corrupt input
        raise FieldError("message", f"not valid msgpack ({type(err).__name__}: {err})") from None


# ----------------------------------------------------------------------------------------------
# Request validation
# ----------------------------------------------------------------------------------------------


def _vector(msg: dict, key: str, n: int) -> np.ndarray:
    value = msg.get(key)
    if value is None:
        raise FieldError(key, "missing")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FieldError(key, f"expected {n} numbers, got {type(value).__name__}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise FieldError(key, f"expected {n} finite numbers, got {np.asarray(value).tolist()}")
    return arr


def _camera(name: str, cam: Any) -> CameraObservation:
    field = f"cameras[{name!r}]"
    if not isinstance(cam, dict):
        raise FieldError(field, f"expected a map with {list(_CAMERA_KEYS)}")
    unknown = sorted(set(cam) - set(_CAMERA_KEYS))
    if unknown:
        raise FieldError(f"{field}.{unknown[0]}", f"unknown field (expected {list(_CAMERA_KEYS)})")
    for key in _CAMERA_KEYS:
        if key not in cam:
            raise FieldError(f"{field}.{key}", "missing")
    for key in ("rgb", "depth", "intrinsics", "extrinsics"):
        if not isinstance(cam[key], np.ndarray):
            raise FieldError(f"{field}.{key}", f"expected a numpy array, got {type(cam[key]).__name__}")
    depth = depth_to_metres(cam["depth"], cam["depth_unit"], f"{field}.depth")
    K, T = cam["intrinsics"].astype(np.float64), cam["extrinsics"].astype(np.float64)
    return check_view(CameraObservation(rgb=cam["rgb"], depth=depth, intrinsics=K, extrinsics=T), field)


def decode_request(msg: Any) -> dict:
    """Validate a request's envelope: a map with a known ``type``. Returns it."""
    if not isinstance(msg, dict):
        raise FieldError("message", f"expected a msgpack map, got {type(msg).__name__}")
    if msg.get("type") not in REQUEST_TYPES:
        raise FieldError("type", f"expected one of {list(REQUEST_TYPES)}, got {msg.get('type')!r}")
    return msg


def decode_observation(msg: dict) -> Observation:
    """A ``predict`` request -> :class:`Observation` (depth in float32 metres, cameras at their own resolution).
    Raises :class:`FieldError` naming the first bad field."""
    unknown = sorted(set(msg) - set(_PREDICT_KEYS))
    if unknown:
        raise FieldError(unknown[0], f"unknown field (expected {list(_PREDICT_KEYS)})")
    cameras = msg.get("cameras")
    if not isinstance(cameras, dict) or not cameras:
        raise FieldError("cameras", "expected a non-empty map of camera name -> view")
    instruction = msg.get("instruction")
    if not isinstance(instruction, str) or not instruction.strip():
        raise FieldError("instruction", f"expected a non-empty string, got {instruction!r}")
    ee_position = _vector(msg, "ee_position", 3)
    ee_quat = _vector(msg, "ee_quat", 4)
    if not geometry.is_unit_quat(ee_quat, atol=1e-2):
        raise FieldError("ee_quat", f"expected a unit quaternion (x, y, z, w), got {ee_quat.tolist()}")
    grip = msg.get("gripper_open")
    if isinstance(grip, bool):
        grip = float(grip)
    if not isinstance(grip, int | float) or not 0.0 <= grip <= 1.0:
        raise FieldError("gripper_open", f"expected a number in [0, 1] (1 = open), got {grip!r}")
    return Observation(
        cameras={str(name): _camera(str(name), cam) for name, cam in cameras.items()},
        instruction=instruction, ee_position=ee_position, ee_quat=geometry.quat_normalize(ee_quat),
        gripper_open=float(grip),
    )


# ----------------------------------------------------------------------------------------------
# Client side: observation out, keypose in
# ----------------------------------------------------------------------------------------------


def encode_observation(obs: Observation, depth_unit: str = "mm") -> dict:
    """An :class:`Observation` -> a ``predict`` request. ``depth_unit="mm"`` sends uint16 millimetres (half the
    bytes of float32 metres, 0.5 mm rounding); ``"m"`` sends float32 metres unchanged."""
    if depth_unit not in DEPTH_UNITS:
        raise FieldError("depth_unit", f"expected one of {DEPTH_UNITS}, got {depth_unit!r}")
    cameras = {}
    for name, view in obs.cameras.items():
        depth = np.asarray(view.depth)
        if depth.dtype not in (np.float32, np.float64):
            raise FieldError(f"cameras[{name!r}].depth", f"expected float metres, got {depth.dtype}")
        cameras[name] = {
            "rgb": np.asarray(view.rgb),
            "depth": depth_to_millimetres(depth) if depth_unit == "mm" else depth.astype(np.float32, copy=False),
            "depth_unit": depth_unit,
            "intrinsics": np.asarray(view.intrinsics, dtype=np.float64),
            "extrinsics": np.asarray(view.extrinsics, dtype=np.float64),
        }
    return {
        "type": "predict", "cameras": cameras, "instruction": obs.instruction,
        "ee_position": np.asarray(obs.ee_position, dtype=np.float64),
        "ee_quat": np.asarray(obs.ee_quat, dtype=np.float64), "gripper_open": float(obs.gripper_open),
    }


def keypose_response(keypose: Keypose, timing: dict, request_id: Any = None, **extra: Any) -> dict:
    """The server's answer to ``predict``: the keypose, per-stage seconds, and ``extra`` fields."""
    info = keypose.info
    return {
        "ok": True, "type": "predict", "id": request_id, **extra,
        "keypose": {
            "position": np.asarray(keypose.position, dtype=np.float64),
            "quat": np.asarray(keypose.quat, dtype=np.float64),
            "gripper_open": bool(keypose.gripper_open), "ignore_collisions": bool(keypose.ignore_collisions),
            "gripper_open_probability": info.get("gripper_open_probability"),
            "ignore_collisions_probability": info.get("ignore_collisions_probability"),
        },
        "timing": timing,
    }


def decode_keypose(response: dict) -> Keypose:
    """A ``predict`` response -> :class:`Keypose`; ``info`` holds the timing and the probabilities."""
    kp = response["keypose"]
    info = {k: kp[k] for k in ("gripper_open_probability", "ignore_collisions_probability")}
    info["timing"] = dict(response.get("timing", {}))
    info["workspace_inside_fraction"] = response.get("workspace_inside_fraction")
    return Keypose(position=np.asarray(kp["position"], dtype=np.float64), quat=np.asarray(kp["quat"], np.float64),
                   gripper_open=bool(kp["gripper_open"]), ignore_collisions=bool(kp["ignore_collisions"]), info=info)


def error_response(err: Exception, request_id: Any = None) -> dict:
    """An exception -> an error response. :class:`FieldError` / :class:`ObservationError` name their field
    (``bad_request``, ``out_of_workspace``, or ``bad_message`` for undecodable bytes); anything else is ``internal``."""
    if isinstance(err, ObservationError):
        field = getattr(err, "field", None) or str(err).split(":", 1)[0]
        code = "out_of_workspace" if isinstance(err, OutOfWorkspaceError) else (
            "bad_message" if field == "message" else "bad_request")
    else:
        field, code = None, "internal"
    message = str(err) if code != "internal" else f"{type(err).__name__}: {err}"
    return {"ok": False, "id": request_id, "error": {"code": code, "field": field, "message": message}}
