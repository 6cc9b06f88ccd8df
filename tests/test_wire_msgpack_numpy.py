"""Wire compatibility: requests whose arrays are packed the way the common msgpack-numpy packers pack them
(openpi's byte-keyed ``__ndarray__`` maps, the msgpack_numpy package's ``nd`` maps), built by hand here with
plain ``msgpack.packb``, decode to the same observation and get the same answer as our own encoding."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from fixtures_data import scene_observation
from fixtures_models import tiny_model

from act3d.errors import FieldError
from act3d.policy import Act3DPolicy
from act3d.real_robot import wire
from act3d.real_robot.serve import PolicyServer, model_workspace
from act3d.types import Observation

CAMERAS = ["front", "left"]
SIZE = 32


def observation() -> Observation:
    return scene_observation(SIZE, cameras=CAMERAS)


def openpi_array(a: np.ndarray) -> dict:
    return {b"__ndarray__": True, b"data": a.tobytes(), b"dtype": a.dtype.str, b"shape": a.shape}


def msgpack_numpy_array(a: np.ndarray) -> dict:
    return {b"nd": True, b"type": a.dtype.str, b"kind": b"", b"shape": a.shape, b"data": a.tobytes()}


def openpi_scalar(x: np.generic) -> dict:
    return {b"__npgeneric__": True, b"data": x.item(), b"dtype": x.dtype.str}


def msgpack_numpy_scalar(x: np.generic) -> dict:
    return {b"nd": False, b"type": x.dtype.str, b"data": x.tobytes()}


PACKERS = {"openpi": (openpi_array, openpi_scalar), "msgpack_numpy": (msgpack_numpy_array, msgpack_numpy_scalar)}


def hand_packed(obs: Observation, packer: str) -> bytes:
    """The ``predict`` request for ``obs`` (float32 metres depth), every array and the gripper scalar packed by
    ``packer``'s layout; raw msgpack, as a client using that packer sends it."""
    array, scalar = PACKERS[packer]
    cameras = {name: {"rgb": array(v.rgb), "depth": array(v.depth.astype(np.float32)), "depth_unit": "m",
                      "intrinsics": array(v.intrinsics), "extrinsics": array(v.extrinsics)}
               for name, v in obs.cameras.items()}
    return msgpack.packb({"type": "predict", "cameras": cameras, "instruction": obs.instruction,
                          "ee_position": array(obs.ee_position), "ee_quat": array(obs.ee_quat),
                          "gripper_open": scalar(np.float32(obs.gripper_open))}, use_bin_type=True)


def native(obs: Observation) -> bytes:
    return wire.pack(wire.encode_observation(obs, depth_unit="m"))


def decoded(message: bytes) -> Observation:
    return wire.decode_observation(wire.decode_request(wire.unpack(message)))


@pytest.mark.parametrize("packer", list(PACKERS))
def test_hand_packed_requests_decode_to_the_native_observation(packer):
    obs = observation()
    want, got = decoded(native(obs)), decoded(hand_packed(obs, packer))
    assert got.cameras.keys() == want.cameras.keys()
    for name in want.cameras:
        for key in ("rgb", "depth", "intrinsics", "extrinsics"):
            a, b = getattr(want.cameras[name], key), getattr(got.cameras[name], key)
            assert a.dtype == b.dtype and np.array_equal(a, b), (name, key)
    for key in ("ee_position", "ee_quat"):
        assert np.array_equal(getattr(want, key), getattr(got, key))
    assert (got.instruction, got.gripper_open) == (want.instruction, want.gripper_open) == (obs.instruction, 1.0)


@pytest.fixture(scope="module")
def server():
    policy = Act3DPolicy(tiny_model(CAMERAS, SIZE))
    srv = PolicyServer(policy, workspace=model_workspace(policy))  # answer() only: no socket needed
    yield srv
    srv.shutdown()


@pytest.mark.parametrize("packer", list(PACKERS))
def test_the_server_answers_a_hand_packed_request_as_the_native_one(server, packer):
    obs = observation()
    want, got = wire.unpack(server.answer(native(obs))), wire.unpack(server.answer(hand_packed(obs, packer)))
    assert want["ok"] and got["ok"], (want, got)
    for key in ("position", "quat"):
        assert np.array_equal(want["keypose"][key], got["keypose"][key])
    assert want["keypose"]["gripper_open"] == got["keypose"]["gripper_open"]


@pytest.mark.parametrize("layout, field, match", [
    ({b"nd": True, b"type": [["a", "<f4"]], b"kind": b"V", b"shape": [1], b"data": bytes(4)}, "x",
     "kind b'V' not allowed"),
    ({b"nd": True, b"type": "|O", b"kind": b"", b"shape": [1], b"data": bytes(8)}, "x", "dtype '|O' not allowed"),
    ({b"__ndarray__": True, b"dtype": "<f4", b"shape": [4], b"data": bytes(3)}, "x", "does not hold shape"),
    ({b"__ndarray__": True, b"dtype": "<f4", b"shape": [2**40], b"data": b""}, "x", "array shape"),
    ({b"nd": False, b"type": "<f8", b"data": bytes(3)}, "x", "malformed scalar"),
    ({b"__npgeneric__": True, b"dtype": "<f8", b"data": "1.0"}, "x", "malformed scalar"),
    ({b"__ndarray__": True, b"dtype": ">f8", b"shape": [1], b"data": bytes(8)}, "x", "dtype '>f8' not allowed"),
])
def test_malformed_foreign_arrays_keep_every_check_and_name_the_field(layout, field, match):
    with pytest.raises(FieldError, match=match) as err:
        wire.unpack(msgpack.packb({"x": layout}, use_bin_type=True))
    assert err.value.field == field and str(err.value).startswith(field)
