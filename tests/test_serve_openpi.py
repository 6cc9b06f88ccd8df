"""``act3d serve --protocol openpi`` over a real loopback WebSocket, driven by a client written here against openpi's
protocol as described (raw ``websockets`` and ``msgpack`` calls, not the server's encoder; openpi-client is not on
PyPI): metadata first, a bare observation map answered by an ``actions`` map in openpi's bytes-keyed array layout
equal to the native protocol's answer, refusals as a text frame then a close, ``Api-Key`` authentication,
``/healthz``, and the native protocol's limits and batching."""

from __future__ import annotations

import http.client
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack

import msgpack
import numpy as np
import pytest
from fixtures_data import scene_observation
from fixtures_models import tiny_model
from fixtures_processes import running, stop
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

import act3d
from act3d.errors import ConfigError
from act3d.policy import Act3DPolicy
from act3d.real_robot import wire
from act3d.real_robot.serve import PolicyServer, model_workspace
from act3d.types import Observation

CAMERAS = ["front", "left"]
SIZE = 32


# --- an openpi client, from the protocol description -------------------------------------------------------------


def openpi_pack(obj) -> bytes:
    """msgpack with arrays as ``{b"__ndarray__": True, b"data", b"dtype", b"shape"}`` and numpy scalars as
    ``{b"__npgeneric__": True, b"data", b"dtype"}`` maps (bytes keys), as openpi's client packs them."""
    def default(o):
        if isinstance(o, np.ndarray):
            return {b"__ndarray__": True, b"data": o.tobytes(), b"dtype": o.dtype.str, b"shape": o.shape}
        if isinstance(o, np.generic):
            return {b"__npgeneric__": True, b"data": o.item(), b"dtype": o.dtype.str}
        raise TypeError(type(o))
    return msgpack.packb(obj, default=default, use_bin_type=True)


def openpi_unpack(data: bytes):
    def hook(m):
        if b"__ndarray__" in m:
            return np.ndarray(buffer=m[b"data"], dtype=np.dtype(m[b"dtype"]), shape=m[b"shape"])
        if b"__npgeneric__" in m:
            return np.dtype(m[b"dtype"]).type(m[b"data"])
        return m
    return msgpack.unpackb(data, object_hook=hook)


class OpenpiClient:
    """What openpi's ``WebsocketClientPolicy`` does: connect (``Api-Key`` header), wait for the metadata, then
    one binary frame per observation; a text frame is the server's error."""

    def __init__(self, url: str, api_key: str | None = None, max_size: int | None = None):
        headers = {"Authorization": f"Api-Key {api_key}"} if api_key else None
        self._stack = ExitStack()  # websockets >= 17 wants connect() entered as a context manager
        self.ws = self._stack.enter_context(connect(url, additional_headers=headers, compression=None,
                                                    max_size=max_size, proxy=None))
        self.metadata = openpi_unpack(self.ws.recv(timeout=30))

    def send(self, payload: bytes):
        self.ws.send(payload)
        return self.ws.recv(timeout=60)

    def infer(self, obs: dict) -> dict:
        reply = self.send(openpi_pack(obs))
        if isinstance(reply, str):
            raise RuntimeError(f"Error in inference server:\n{reply}")
        return openpi_unpack(reply)

    def close(self):
        self._stack.close()


def observation(instruction="touch the red box", ee_position=(0.4, 0.0, 0.3)) -> Observation:
    return scene_observation(SIZE, instruction, ee_position, CAMERAS)


def observation_map(obs: Observation, instruction_key: str = "prompt") -> dict:
    cameras = {name: {"rgb": v.rgb, "depth": v.depth.astype(np.float32), "depth_unit": "m",
                      "intrinsics": np.asarray(v.intrinsics, np.float64),
                      "extrinsics": np.asarray(v.extrinsics, np.float64)} for name, v in obs.cameras.items()}
    return {"cameras": cameras, instruction_key: obs.instruction, "ee_position": np.asarray(obs.ee_position),
            "ee_quat": np.asarray(obs.ee_quat), "gripper_open": np.float32(obs.gripper_open)}


# --- servers ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def policy():
    return Act3DPolicy(tiny_model(CAMERAS, SIZE))


@pytest.fixture(scope="module")
def server(policy):
    srv, thread = running(PolicyServer(policy, "127.0.0.1", 0, workspace=model_workspace(policy), protocol="openpi"))
    yield srv
    stop(srv, thread)


def native_answer(policy, obs: Observation) -> dict:
    """The native protocol's answer to ``obs`` (same workspace check), through PolicyServer.answer."""
    native = PolicyServer(policy, workspace=model_workspace(policy))
    try:
        return wire.unpack(native.answer(wire.pack(wire.encode_observation(obs, depth_unit="m"))))
    finally:
        native.shutdown()


def test_the_metadata_comes_first(server, policy):
    client = OpenpiClient(server.url)
    try:
        meta = client.metadata
    finally:
        client.close()
    cfg = policy.model.config
    assert meta["protocol"] == "openpi" and meta["act3d_version"] == act3d.__version__
    assert meta["cameras"] == CAMERAS and meta["image_size"] == [SIZE, SIZE]
    assert meta["workspace_lower"] == list(cfg.workspace_lower) and meta["workspace_upper"] == list(cfg.workspace_upper)
    assert set(meta["observation"]) >= {"cameras", "instruction", "ee_position", "ee_quat", "gripper_open"}
    assert set(meta["observation"]["cameras"]["<camera name>"]) == {"rgb", "depth", "depth_unit", "intrinsics",
                                                                     "extrinsics"}
    assert meta["actions"] == {"shape": [1, 9], "dtype": "float64", "fields": list(wire.OPENPI_ACTION_FIELDS)}
    assert meta["max_size"] == server.max_size and meta["max_instruction_chars"] == wire.MAX_INSTRUCTION_CHARS
    assert meta["max_camera_pixels"] == wire.MAX_CAMERA_PIXELS and meta["max_batch"] == server.max_batch
    assert meta["msgpack_limits"]["max_depth"] == wire.MAX_DEPTH and meta["workspace_check"] is not None


def test_the_reply_is_the_native_answer_in_openpis_layout(server, policy):
    obs = observation()
    want = native_answer(policy, obs)
    assert want["ok"], want
    kp = want["keypose"]
    vector = np.concatenate([kp["position"], kp["quat"], [float(kp["gripper_open"]), float(kp["ignore_collisions"])]])
    client = OpenpiClient(server.url)
    try:
        raw = client.send(openpi_pack(observation_map(obs)))
        second = client.infer(observation_map(obs, "instruction"))  # our own key works too
    finally:
        client.close()
    plain = msgpack.unpackb(raw)  # no hook: the array maps as they travel
    assert set(plain["actions"]) == {b"__ndarray__", b"data", b"dtype", b"shape"}
    assert set(plain["position"]) == {b"__ndarray__", b"data", b"dtype", b"shape"}
    for reply in (openpi_unpack(raw), second):
        actions = reply["actions"]
        assert actions.shape == (1, 9) and actions.dtype == np.float64
        assert np.array_equal(actions[0], vector)
        for key in ("position", "quat"):
            assert np.array_equal(reply[key], kp[key])
        for key in ("gripper_open", "ignore_collisions", "gripper_open_probability", "ignore_collisions_probability"):
            assert reply[key] == kp[key], key
        assert reply["workspace_inside_fraction"] == want["workspace_inside_fraction"] and reply["batch_size"] == 1
        assert 0 < reply["server_timing"]["infer_ms"] <= reply["server_timing"]["server_ms"]
    assert "prev_total_ms" not in openpi_unpack(raw)["server_timing"] and second["server_timing"]["prev_total_ms"] > 0


def _mutated(**changes) -> bytes:
    return openpi_pack({**observation_map(observation()), **changes})


@pytest.mark.parametrize("payload, prefix", [
    (_mutated(ee_position=np.array([0.1, np.nan, 0.2])), "bad_request: ee_position: expected 3 finite numbers"),
    (_mutated(ee_position=np.array([2.0, 0.0, 0.3])), "out_of_workspace: ee_position: [2.0, 0.0, 0.3] lies outside"),
    (_mutated(instruction="open it"), "bad_request: prompt: give the instruction once"),
    (_mutated(prompt=""), "bad_request: prompt: expected a non-empty string"),
    (_mutated(state=np.zeros(7)), "bad_request: state: unknown field"),
    (_mutated(type="info"), "bad_request: type: openpi mode takes observations only"),
    (b"\xc1garbage", "bad_message: message: not valid msgpack"),
    ("hello", "bad_message: message: expected a binary msgpack message"),
])
def test_a_refused_request_arrives_as_a_text_frame_then_a_close(server, payload, prefix):
    client = OpenpiClient(server.url)
    try:
        reply = client.send(payload)
        assert isinstance(reply, str) and reply.startswith(prefix), reply
        with pytest.raises(ConnectionClosed) as closed:
            client.ws.recv(timeout=10)
        assert closed.value.rcvd.code == 1008  # policy violation; the message was the frame before
    finally:
        client.close()
    # the server keeps serving other connections
    again = OpenpiClient(server.url)
    try:
        assert again.infer(observation_map(observation()))["actions"].shape == (1, 9)
    finally:
        again.close()


def test_the_key_is_an_api_key_healthz_needs_none_and_the_size_limit_holds(policy):
    srv, thread = running(PolicyServer(policy, "127.0.0.1", 0, token="s3cret", max_size=40_000, protocol="openpi"))
    try:
        for headers in (None, {"Authorization": "Api-Key wrong"}, {"Authorization": "Bearer s3cret"}):
            with pytest.raises(InvalidStatus) as refused, connect(srv.url, additional_headers=headers, proxy=None):
                pass
            assert refused.value.response.status_code == 401
            assert b"Authorization: Api-Key <token>" in refused.value.response.body
        conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=10)
        conn.request("GET", "/healthz")
        health = conn.getresponse()
        assert (health.status, health.read()) == (200, b"OK\n")
        conn.close()
        client = OpenpiClient(srv.url, api_key="s3cret")
        try:
            assert client.metadata["auth"] == "Authorization: Api-Key <token>" and client.metadata["max_size"] == 40_000
            assert client.infer(observation_map(observation()))["actions"].shape == (1, 9)
            client.ws.send(openpi_pack(observation_map(scene_observation(96, cameras=CAMERAS))))  # ~ 2 x 184 KB
            with pytest.raises(ConnectionClosed) as closed:
                client.ws.recv(timeout=10)
            assert closed.value.rcvd.code == 1009  # "message too big", as in the native protocol
        finally:
            client.close()
    finally:
        stop(srv, thread)


def test_concurrent_clients_are_batched_with_the_answers_they_get_alone(policy):
    observations = [observation(), observation("open the top drawer", (0.3, 0.1, 0.2))]
    alone = [native_answer(policy, o)["keypose"] for o in observations]
    srv, thread = running(PolicyServer(policy, "127.0.0.1", 0, max_batch=8, batch_window_s=1.0, protocol="openpi"))
    try:
        clients = [OpenpiClient(srv.url) for _ in observations]
        with ThreadPoolExecutor(len(clients)) as pool:
            replies = list(pool.map(lambda c, o: c.infer(observation_map(o)), clients, observations))
        for c in clients:
            c.close()
    finally:
        stop(srv, thread)
    for want, reply in zip(alone, replies, strict=True):
        assert reply["batch_size"] == 2
        np.testing.assert_allclose(reply["actions"][0, :3], want["position"], atol=1e-6)
        np.testing.assert_allclose(reply["quat"], want["quat"], atol=1e-5)
        assert (reply["gripper_open"], reply["ignore_collisions"]) == (want["gripper_open"], want["ignore_collisions"])


def test_the_protocol_option(policy):
    from act3d.cli import build_parser

    assert build_parser().parse_args(["serve", "ckpt", "--protocol", "openpi"]).protocol == "openpi"
    assert build_parser().parse_args(["serve", "ckpt"]).protocol == "native"
    with pytest.raises(ConfigError, match="protocol"):
        PolicyServer(policy, protocol="grpc")
