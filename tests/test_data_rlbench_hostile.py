"""Hostile and broken RLBench episodes: each gives one clean DataError naming the episode and the field
(or the file), never a traceback; memory bombs are refused under an address-space limit."""

import copyreg
import io
import json
import os
import pickle
import re
import resource
import shutil
import struct
import subprocess
import sys
import textwrap
import types
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from act3d.cli import main
from act3d.data import rlbench, rlbench_pickle
from act3d.data.rlbench import import_rlbench, load_episode
from act3d.data.schema import DataError
from act3d.data.store import DemoReader

T, SIZE, NEAR, FAR = 4, 8, 0.1, 2.0
K_PYREP = np.array([[-8.0, 0, 4], [0, -8.0, 4], [0, 0, 1]])
T_WC = np.array([[0.0, 1, 0, 0.1], [1, 0, 0, 0.2], [0, 0, -1, 1.5], [0, 0, 0, 1]])  # rigid, looks down
NP_RECONSTRUCT = np.ndarray((0,)).__reduce__()[0]
HUGE = (10**8, 10**8)


class Demo:  # pickled as rlbench.demo.Demo (see rlbench_modules)
    def __init__(self, observations):
        self._observations = observations


class Observation:  # pickled as rlbench.backend.observation.Observation
    def __init__(self, **kw):
        self.__dict__.update(kw)


@contextmanager
def rlbench_modules():
    """While pickling: Demo and Observation live in fake rlbench modules, as RLBench's classes do."""
    names = ["rlbench", "rlbench.backend", "rlbench.demo", "rlbench.backend.observation"]
    sys.modules.update({name: types.ModuleType(name) for name in names})
    sys.modules["rlbench.demo"].Demo, sys.modules["rlbench.backend.observation"].Observation = (
        Demo,
        Observation,
    )
    Demo.__module__, Observation.__module__ = names[2:]
    try:
        yield
    finally:
        for name in names:
            del sys.modules[name]
        Demo.__module__ = Observation.__module__ = __name__


def make_observations(ignore_collisions=True):
    obs = []
    for t in range(T):
        kw = dict(
            gripper_pose=np.array([0.1 * t, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0]),
            gripper_open=1.0 if t < 2 else 0.0,
            joint_positions=np.zeros(7),
            joint_velocities=np.full(7, 0.5),
            misc={
                "front_camera_intrinsics": K_PYREP.copy(),
                "front_camera_extrinsics": T_WC.copy(),
                "front_camera_near": NEAR,
                "front_camera_far": FAR,
            },
            task_low_dim_state=np.zeros(3),
        )
        if ignore_collisions:
            kw["ignore_collisions"] = np.array(float(t == 1))
        obs.append(Observation(**kw))
    return obs


def dump(obj, protocol=4) -> bytes:
    with rlbench_modules():
        return pickle.dumps(obj, protocol=protocol)


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """One camera's PNGs for T steps (8 x 8), copied into every episode."""
    folder = tmp_path_factory.mktemp("images")
    for kind in ("rgb", "depth"):
        (folder / f"front_{kind}").mkdir()
        for t in range(T):
            Image.fromarray(np.full((SIZE, SIZE, 3), 40 * t, np.uint8)).save(
                folder / f"front_{kind}" / f"{t}.png"
            )
    return folder


def write_episode(root, name, images, low_dim, descriptions=None, number=None):
    """root/task/variation0/episodes/<name>: ``low_dim`` is an object to pickle or the raw file bytes."""
    folder = root / "task" / "variation0" / "episodes" / name
    shutil.copytree(images, folder)
    (folder / "low_dim_obs.pkl").write_bytes(low_dim if isinstance(low_dim, bytes) else dump(low_dim))
    (folder / "variation_descriptions.pkl").write_bytes(
        dump(["open the box"] if descriptions is None else descriptions)
    )
    (folder / "variation_number.pkl").write_bytes(dump(0 if number is None else number))
    return folder


# ---- raw pickle assembly, for streams the pickler never writes ----


def body(obj) -> bytes:
    """``obj`` as protocol-2 opcodes without the header and STOP, to splice into a stream."""
    return dump(obj, 2)[2:-1]


def glob(module: str, name: str) -> bytes:
    return b"c" + module.encode() + b"\n" + name.encode() + b"\n"


def stream(*parts: bytes) -> bytes:
    return b"\x80\x02" + b"".join(parts) + b"."


class Reduce:
    """Pickles as ``func(*args)`` (with ``state`` for BUILD when given)."""

    def __init__(self, func, args, state=None):
        self.value = (func, args) if state is None else (func, args, state)

    def __reduce__(self):
        return self.value


def observations_with_state(n: int, state) -> bytes:
    """A Demo of ``n`` observations pickled with one shared BUILD ``state`` (memoized: written once)."""

    class SharedState(pickle.Pickler):
        def reducer_override(self, obj):
            return (copyreg.__newobj__, (Observation,), state) if type(obj) is Observation else NotImplemented

    buf = io.BytesIO()
    with rlbench_modules():
        SharedState(buf, protocol=4).dump(Demo([Observation() for _ in range(n)]))
    return buf.getvalue()


def deep_shared(levels, width=2, leaf=1.0):
    x = [leaf]
    for _ in range(levels):
        x = [x] * width
    return x


# ---- the corpus: (case, what to write, text the message must contain) ----


def obs_attr(name, value, t=2):
    def build():
        obs = make_observations()
        if value is DELETE:
            del obs[t].__dict__[name]
        else:
            setattr(obs[t], name, value)
        return Demo(obs)

    return build


def misc(key, value, t=3):
    def build():
        obs = make_observations()
        if value is DELETE:
            del obs[t].misc[key]
        else:
            obs[t].misc[key] = value
        return Demo(obs)

    return build


def demo_with(**kw):
    def build():
        d = Demo(make_observations())
        for k, v in kw.items():
            if v is DELETE:
                del d.__dict__[k]
            else:
                setattr(d, k, v)
        return d

    return build


DELETE = object()
INTR, EXTR, NEAR_KEY, FAR_KEY = (f"front_camera_{n}" for n in ("intrinsics", "extrinsics", "near", "far"))
OBS2, OBS3 = "observation 2: ", "observation 3: "  # step 3 is a stored frame (its misc is read)


def _ragged():
    return [[1.0, 2.0], [3.0]]


FIELD_CASES = {
    "observations_int": (demo_with(_observations=5), "_observations: must be a list"),
    "observations_str": (demo_with(_observations="abc"), "_observations: must be a list"),
    "observations_none": (demo_with(_observations=None), "_observations: must be a list"),
    "observations_dict": (demo_with(_observations={"a": 1}), "_observations: must be a list"),
    "observations_missing": (demo_with(_observations=DELETE), "_observations: must be a list"),
    "observations_empty": (demo_with(_observations=[]), "low_dim_obs.pkl holds no observations"),
    "observation_is_int": (
        lambda: Demo([*make_observations()[:1], 5]),
        "observation 1: is an int, expected an Observation",
    ),
    "top_level_list": (lambda: make_observations(), "low_dim_obs.pkl: holds a list"),
    "gripper_pose_dict": (
        obs_attr("gripper_pose", {"x": 1}),
        OBS2 + "gripper_pose: must be 7 numbers, got a dict",
    ),
    "gripper_pose_str": (obs_attr("gripper_pose", "abc"), OBS2 + "gripper_pose: must be 7 numbers"),
    "gripper_pose_none": (obs_attr("gripper_pose", None), OBS2 + "gripper_pose: must be 7 numbers"),
    "gripper_pose_6": (obs_attr("gripper_pose", np.zeros(6)), OBS2 + "gripper_pose: must be 7 numbers"),
    "gripper_pose_nan": (obs_attr("gripper_pose", np.full(7, np.nan)), OBS2 + "gripper_pose: has non-finite"),
    "gripper_pose_zero_quat": (obs_attr("gripper_pose", np.zeros(7)), OBS2 + "gripper_pose: quaternion"),
    "gripper_pose_strs": (
        obs_attr("gripper_pose", list("abcdefg")),
        OBS2 + "gripper_pose: must be 7 numbers",
    ),
    "gripper_pose_object_array": (
        obs_attr("gripper_pose", np.array([1.0] * 7, dtype=object)),
        OBS2 + "gripper_pose: must be 7 numbers",
    ),
    "gripper_pose_complex": (obs_attr("gripper_pose", np.ones(7, complex)), OBS2 + "gripper_pose: must be 7"),
    "gripper_pose_3_levels": (obs_attr("gripper_pose", [[[1.0] * 7]]), OBS2 + "gripper_pose: must be 7"),
    "gripper_pose_ragged": (obs_attr("gripper_pose", _ragged()), OBS2 + "gripper_pose: must be 7 numbers"),
    "gripper_pose_missing": (obs_attr("gripper_pose", DELETE), OBS2 + "gripper_pose: missing"),
    "gripper_pose_10000": (
        obs_attr("gripper_pose", [0.0] * 10_000),
        OBS2 + "gripper_pose: must be 7 numbers",
    ),
    "gripper_open_str": (obs_attr("gripper_open", "abc"), OBS2 + "gripper_open: must be a number"),
    "gripper_open_two_values": (obs_attr("gripper_open", [1, 0]), OBS2 + "gripper_open: must be a number"),
    "gripper_open_inf": (obs_attr("gripper_open", float("inf")), OBS2 + "gripper_open: has non-finite"),
    "gripper_open_2": (obs_attr("gripper_open", 2.0), OBS2 + "gripper_open: must lie in [0, 1], got 2"),
    "ignore_collisions_negative": (
        obs_attr("ignore_collisions", -1),
        OBS2 + "ignore_collisions: must lie in [0, 1]",
    ),
    "gripper_pose_overflow": (obs_attr("gripper_pose", np.full(7, 1e300)), OBS2 + "gripper_pose: quaternion"),
    "gripper_open_missing": (obs_attr("gripper_open", DELETE), OBS2 + "gripper_open: missing"),
    "gripper_open_huge_int": (obs_attr("gripper_open", 10**400), OBS2 + "gripper_open: must be a number"),
    "joint_velocities_dict": (obs_attr("joint_velocities", {}), OBS2 + "joint_velocities: must be 7 numbers"),
    "joint_velocities_6": (obs_attr("joint_velocities", np.zeros(6)), OBS2 + "joint_velocities: must be 7"),
    "joint_velocities_empty": (
        obs_attr("joint_velocities", np.zeros(0), t=0),
        "observation 0: joint_velocities",
    ),
    "joint_positions_5": (
        obs_attr("joint_positions", np.zeros(5)),
        OBS2 + "joint_positions: must be 7 numbers",
    ),
    "joint_positions_bytes": (obs_attr("joint_positions", b"abcdefg"), OBS2 + "joint_positions: must be 7"),
    "misc_list": (obs_attr("misc", [1, 2], t=3), OBS3 + "misc: must be a dict, got a list"),
    "misc_missing": (obs_attr("misc", DELETE, t=3), OBS3 + "misc: must be a dict"),
    "near_missing": (misc(NEAR_KEY, DELETE), OBS3 + f"misc['{NEAR_KEY}']: missing"),
    "near_str": (misc(NEAR_KEY, "abc"), OBS3 + f"misc['{NEAR_KEY}']: must be a number, got a str"),
    "near_list": (misc(NEAR_KEY, [0.1, 0.2]), OBS3 + f"misc['{NEAR_KEY}']: must be a number, got a list"),
    "near_none": (misc(NEAR_KEY, None), OBS3 + f"misc['{NEAR_KEY}']: must be a number"),
    "near_nan": (misc(NEAR_KEY, float("nan")), OBS3 + f"misc['{NEAR_KEY}']: has non-finite"),
    "near_negative": (misc(NEAR_KEY, -1.0), OBS3 + f"misc['{NEAR_KEY}'] / misc['{FAR_KEY}']: need 0 <= near"),
    "far_below_near": (misc(FAR_KEY, 0.05), OBS3 + f"misc['{NEAR_KEY}'] / misc['{FAR_KEY}']: need 0 <= near"),
    "intrinsics_1d": (misc(INTR, np.eye(3).ravel()), f"misc['{INTR}']: must be a 3x3 matrix of numbers"),
    "intrinsics_3": (misc(INTR, np.ones(3)), f"misc['{INTR}']: must be a 3x3 matrix"),
    "intrinsics_str": (misc(INTR, "K"), f"misc['{INTR}']: must be a 3x3 matrix"),
    "intrinsics_str_array": (misc(INTR, np.full((3, 3), "a")), f"misc['{INTR}']: must be a 3x3 matrix"),
    "intrinsics_ragged": (
        misc(INTR, [[1.0, 0.0, 4.0], [0.0, 1.0], [0, 0, 1]]),
        f"misc['{INTR}']: must be a 3x3",
    ),
    "intrinsics_zero_focal": (
        misc(INTR, np.diag([0.0, 8, 1])),
        f"misc['{INTR}']: need non-zero focal lengths",
    ),
    "intrinsics_last_row": (misc(INTR, np.full((3, 3), 2.0)), f"misc['{INTR}']: need non-zero focal lengths"),
    "extrinsics_3x4": (misc(EXTR, np.eye(4)[:3]), f"misc['{EXTR}']: must be a 4x4 matrix"),
    "extrinsics_scaled": (misc(EXTR, np.diag([2.0, 2, 2, 1])), f"misc['{EXTR}']: not a rigid transform"),
    "extrinsics_dict": (misc(EXTR, {"R": 1}), f"misc['{EXTR}']: must be a 4x4 matrix of numbers, got a dict"),
    "ignore_collisions_str": (
        obs_attr("ignore_collisions", "yes"),
        OBS2 + "ignore_collisions: must be a number",
    ),
    "ignore_collisions_2": (
        obs_attr("ignore_collisions", [0, 1]),
        OBS2 + "ignore_collisions: must be a number",
    ),
    "ignore_collisions_mixed": (obs_attr("ignore_collisions", DELETE), OBS2 + "ignore_collisions: missing"),
}


def refusing(what):
    return f"low_dim_obs.pkl: {what}"


def _cycle():
    d = Demo(make_observations())
    d.loop = [d]
    return d


def _nested(levels):
    def build():
        obs = make_observations()
        obs[0].gripper_pose = deep_shared(levels)
        return Demo(obs)

    return build


PICKLE_CASES = {
    "empty_file": (b"", refusing("EOFError")),
    "truncated": (lambda: dump(Demo(make_observations()))[:300], "low_dim_obs.pkl: "),
    "garbage": (np.random.default_rng(0).bytes(64), "low_dim_obs.pkl: "),
    "invalid_opcode": (b"\x80\x02\xff.", refusing("invalid opcode 0xff")),
    "os_system": (
        stream(glob("os", "system"), body(("true",)), b"R"),
        refusing("refusing to unpickle os.system"),
    ),
    "builtins_eval": (
        stream(glob("builtins", "eval"), body(("1",)), b"R"),
        "refusing to unpickle builtins.eval",
    ),
    "ndarray_call": (lambda: Reduce(np.ndarray, (HUGE,)), refusing("refusing to create ndarray")),
    "reconstructor_ndarray": (
        lambda: Reduce(copyreg._reconstructor, (np.ndarray, np.ndarray, HUGE)),
        refusing("copyreg._reconstructor may only make RLBench objects"),
    ),
    "reconstruct_huge": (
        lambda: Reduce(NP_RECONSTRUCT, (np.ndarray, HUGE, b"b")),
        refusing("array (100000000, 100000000) is 10,000,000,000,000,000 bytes, over the limit"),
    ),
    "setstate_huge_shape": (
        lambda: Reduce(NP_RECONSTRUCT, (np.ndarray, (0,), b"b"), (1, HUGE, np.dtype("f8"), False, b"x" * 8)),
        refusing("array (100000000, 100000000) float64 is 80,000,000,000,000,000 bytes"),
    ),
    "setstate_short_object_list": (  # numpy 1.26 segfaults on this one
        lambda: Reduce(NP_RECONSTRUCT, (np.ndarray, (0,), b"b"), (1, (3,), np.dtype("O"), False, [1, 2])),
        refusing("object array (3,) needs a list of 3 items"),
    ),
    "setstate_list_as_floats": (  # numpy reads the list object's memory as floats
        lambda: Reduce(
            NP_RECONSTRUCT, (np.ndarray, (0,), b"b"), (1, (2,), np.dtype("f8"), False, [1.0, 2.0])
        ),
        refusing("array (2,) float64 needs exactly 16 bytes"),
    ),
    "setstate_bad_version": (
        lambda: Reduce(NP_RECONSTRUCT, (np.ndarray, (0,), b"b"), (7, (2,), np.dtype("f8"), False, b"x" * 16)),
        refusing("array state must be"),
    ),
    "reconstruct_negative_shape": (
        lambda: Reduce(NP_RECONSTRUCT, (np.ndarray, (-5,), b"b")),
        refusing("array shape must be a tuple"),
    ),
    "dtype_subarray": (lambda: Reduce(np.dtype, (("f8", (10**5, 10**5)),)), refusing("dtype ('f8'")),
    "dtype_structured": (
        lambda: Reduce(np.dtype, ([("a", "f8")],)),
        refusing("dtype [('a', 'f8')] is not allowed"),
    ),
    "dtype_huge_itemsize": (
        lambda: Reduce(np.dtype, ("V999999999",)),
        refusing("dtype V999999999 is 999,999,999"),
    ),
    "dtype_grow_after_use": (
        lambda: Reduce(np.dtype, ("V8", False, True), (3, "|", None, None, None, 10**6, 1, 0)),
        refusing("dtype |V8: unexpected state"),
    ),
    "dtype_hasobject_flag": (
        lambda: Reduce(np.dtype, ("f8", False, True), (3, "<", None, None, None, -1, -1, 63)),
        refusing("dtype float64: unexpected state"),
    ),
    "newobj_ndarray": (
        stream(glob("numpy", "ndarray"), body((HUGE,)), b"\x81"),
        refusing("refusing to create"),
    ),
    "inst_ndarray": (b"(" + body(HUGE) + b"inumpy\nndarray\n.", refusing("refusing to create ndarray")),
    "build_on_list": (stream(b"]", body({"a": 1}), b"b"), refusing("refusing to set the state of list")),
    "slotstate": (
        lambda: observations_with_state(1, (None, {"gripper_pose": 1})),
        refusing("RLBench object state"),
    ),
    "reference_cycle": (_cycle, refusing("reference cycle")),
    "nested_40_shared": (_nested(40), refusing("objects nested deeper than 16 levels")),
    "put_huge_index": (stream(b"]p" + b"9" * 4000 + b"\n"), refusing("PUT index must be an int below 2**32")),
    "huge_int_key": (lambda: {2**61 - 1: 1, 2 * (2**61 - 1): 2}, refusing("dict key / set item of type int")),
    "tuple_key": (lambda: {(1, 2): 1}, refusing("dict key / set item of type tuple")),
    "frozenset_floats": (lambda: frozenset([1.5, 2.5]), refusing("dict key / set item of type float")),
    "setitem_on_array": (
        stream(body(np.zeros(3)), body(0), body(1.0), b"s"),
        refusing("SETITEM(S) needs a dict"),
    ),
    "append_on_dict": (stream(b"}", body(1), b"a"), refusing("APPEND(S) needs a list")),
    "bytearray8_huge": (
        b"\x80\x05\x96" + struct.pack("<Q", 10**12) + b".",
        refusing("bytearray is 1,000,000,000,000"),
    ),
    "ext_code": (b"\x80\x02\x82\x01.", refusing("extension codes are not allowed")),
    "persistent_id": (b"\x80\x02" + body("x") + b"Q.", refusing("unsupported persistent id")),
    "scalar_short": (
        lambda: Reduce(np.float64(0).__reduce__()[0], (np.dtype("f8"), b"abc")),
        refusing("scalar of dtype float64 needs exactly 8 bytes"),
    ),
    "encode_utf16": (
        lambda: Reduce(__import__("_codecs").encode, ("abc", "utf-16")),
        refusing("_codecs.encode is only allowed"),
    ),
    "frombuffer_object": (
        lambda: Reduce(np.zeros(1).__reduce_ex__(5)[0], (b"x" * 8, np.dtype("O"), (1,), "C")),
        refusing("_frombuffer needs bytes and a non-object numpy dtype"),
    ),
    "frombuffer_short": (
        lambda: Reduce(np.zeros(1).__reduce_ex__(5)[0], (b"x" * 8, np.dtype("f8"), (9,), "C")),
        refusing("_frombuffer: 8 bytes do not fill an array (9,) float64"),
    ),
    "reconstruct_subclass": (
        lambda: Reduce(NP_RECONSTRUCT, (np.matrix, (0,), b"b")),
        refusing("refusing to unpickle numpy.matrix"),
    ),
}


def other_file_cases():
    return {
        "variation_number_str": ({"number": "abc"}, "variation_number.pkl: must hold an int, got a str"),
        "variation_number_bool": ({"number": True}, "variation_number.pkl: must hold an int, got a bool"),
        "variation_number_negative": ({"number": -1}, "variation_number.pkl: variation must lie in"),
        "variation_number_huge": ({"number": 10**30}, "variation_number.pkl: variation must lie in"),
        "descriptions_int": ({"descriptions": 5}, "variation_descriptions.pkl: must hold a non-empty list"),
        "descriptions_empty": (
            {"descriptions": []},
            "variation_descriptions.pkl: must hold a non-empty list",
        ),
        "descriptions_mixed": ({"descriptions": ["ok", 3]}, "variation_descriptions.pkl: must hold"),
    }


def png_header(width: int, height: int) -> bytes:
    """A PNG that declares ``width`` x ``height`` RGB but holds one empty IDAT (never decoded here)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")
    )


def _jpeg() -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.zeros((SIZE, SIZE, 3), np.uint8)).save(buf, format="JPEG")
    return buf.getvalue()


def _gray16() -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.zeros((SIZE, SIZE), np.uint16)).save(buf, format="PNG")
    return buf.getvalue()


PNG_CASES = {  # written over front_depth/0.png (front_rgb/0.png for the first)
    "png_30000_squared": (
        "front_rgb",
        png_header(30000, 30000),
        "front_rgb/0.png: refused as a decompression bomb",
    ),
    "png_over_limit": (
        "front_depth",
        png_header(5000, 5000),
        "front_depth/0.png: 5000x5000 (WxH) is over the limit",
    ),
    "png_wrong_size": (
        "front_depth",
        png_header(SIZE, SIZE + 1),
        "front_depth/0.png is 8x9 (WxH), expected 8x8",
    ),
    "png_garbage": ("front_depth", b"\x89PNG garbage", "front_depth/0.png: cannot read image"),
    "png_truncated": ("front_depth", png_header(SIZE, SIZE), "front_depth/0.png: cannot read image"),
    "png_is_jpeg": ("front_depth", _jpeg(), "front_depth/0.png: cannot read image"),
    "png_gray16": ("front_depth", _gray16(), "front_depth/0.png must be an 8-bit RGB PNG"),
    "png_missing": ("front_depth", None, "front_depth/0.png: missing image"),
    "png_directory": ("front_depth", "dir", "front_depth/0.png: not a regular file"),
    "camera_folder_name": ("bad cam", None, "converted demo: camera name 'bad cam': use letters"),
}

ALL_CASES = sorted([*FIELD_CASES, *PICKLE_CASES, *other_file_cases(), *PNG_CASES])


def build_case(root, images, case):
    """The episode folder for ``case`` and the text its error must contain."""
    kw = {}
    low_dim = Demo(make_observations())
    if case in FIELD_CASES or case in PICKLE_CASES:
        make, expected = FIELD_CASES.get(case) or PICKLE_CASES[case]
        low_dim = make() if callable(make) else make
    elif case in PNG_CASES:
        expected = PNG_CASES[case][2]
        if case == "camera_folder_name":  # misc has the camera's keys: only the name is wrong
            low_dim = Demo(make_observations())
            for o in low_dim._observations:
                o.misc.update({k.replace("front", "bad cam"): v for k, v in o.misc.items()})
    else:
        kw, expected = other_file_cases()[case]
    folder = write_episode(root, case, images, low_dim, **kw)
    if case in PNG_CASES:
        cam, data, _ = PNG_CASES[case]
        if cam == "bad cam":  # the only camera, renamed
            for kind in ("rgb", "depth"):
                (folder / f"front_{kind}").rename(folder / f"bad cam_{kind}")
            return folder, expected
        png = folder / cam / "0.png"
        png.unlink()
        if data == "dir":
            png.mkdir()
        elif data is not None:
            png.write_bytes(data)
    return folder, expected


def assert_clean(err: BaseException, folder, expected: str):
    message = str(err)
    assert type(err) is DataError, f"{type(err).__name__}: {message}"
    assert message.startswith(f"episode {folder}: "), message
    assert expected in message, message
    assert "\n" not in message


@contextmanager
def address_space_limit(extra: int = 1 << 30):
    """This process may grow by at most ``extra`` bytes of address space (a regression fails fast)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    size = int(re.search(r"VmSize:\s+(\d+) kB", Path("/proc/self/status").read_text()).group(1)) * 1024
    limit = size + extra if hard == resource.RLIM_INFINITY else min(size + extra, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@pytest.mark.parametrize("case", ALL_CASES)
def test_hostile_episode_gives_one_clean_error(case, tmp_path, images):
    folder, expected = build_case(tmp_path, images, case)
    with pytest.raises(Exception) as info, address_space_limit():
        load_episode(folder)
    assert_clean(info.value, folder, expected)


def test_corpus_size():
    assert len(ALL_CASES) >= 50 and len(set(ALL_CASES)) == len(ALL_CASES)


def test_base_episode_imports_with_every_protocol(tmp_path, images):
    """The corpus's base episode is valid, so each failure above is the case's own; protocols 0 and 1
    go through copyreg._reconstructor and _codecs.encode, 5 through _frombuffer."""
    for protocol in range(6):
        folder = write_episode(
            tmp_path, f"episode{protocol}", images, dump(Demo(make_observations()), protocol)
        )
        demo = load_episode(folder)
        assert demo.ignore_collisions.tolist() == [0, 1, 0, 0] and demo.metadata["ignore_collisions_recorded"]
        assert np.allclose(demo.ee_position[:, 0], [0, 0.1, 0.2, 0.3])
        assert np.allclose(demo.cameras["front"].extrinsics[0][:3, :2], -T_WC[:3, :2])  # PyRep axes flipped


def test_limits_on_elements_bytes_and_pixels(tmp_path, images, monkeypatch):
    """The per-file limits, lowered so that small files reach them."""
    ok = write_episode(tmp_path, "episode0", images, Demo(make_observations()))
    for name, value, expected in [
        ("MAX_PICKLE_ELEMENTS", 100, "low_dim_obs.pkl: more than 100 elements"),
        ("MAX_PICKLE_BYTES", 100, "low_dim_obs.pkl: the file is"),
        ("MAX_DECODED_BYTES", 100, "low_dim_obs.pkl: the decoded data is"),
        ("MAX_ARRAY_BYTES", 32, "low_dim_obs.pkl: array (7,) float64 is 56 bytes"),
        ("MAX_PNG_PIXELS", SIZE * SIZE - 1, "front_rgb/0.png: 8x8 (WxH) is over the limit of 63 pixels"),
    ]:
        with monkeypatch.context() as m:
            m.setattr(rlbench if name == "MAX_PNG_PIXELS" else rlbench_pickle, name, value)
            with pytest.raises(Exception) as info:
                load_episode(ok)
            assert_clean(info.value, ok, expected)
    with monkeypatch.context() as m:  # PIL's own limit, as a warning (between 1x and 2x) and as an error
        for limit in (SIZE * SIZE - 1, SIZE * SIZE // 2 - 1):
            m.setattr(Image, "MAX_IMAGE_PIXELS", limit)
            with pytest.raises(Exception) as info:
                load_episode(ok)
            assert_clean(info.value, ok, "front_rgb/0.png: refused as a decompression bomb")
    assert load_episode(ok).num_steps == T


def test_upstream_episodes_get_the_default_reported_once(tmp_path, images, capsys):
    root = tmp_path / "rlbench"
    for i in range(2):
        write_episode(root, f"episode{i}", images, Demo(make_observations(ignore_collisions=False)))
    write_episode(root, "episode2", images, Demo(make_observations()))  # PerAct's fork: recorded
    dst = tmp_path / "out.hdf5"
    assert main(["data", "import-rlbench", str(root), str(dst)]) == 0
    out = capsys.readouterr().out.splitlines()
    notes = [line for line in out if "ignore_collisions" in line]
    assert notes == [
        f"{dst}: 2 of them record no ignore_collisions (upstream RLBench): stored 0 at every step "
        "(set with --default-ignore-collisions)"
    ]
    with DemoReader(dst) as r:
        assert [r.demo(i).ignore_collisions.tolist() for i in range(3)] == [[0] * T, [0] * T, [0, 1, 0, 0]]
        assert [r[i].metadata["ignore_collisions_recorded"] for i in range(3)] == [False, False, True]
    episode1 = root / "task" / "variation0" / "episodes" / "episode1"
    summary = import_rlbench(episode1, tmp_path / "b.hdf5", progress=False, default_ignore_collisions=True)
    assert summary.ignore_collisions_defaulted == [str(episode1)]
    assert (
        main(
            [
                "data",
                "import-rlbench",
                str(episode1),
                str(tmp_path / "c.hdf5"),
                "--default-ignore-collisions",
                "1",
            ]
        )
        == 0
    )
    assert (
        "1 of them record no ignore_collisions (upstream RLBench): stored 1 at every step"
        in capsys.readouterr().out
    )
    for name in ("b.hdf5", "c.hdf5"):
        with DemoReader(tmp_path / name) as r:
            assert r.demo(0).ignore_collisions.tolist() == [1] * T


def test_cli_reports_a_hostile_episode_in_one_line(tmp_path, images, capsys):
    folder, expected = build_case(tmp_path, images, "near_str")
    assert main(["data", "import-rlbench", str(folder), str(tmp_path / "out.hdf5")]) == 2
    errors = [
        line for line in capsys.readouterr().err.splitlines() if "error" in line
    ]  # not the progress bar
    assert errors == [errors[0]] and errors[0].startswith(f"act3d data: error: episode {folder}: ")
    assert expected in errors[0]


# ---- memory bombs, at the real limits, in a child process under RLIMIT_AS ----

AS_LIMIT = 2 << 30
CHILD = textwrap.dedent(
    """
    import json, resource, sys, time
    resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
    resource.setrlimit(resource.RLIMIT_CPU, (60, 60))
    from act3d.data.rlbench import load_episode
    from act3d.data.schema import DataError
    for folder in sys.argv[1:]:
        start = time.perf_counter()
        try:
            load_episode(folder)
            kind, message = "none", ""
        except Exception as err:
            kind = "DataError" if type(err) is DataError else type(err).__name__
            message = str(err)
        print(json.dumps([folder, kind, message, time.perf_counter() - start]), flush=True)
    """
)


def _encode_amplified():
    text = "x" * (1 << 20)  # memoized once, then encoded 600 times: 600 MB if unbounded
    return [Reduce(__import__("_codecs").encode, (text, "latin1")) for _ in range(600)]


def _build_amplified():  # 3000 observations sharing one 1000-entry state: 3M attribute copies if unbounded
    return observations_with_state(3000, {f"a{i}": i for i in range(1000)})


BOMBS = {
    "nested_40_shared": (_nested(40), "low_dim_obs.pkl: objects nested deeper than 16 levels"),
    "wide_12_levels_shared": (  # 10**12 numbers as a tree, under the depth limit: the field check refuses
        lambda: Demo([Observation(gripper_pose=deep_shared(12, 10))]),
        "observation 0: gripper_pose: must be 7 numbers",
    ),
    "ndarray_call": (lambda: Reduce(np.ndarray, (HUGE,)), "low_dim_obs.pkl: refusing to create ndarray"),
    "reconstructor_ndarray": (
        lambda: Reduce(copyreg._reconstructor, (np.ndarray, np.ndarray, HUGE)),
        "low_dim_obs.pkl: copyreg._reconstructor may only make RLBench objects",
    ),
    "reconstruct_huge": (
        lambda: Reduce(NP_RECONSTRUCT, (np.ndarray, (10**5, 10**5), np.dtype("O"))),
        "low_dim_obs.pkl: array (100000, 100000) is 80,000,000,000 bytes, over the limit",
    ),
    "encode_amplified": (_encode_amplified, "low_dim_obs.pkl: the decoded data is"),
    "build_amplified": (_build_amplified, "low_dim_obs.pkl: more than 2,000,000 elements"),
}


@pytest.fixture(scope="module")
def bomb_results(tmp_path_factory, images):
    root = tmp_path_factory.mktemp("bombs")
    folders = {name: write_episode(root, name, images, make()) for name, (make, _) in BOMBS.items()}
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD.format(limit=AS_LIMIT), *map(str, folders.values())],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [json.loads(line) for line in proc.stdout.splitlines()]
    return {name: (folders[name], *rows[i][1:]) for i, name in enumerate(folders)}


@pytest.mark.parametrize("bomb", sorted(BOMBS))
def test_memory_bomb_is_refused_quickly(bomb, bomb_results):
    folder, kind, message, seconds = bomb_results[bomb]
    assert kind == "DataError", f"{kind}: {message}"
    assert message.startswith(f"episode {folder}: ") and BOMBS[bomb][1] in message, message
    assert seconds < 10
