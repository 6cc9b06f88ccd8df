"""The wire format: msgpack with numpy arrays, request validation naming the bad field."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from act3d.errors import FieldError, OutOfWorkspaceError
from act3d.real_robot import wire
from act3d.types import CameraObservation, Keypose, Observation


def observation() -> Observation:
    rng = np.random.default_rng(0)
    view = CameraObservation(
        rgb=rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), depth=rng.uniform(0.5, 1.5, (6, 8)).astype(np.float32),
        intrinsics=np.array([[8.0, 0, 3.5], [0, 8.0, 2.5], [0, 0, 1]]), extrinsics=np.eye(4),
    )
    return Observation({"front": view}, "stack the cups", np.array([0.4, 0.0, 0.3]), np.array([0, 0, 0, 1.0]), 1.0)


def test_arrays_round_trip_with_dtype_and_shape():
    msg = {"a": np.arange(6, dtype=np.uint16).reshape(2, 3), "b": [np.float32(1.5), np.zeros((0, 3))],
           "c": np.ones((2, 2), dtype=">f8")}
    out = wire.unpack(wire.pack(msg))
    assert out["a"].dtype == np.uint16 and out["a"].tolist() == [[0, 1, 2], [3, 4, 5]] and out["a"].flags.writeable
    assert out["b"][0] == 1.5 and out["b"][1].shape == (0, 3)
    assert out["c"].dtype == np.dtype("<f8") and out["c"].sum() == 4  # big-endian sent as little-endian
    with pytest.raises(TypeError, match="cannot go on the wire"):
        wire.pack({"x": np.array([object()])})


@pytest.mark.parametrize("payload, match", [
    (b"\xc1\xff", "message: not valid msgpack"),
    ("text", "message: expected a binary msgpack message"),
    (msgpack.packb({"__ndarray__": True, "dtype": "|O", "shape": [1], "data": b"12345678"}), "dtype '|O' not allowed"),
    (msgpack.packb({"__ndarray__": True, "dtype": "<f4", "shape": [4], "data": b"123"}), "does not hold shape"),
    (msgpack.packb({"__ndarray__": True, "shape": [4]}), "malformed array"),
])
def test_undecodable_messages_are_field_errors(payload, match):
    with pytest.raises(FieldError, match=match) as err:
        wire.unpack(payload)
    assert err.value.field == "message"


def _request(**changes) -> dict:
    req = wire.unpack(wire.pack(wire.encode_observation(observation())))
    cam = req["cameras"]["front"]
    for key, value in changes.items():
        if key.startswith("cam_"):
            if value is None:
                del cam[key[4:]]
            else:
                cam[key[4:]] = value
        elif value is None:
            del req[key]
        else:
            req[key] = value
    return req


def test_a_valid_request_decodes_to_the_observation():
    obs = wire.decode_observation(_request())
    ref = observation()
    view = obs.cameras["front"]
    assert view.depth.dtype == np.float32 and np.abs(view.depth - ref.cameras["front"].depth).max() <= 5e-4
    np.testing.assert_array_equal(view.rgb, ref.cameras["front"].rgb)
    assert obs.instruction == "stack the cups" and obs.gripper_open == 1.0
    float_depth = wire.decode_observation(wire.unpack(wire.pack(wire.encode_observation(ref, depth_unit="m"))))
    np.testing.assert_array_equal(float_depth.cameras["front"].depth, ref.cameras["front"].depth)


@pytest.mark.parametrize("changes, field, match", [
    ({"instruction": None}, "instruction", "expected a non-empty string"),
    ({"cameras": {}}, "cameras", "non-empty map"),
    ({"ee_position": [0.1, float("nan"), 0.2]}, "ee_position", "3 finite numbers"),
    ({"ee_position": np.zeros((2, 3))}, "ee_position", "3 finite numbers"),
    ({"ee_quat": [0, 0, 0, 2.0]}, "ee_quat", "unit quaternion"),
    ({"gripper_open": "yes"}, "gripper_open", "number in"),
    ({"extra": 1}, "extra", "unknown field"),
    ({"cam_rgb": None}, "cameras['front'].rgb", "missing"),
    ({"cam_rgb": np.zeros((6, 8, 3), np.float32)}, "cameras['front'].rgb", "uint8"),
    ({"cam_rgb": [[1, 2, 3]]}, "cameras['front'].rgb", "numpy array"),
    ({"cam_depth": np.zeros((5, 8), np.uint16)}, "cameras['front'].depth", "does not match rgb"),
    ({"cam_depth_unit": "m"}, "cameras['front'].depth", "unit 'm' needs float"),
    ({"cam_depth_unit": "inch"}, "cameras['front'].depth_unit", "expected one of"),
    ({"cam_intrinsics": np.full((3, 3), np.nan)}, "cameras['front'].intrinsics", "finite"),
    ({"cam_extrinsics": np.ones((4, 4))}, "cameras['front'].extrinsics", "rigid"),
    ({"cam_exposure": 3}, "cameras['front'].exposure", "unknown field"),
])
def test_malformed_requests_name_the_field(changes, field, match):
    with pytest.raises(FieldError, match=match) as err:
        wire.decode_observation(_request(**changes))
    assert err.value.field == field and str(err.value).startswith(field)


def test_responses_encode_keyposes_and_errors():
    kp = Keypose(np.array([0.1, 0.2, 0.3]), np.array([0, 0, 0, 1.0]), True, False,
                 {"gripper_open_probability": 0.9, "ignore_collisions_probability": 0.1})
    response = wire.unpack(wire.pack(wire.keypose_response(kp, {"server_s": 0.01}, 7, workspace_inside_fraction=0.8)))
    out = wire.decode_keypose(response)
    assert response["id"] == 7 and out.gripper_open and not out.ignore_collisions
    np.testing.assert_array_equal(out.position, kp.position)
    assert out.info["timing"] == {"server_s": 0.01} and out.info["workspace_inside_fraction"] == 0.8
    assert wire.error_response(FieldError("ee_quat", "bad"), 3)["error"] == {
        "code": "bad_request", "field": "ee_quat", "message": "ee_quat: bad"}
    assert wire.error_response(OutOfWorkspaceError("cameras", "far"))["error"]["code"] == "out_of_workspace"
    assert wire.error_response(RuntimeError("boom"))["error"] == {
        "code": "internal", "field": None, "message": "RuntimeError: boom"}
