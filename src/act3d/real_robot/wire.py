"""What the policy server and its clients send each other: msgpack messages carrying numpy arrays, and the
request / response schema with its validation.

Arrays travel as the msgpack-numpy convention of current robot-learning policy servers: a map
``{"__ndarray__": True, "dtype": "<f4", "shape": [H, W], "data": <raw C-order bytes>}``. The server also reads
the byte-string-keyed layouts of the common msgpack-numpy packers (:data:`ARRAY_LAYOUTS`): openpi's
``{b"__ndarray__": True, b"dtype", b"shape", b"data"}`` (numpy scalars ``{b"__npgeneric__": True, b"dtype",
b"data": value}``) and the ``msgpack_numpy`` package's ``{b"nd": True, b"type": "<f4", b"kind": b"",
b"shape", b"data"}`` (scalars ``{b"nd": False, b"type", b"data": <bytes>}``). Only plain numeric dtypes decode
(no object or structured arrays, so no pickle).

Requests (one msgpack map per WebSocket binary message)::

    {"type": "info"}
    {"type": "predict", "id": <optional, echoed>,
     "cameras": {name: {"rgb": uint8 (H, W, 3), "depth": (H, W) uint16 if depth_unit == "mm" else float32/64,
                        "depth_unit": "mm" | "m", "intrinsics": (3, 3) pixels,
                        "extrinsics": (4, 4) T_world_camera (OpenCV axes)}},
     "instruction": str, "ee_position": (3,) metres, "ee_quat": (4,) xyzw, "gripper_open": 0..1}

Responses: ``{"ok": True, "type": ..., ...}`` (see :func:`keypose_response`, the server's info) or
``{"ok": False, "id": ..., "error": {"code", "field", "message"}}`` with ``code`` one of :data:`ERROR_CODES`.

openpi's protocol (``act3d serve --protocol openpi``, :func:`decode_openpi_request`, :func:`openpi_response`):
the request is the bare observation map, the ``predict`` request's fields (``type`` and ``id`` optional) with the
instruction under ``instruction`` or openpi's ``prompt``; the reply is packed by :func:`pack_openpi` (arrays as
openpi's bytes-keyed maps) and holds ``actions`` (1, 9) float64 = :data:`OPENPI_ACTION_FIELDS`, the keypose's
fields by name and ``server_timing`` (milliseconds).

Limits (checked while decoding, so that no message makes the decoder allocate more than about twice its own
size): :data:`MAX_DEPTH` levels of nesting, :data:`MAX_CONTAINERS` maps and arrays per message,
:data:`MAX_CONTAINER_LEN` entries per map or array, :data:`MAX_STR_BYTES` per string, no msgpack extension
types; an instruction of at most :data:`MAX_INSTRUCTION_CHARS` characters, an ``id`` of at most
:data:`MAX_ID_CHARS`, cameras of at most :data:`MAX_CAMERA_PIXELS` pixels.
"""

from __future__ import annotations

import math
import reprlib
from typing import Any

import msgpack
import numpy as np

from act3d import geometry
from act3d.errors import FieldError, InputError, ObservationError, OutOfWorkspaceError
from act3d.real_robot.sensors import DEPTH_UNITS, depth_to_metres, depth_to_millimetres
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
#: msgpack limits per message: nesting levels, maps + arrays, entries in one map / array, bytes in one string,
#: dimensions of one array.
MAX_DEPTH = 10
MAX_CONTAINERS = 1024
MAX_CONTAINER_LEN = 256
MAX_STR_BYTES = 64 * 2**10
MAX_ARRAY_DIMS = 8
MAX_INSTRUCTION_CHARS = 1000  # characters; the text encoders truncate far below this (77 / 64 tokens)
MAX_ID_CHARS = 128
MAX_CAMERA_PIXELS = 3840 * 2160  # 4K UHD: larger frames are refused (crop / resize on the robot computer)
_CAMERA_KEYS = ("rgb", "depth", "depth_unit", "intrinsics", "extrinsics")
_PREDICT_KEYS = ("type", "id", "cameras", "instruction", "ee_position", "ee_quat", "gripper_open")
_OPENPI_KEYS = (*_PREDICT_KEYS, "prompt")
#: what the 9 columns of an openpi reply's ``actions`` (1, 9) are
OPENPI_ACTION_FIELDS = ("x", "y", "z", "qx", "qy", "qz", "qw", "gripper_open", "ignore_collisions")
#: the observation map an openpi-mode server expects (sent in its metadata)
OPENPI_OBSERVATION = {
    "cameras": {"<camera name>": {
        "rgb": "uint8 (H, W, 3)", "depth": "(H, W): uint16 millimetres (depth_unit 'mm') or float32/64 metres ('m')",
        "depth_unit": "'mm' or 'm'", "intrinsics": "(3, 3) pixels",
        "extrinsics": "(4, 4) T_world_camera, OpenCV axes, metres"}},
    "instruction": "str (or openpi's 'prompt')", "ee_position": "(3,) metres, world = robot base frame",
    "ee_quat": "(4,) x, y, z, w", "gripper_open": "0..1 (1 = open)",
    "id": "optional int or str, echoed", "type": "optional, 'predict'",
}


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


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 60
_REPR.maxlist = _REPR.maxdict = 8


def _show(value: Any) -> str:
    """A short repr for error messages (long strings and containers abbreviated)."""
    return _REPR.repr(value)


#: array-map layouts, one per packer: (array marker key, dtype key, shape key, data key, scalar marker key).
#: A map whose array marker is True is an array; one whose scalar marker is True is a numpy scalar (the
#: msgpack_numpy package marks scalars with its array marker False instead).
ARRAY_LAYOUTS = (
    ("__ndarray__", "dtype", "shape", "data", None),  # ours
    (b"__ndarray__", b"dtype", b"shape", b"data", b"__npgeneric__"),  # openpi's msgpack_numpy.py
    (b"nd", b"type", b"shape", b"data", None),  # the msgpack_numpy package
)


def _layout(obj: dict) -> tuple[tuple, bool] | None:
    """(its :data:`ARRAY_LAYOUTS` entry, is_scalar) for an array or scalar map, None for any other map."""
    for layout in ARRAY_LAYOUTS:
        marker = obj.get(layout[0])
        if marker is True:
            return layout, False
        if (layout[4] is not None and obj.get(layout[4]) is True) or (layout[0] == b"nd" and marker is False):
            return layout, True
    return None


def _dtype(name: Any, field: str) -> np.dtype:
    if isinstance(name, bytes) and len(name) <= 16:  # msgpack_numpy packed without use_bin_type
        name = name.decode("ascii", "replace")
    try:
        dtype = np.dtype(name) if isinstance(name, str) and len(name) <= 16 else None
    except Exception:  # numpy parses dtype strings with several exception types
        dtype = None
    if dtype is None or dtype not in WIRE_DTYPES or dtype.byteorder == ">":
        raise FieldError(field, f"array dtype {_show(name)} not allowed ({[d.str for d in WIRE_DTYPES]})")
    return dtype


def _array(obj: dict, field: str, layout: tuple = ARRAY_LAYOUTS[0], scalar: bool = False) -> np.ndarray | Any:
    """An array map of ``layout`` (:data:`ARRAY_LAYOUTS`) -> a writable array, a scalar map -> its Python number,
    or :class:`FieldError` naming ``field``."""
    _, dtype_key, shape_key, data_key, _ = layout
    dtype_name, shape, data = obj.get(dtype_key), obj.get(shape_key), obj.get(data_key)
    if scalar:
        dtype = _dtype(dtype_name, field)
        if isinstance(data, bytes) and len(data) == dtype.itemsize:  # msgpack_numpy: the raw bytes
            return np.frombuffer(data, dtype=dtype)[0].item()
        if isinstance(data, bool | int | float):  # openpi: the value itself
            return data
        raise FieldError(field, f"malformed scalar of dtype {dtype.str}: data {_show(data)}")
    if layout[0] == b"nd" and obj.get(b"kind", b"") != b"":
        raise FieldError(field, f"array kind {_show(obj.get(b'kind'))} not allowed (structured arrays are refused)")
    if not isinstance(shape, list) or not isinstance(data, bytes) or not isinstance(dtype_name, str | bytes):
        raise FieldError(field, "malformed array (needs dtype: str, shape: list of ints, data: bin), got "
                                f"dtype {_show(dtype_name)}, shape {_show(shape)}, data {type(data).__name__}")
    dtype = _dtype(dtype_name, field)
    if (len(shape) > MAX_ARRAY_DIMS
            or not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n < 2**31 for n in shape)):
        raise FieldError(field, f"array shape {_show(shape)}: expected at most {MAX_ARRAY_DIMS} integers "
                                "in [0, 2^31)")
    if len(data) != math.prod(shape) * dtype.itemsize:
        raise FieldError(field, f"array data ({len(data)} bytes) does not hold shape {shape} of {dtype}")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()  # writable, owned


def _child(path: str, key: Any) -> str:
    """The field name of ``key`` under ``path``: ``instruction``, ``cameras['front']``, ``cameras['front'].rgb``,
    ``ee_position[2]`` (list indices are int; map keys str, or anything else msgpack allows, shown as repr)."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    short = isinstance(key, str) and len(key) <= 100
    if path == "cameras":
        return f"cameras[{key!r}]" if short else f"cameras[{_show(key)}]"
    name = key if short else _show(key)
    return name if path == "message" else f"{path}.{name}"


def _decode_arrays(root: Any) -> Any:
    """Replace every array / scalar map in ``root`` (any of :data:`ARRAY_LAYOUTS`) by its array or number (field
    named by its path) and refuse nesting deeper than :data:`MAX_DEPTH`. Iterative: the walk itself cannot
    overflow the stack."""
    def convert(value, path):
        found = _layout(value) if isinstance(value, dict) else None
        return value if found is None else _array(value, path, *found)

    root = convert(root, "message")
    stack = [(root, "message", 1)]
    while stack:
        node, path, depth = stack.pop()
        if not isinstance(node, dict | list):
            continue
        if depth > MAX_DEPTH:
            raise FieldError(path, f"nested deeper than {MAX_DEPTH} levels")
        items = node.items() if isinstance(node, dict) else enumerate(node)
        for key, value in list(items):
            field = _child(path, key)
            node[key] = value = convert(value, field)
            stack.append((value, field, depth + 1))
    return root


class _ContainerCounter:
    """msgpack ``object_hook`` / ``list_hook``: refuses the message at its :data:`MAX_CONTAINERS` + 1-th map
    or array, while it is being decoded (before a flood of tiny containers can fill the memory)."""

    def __init__(self):
        self.count = 0

    def __call__(self, container):
        self.count += 1
        if self.count > MAX_CONTAINERS:
            raise FieldError("message", f"more than {MAX_CONTAINERS} maps and arrays")
        return container


def pack(obj: Any) -> bytes:
    """Python / numpy object -> msgpack bytes (arrays as ``__ndarray__`` maps)."""
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def _encode_openpi(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.newbyteorder("<") not in WIRE_DTYPES:
            raise TypeError(f"array dtype {obj.dtype} cannot go on the wire (allowed: {[str(d) for d in WIRE_DTYPES]})")
        arr = np.ascontiguousarray(obj, dtype=obj.dtype.newbyteorder("<"))
        return {b"__ndarray__": True, b"data": arr.tobytes(), b"dtype": arr.dtype.str, b"shape": list(arr.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot encode {type(obj).__name__}")


def pack_openpi(obj: Any) -> bytes:
    """Python / numpy object -> msgpack bytes in openpi's layout: arrays as ``{b"__ndarray__": True, b"data",
    b"dtype", b"shape"}`` maps, numpy scalars as ``{b"__npgeneric__": True, b"data", b"dtype"}`` (bytes keys)."""
    return msgpack.packb(obj, default=_encode_openpi, use_bin_type=True)


def unpack(data: bytes) -> Any:
    """msgpack bytes -> object (``__ndarray__`` maps as arrays). Raises :class:`FieldError`: field ``message``
    on anything undecodable or over the module's limits, the array's path (``cameras['front'].rgb``) for a
    malformed array map."""
    if not isinstance(data, bytes):
        raise FieldError("message", f"expected a binary msgpack message, got {type(data).__name__}")
    count = _ContainerCounter()
    try:
        obj = msgpack.unpackb(data, raw=False, object_hook=count, list_hook=count, max_str_len=MAX_STR_BYTES,
                              max_array_len=MAX_CONTAINER_LEN, max_map_len=MAX_CONTAINER_LEN, max_ext_len=0,
                              strict_map_key=False)  # other keys (int, bytes) are refused naming the field
    except FieldError:
        raise
    except msgpack.StackError:
        raise FieldError("message", f"nested too deep (the limit is {MAX_DEPTH} levels)") from None
    except ValueError as err:
        if "exceeds max_" in str(err):
            raise FieldError("message", f"over a size limit ({err}; limits: {MAX_CONTAINER_LEN} entries per map "
                                        f"or array, {MAX_STR_BYTES} bytes per string, no extension types)"
                             ) from None
        raise FieldError("message", f"not valid msgpack (ValueError: {err})") from None
    except Exception as err:  # msgpack raises several unrelated types for corrupt input
        raise FieldError("message", f"not valid msgpack ({type(err).__name__}: {err})") from None
    return _decode_arrays(obj)


# ----------------------------------------------------------------------------------------------
# Request validation
# ----------------------------------------------------------------------------------------------


def _unknown_keys(msg: dict, known: tuple[str, ...], parent: str) -> None:
    """Refuse the first key of ``msg`` (of any type msgpack allows) not in ``known``, naming it under ``parent``."""
    unknown = sorted((k for k in msg if k not in known), key=repr)
    if unknown:
        hint = " (keys must be msgpack str, not bin)" if isinstance(unknown[0], bytes) else ""
        raise FieldError(_child(parent, unknown[0]), f"unknown field{hint} (expected {list(known)})")


def _vector(msg: dict, key: str, n: int) -> np.ndarray:
    """``msg[key]``: n finite numbers (a list of int / float, or a numeric array) -> (n,) float64."""
    value = msg.get(key)
    if value is None:
        raise FieldError(key, "missing")
    numeric = (isinstance(value, np.ndarray) and value.dtype.kind in "iuf") or (
        isinstance(value, list | tuple) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value))
    if not numeric:
        raise FieldError(key, f"expected {n} finite numbers, got {_show(value)}")
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise FieldError(key, f"expected {n} finite numbers, got {_show(arr.tolist())}")
    return arr


def _camera(name: str, cam: Any) -> CameraObservation:
    """One camera map -> a :class:`CameraObservation` checked by :func:`act3d.views.check_view`."""
    field = f"cameras[{name!r}]"
    if not isinstance(cam, dict):
        raise FieldError(field, f"expected a map with {list(_CAMERA_KEYS)}, got {type(cam).__name__}")
    _unknown_keys(cam, _CAMERA_KEYS, field)
    for key in _CAMERA_KEYS:
        if key not in cam:
            raise FieldError(f"{field}.{key}", "missing")
    for key in ("rgb", "depth", "intrinsics", "extrinsics"):
        if not isinstance(cam[key], np.ndarray):
            raise FieldError(f"{field}.{key}", f"expected a numpy array, got {type(cam[key]).__name__}")
    for key, channels in (("rgb", 3), ("depth", 1)):
        if cam[key].size > MAX_CAMERA_PIXELS * channels:
            raise FieldError(f"{field}.{key}", f"shape {list(cam[key].shape)}: over {MAX_CAMERA_PIXELS} pixels; "
                                               "crop or resize on the robot (act3d.views.fit_view)")
    if not isinstance(cam["depth_unit"], str):
        raise FieldError(f"{field}.depth_unit",
                         f"expected one of {list(DEPTH_UNITS)}, got {_show(cam['depth_unit'])}")
    if cam["extrinsics"].shape != (4, 4):  # check_view's rigid-transform test accepts stacks (..., 4, 4)
        raise FieldError(f"{field}.extrinsics",
                         f"expected a (4, 4) T_world_camera, got shape {list(cam['extrinsics'].shape)}")
    depth = depth_to_metres(cam["depth"], cam["depth_unit"], f"{field}.depth")
    K, T = cam["intrinsics"].astype(np.float64), cam["extrinsics"].astype(np.float64)
    return check_view(CameraObservation(rgb=cam["rgb"], depth=depth, intrinsics=K, extrinsics=T), field)


def decode_request(msg: Any) -> dict:
    """Validate a request's envelope: a map with a known ``type`` and an optional ``id`` (int or short str)."""
    if not isinstance(msg, dict):
        raise FieldError("message", f"expected a msgpack map, got {type(msg).__name__}")
    kind = msg.get("type")
    if not isinstance(kind, str) or kind not in REQUEST_TYPES:
        raise FieldError("type", f"expected one of {list(REQUEST_TYPES)}, got {_show(kind)}")
    request_id = msg.get("id")
    if not (request_id is None or (isinstance(request_id, int) and not isinstance(request_id, bool))
            or (isinstance(request_id, str) and len(request_id) <= MAX_ID_CHARS)):
        raise FieldError("id", f"expected an integer or a string of at most {MAX_ID_CHARS} characters, "
                               f"got {_show(request_id)}")
    return msg


def decode_openpi_request(msg: Any) -> dict:
    """An openpi-mode request (the bare observation map) -> the ``predict`` request it stands for: ``prompt``
    becomes ``instruction``; ``type``, if given, must be ``predict``."""
    if not isinstance(msg, dict):
        raise FieldError("message", f"expected a msgpack map (the observation), got {type(msg).__name__}")
    _unknown_keys(msg, _OPENPI_KEYS, "message")
    if msg.get("type", "predict") != "predict":
        raise FieldError("type", f"openpi mode takes observations only: leave 'type' out, got {_show(msg['type'])}")
    request = {**msg, "type": "predict"}
    if "prompt" in request:
        if "instruction" in request:
            raise FieldError("prompt", "give the instruction once, as 'instruction' or as openpi's 'prompt'")
        request["instruction"] = _instruction(request.pop("prompt"), "prompt")
    return decode_request(request)


def _instruction(instruction: Any, field: str) -> str:
    if not isinstance(instruction, str) or not instruction.strip():
        raise FieldError(field, f"expected a non-empty string, got {_show(instruction)}")
    if len(instruction) > MAX_INSTRUCTION_CHARS:
        raise FieldError(field, f"{len(instruction)} characters, over the limit of {MAX_INSTRUCTION_CHARS}")
    return instruction


def decode_observation(msg: dict) -> Observation:
    """A ``predict`` request -> :class:`Observation` (depth in float32 metres, cameras at their own resolution).
    Raises :class:`FieldError` naming the first bad field."""
    _unknown_keys(msg, _PREDICT_KEYS, "message")
    cameras = msg.get("cameras")
    if not isinstance(cameras, dict) or not cameras:
        raise FieldError("cameras", f"expected a non-empty map of camera name -> view, got {_show(cameras)}")
    for name in cameras:
        if not isinstance(name, str) or not name or len(name) > 100:
            raise FieldError(_child("cameras", name), "camera names must be strings of 1 to 100 characters")
    instruction = _instruction(msg.get("instruction"), "instruction")
    ee_position = _vector(msg, "ee_position", 3)
    ee_quat = _vector(msg, "ee_quat", 4)
    if not geometry.is_unit_quat(ee_quat, atol=1e-2):
        raise FieldError("ee_quat", f"expected a unit quaternion (x, y, z, w), got {ee_quat.tolist()}")
    grip = msg.get("gripper_open")
    if isinstance(grip, bool):
        grip = float(grip)
    if not isinstance(grip, int | float) or not 0.0 <= grip <= 1.0:
        raise FieldError("gripper_open", f"expected a number in [0, 1] (1 = open), got {_show(grip)}")
    return Observation(
        cameras={name: _camera(name, cam) for name, cam in cameras.items()},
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


def openpi_response(response: dict, server_timing: dict) -> dict:
    """A :func:`keypose_response` -> openpi's reply: ``actions`` (1, 9) float64 (:data:`OPENPI_ACTION_FIELDS`),
    the keypose's fields by name, the workspace inside fraction, the batch size, ``id`` when the request had
    one, and ``server_timing``; pack it with :func:`pack_openpi`."""
    kp = response["keypose"]
    actions = np.concatenate([kp["position"], kp["quat"], [float(kp["gripper_open"]), float(kp["ignore_collisions"])]])
    out = {"actions": actions.reshape(1, len(OPENPI_ACTION_FIELDS)), **kp,
           "workspace_inside_fraction": response.get("workspace_inside_fraction"),
           "batch_size": response.get("batch_size"), "server_timing": server_timing}
    if response.get("id") is not None:
        out["id"] = response["id"]
    return out


def decode_keypose(response: dict) -> Keypose:
    """A ``predict`` response -> :class:`Keypose`; ``info`` holds the timing, the probabilities, the workspace
    inside fraction and the size of the batch the server ran it in."""
    kp = response["keypose"]
    info = {k: kp[k] for k in ("gripper_open_probability", "ignore_collisions_probability")}
    info["timing"] = dict(response.get("timing", {}))
    info["workspace_inside_fraction"] = response.get("workspace_inside_fraction")
    info["batch_size"] = response.get("batch_size")
    return Keypose(position=np.asarray(kp["position"], dtype=np.float64), quat=np.asarray(kp["quat"], np.float64),
                   gripper_open=bool(kp["gripper_open"]), ignore_collisions=bool(kp["ignore_collisions"]), info=info)


def error_response(err: Exception, request_id: Any = None) -> dict:
    """An exception -> an error response. :class:`FieldError` / :class:`ObservationError` name their field
    (``bad_request``, ``out_of_workspace``, or ``bad_message`` for undecodable bytes); an :class:`InputError`
    (the model refusing a batch element, e.g. no valid depth) is ``bad_request``; anything else is ``internal``."""
    if isinstance(err, ObservationError | InputError):
        field = getattr(err, "field", None) or str(err).split(":", 1)[0]
        code = "out_of_workspace" if isinstance(err, OutOfWorkspaceError) else (
            "bad_message" if field == "message" else "bad_request")
    else:
        field, code = None, "internal"
    message = str(err) if code != "internal" else f"{type(err).__name__}: {err}"
    return {"ok": False, "id": request_id, "error": {"code": code, "field": field, "message": message}}
