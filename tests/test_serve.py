"""The policy server over a real loopback WebSocket: predictions, errors naming the problem while the server
keeps serving, authentication, message size limits, concurrent clients, clean shutdown."""

from __future__ import annotations

import signal
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest
from fixtures_data import scene_observation
from fixtures_models import serve_subprocess, tiny_model
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from act3d.policy import Act3DPolicy
from act3d.real_robot import wire
from act3d.real_robot.client import PolicyClient, ServerError
from act3d.real_robot.sensors import depth_to_millimetres
from act3d.real_robot.serve import PolicyServer, model_workspace
from act3d.types import Observation

CAMERAS = ["front", "left"]


@pytest.fixture(scope="module")
def policy():
    return Act3DPolicy(tiny_model(CAMERAS, 32))


def observation(size: int = 48) -> Observation:
    return scene_observation(size, cameras=CAMERAS)


@pytest.fixture
def server(policy, request):
    options = getattr(request, "param", {})
    srv = PolicyServer(policy, "127.0.0.1", 0, workspace=model_workspace(policy), **options).start()
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    thread.join(timeout=10)
    assert not thread.is_alive()


def test_predict_returns_a_keypose_with_timing(server):
    with PolicyClient(server.url, timeout=30) as client:
        info = client.server_info
        assert info["cameras"] == CAMERAS and info["image_size"] == [32, 32]
        assert info["protocol"] == wire.PROTOCOL_VERSION
        assert info["workspace_check"]["min_inside_fraction"] == 0.1
        kp = client.predict(observation())  # 48 x 48 cameras, resized to 32 x 32 by the server
        lo, hi = np.array(info["workspace_lower"]), np.array(info["workspace_upper"])
        assert kp.position.shape == (3,) and np.all(kp.position >= lo - 0.05) and np.all(kp.position <= hi + 0.05)
        assert abs(np.linalg.norm(kp.quat) - 1) < 1e-6 and isinstance(kp.gripper_open, bool)
        t = kp.info["timing"]
        assert 0 < t["inference_s"] <= t["server_s"] <= t["round_trip_s"]
        assert 0 < kp.info["workspace_inside_fraction"] <= 1


def test_bad_requests_get_errors_naming_the_field_and_the_connection_keeps_serving(server):
    obs = observation()
    with PolicyClient(server.url, timeout=30) as client:
        request = wire.encode_observation(obs)
        bad = {**request, "ee_position": np.array([0.1, np.nan, 0.2])}
        with pytest.raises(ServerError, match="ee_position: expected 3 finite numbers") as err:
            client.predict_raw(bad)
        assert err.value.code == "bad_request" and err.value.field == "ee_position"
        cams = {**request["cameras"], "front": {**request["cameras"]["front"], "rgb": np.zeros((48, 48), np.uint8)}}
        with pytest.raises(ServerError, match=r"cameras\['front'\]\.rgb") as err:
            client.predict_raw({**request, "cameras": cams})
        with pytest.raises(ServerError, match=r"cameras: missing \['left'\]"):
            client.predict_raw({**request, "cameras": {"front": request["cameras"]["front"]}})
        with pytest.raises(ServerError, match="instruction: missing|instruction: expected"):
            client.predict_raw({k: v for k, v in request.items() if k != "instruction"})
        far = replace(obs, ee_position=np.array([2.0, 0.0, 0.3]))
        with pytest.raises(ServerError, match=r"ee_position: \[2.0, 0.0, 0.3\] lies outside") as err:
            client.predict(far)
        assert err.value.code == "out_of_workspace"
        front = obs.cameras["front"]
        metres_as_mm = {**request["cameras"]["front"], "depth": depth_to_millimetres(front.depth * 10)}
        with pytest.raises(ServerError, match="of the valid depth points lie inside the model's workspace"):
            client.predict_raw({**request, "cameras": {**request["cameras"], "front": metres_as_mm,
                                                       "left": metres_as_mm}})
        assert client.predict(obs).position.shape == (3,)  # same connection, still serving
    with connect(server.url, proxy=None) as raw:  # bytes that are not msgpack, then a text frame
        raw.send(b"\xc1garbage")
        assert wire.unpack(raw.recv(timeout=10))["error"]["code"] == "bad_message"
        raw.send("hello")
        assert "binary msgpack" in wire.unpack(raw.recv(timeout=10))["error"]["message"]


@pytest.mark.parametrize("server", [{"max_size": 40_000}], indirect=True)
def test_an_oversized_message_closes_that_connection_only(server):
    small = observation(16)
    with PolicyClient(server.url, timeout=30) as other:
        with connect(server.url, proxy=None, max_size=None) as raw:
            raw.send(wire.pack(wire.encode_observation(observation(96))))  # ~ 2 x 46 KB
            with pytest.raises(ConnectionClosed) as err:
                raw.recv(timeout=10)
            assert err.value.rcvd.code == 1009  # "message too big"
        with PolicyClient(server.url) as client, pytest.raises(ServerError, match="exceeds the server's max_size"):
            client.predict(observation(96))  # the client checks before sending
        assert other.predict(small).position.shape == (3,)


@pytest.mark.parametrize("server", [{"token": "s3cret"}], indirect=True)
def test_a_shared_token_is_required(server):
    for token in (None, "wrong"):
        with pytest.raises(ServerError, match="token: (missing|wrong)") as err:
            PolicyClient(server.url, token=token)
        assert err.value.code == "unauthorized" and err.value.field == "token"
    with PolicyClient(server.url, token="s3cret") as client:
        assert client.server_info["cameras"] == CAMERAS


def test_several_clients_at_once_and_shutdown_closes_them(server):
    obs = observation(32)
    clients = [PolicyClient(server.url, timeout=60) for _ in range(3)]

    def work(client):
        return [client.predict(obs).position for _ in range(2)]

    with ThreadPoolExecutor(len(clients)) as pool:
        results = list(pool.map(work, clients))
    assert len(results) == 3 and all(len(r) == 2 for r in results)
    assert len(server._server.connections) == 3
    server.shutdown()  # the fixture's serve_forever thread must end; clients see "going away"
    for client in clients:
        with pytest.raises(ConnectionClosed):
            client.info()


def test_the_command_and_the_server_reject_bad_arguments(policy, tmp_path, capsys):
    from act3d.cli import main

    assert main(["serve", str(tmp_path / "no_such_checkpoint")]) == 2
    assert "no_such_checkpoint" in capsys.readouterr().err
    for bad, match in [({"fit": "stretch"}, "fit"), ({"max_size": 0}, "max_size"), ({"token": ""}, "token")]:
        with pytest.raises(ValueError, match=match):
            PolicyServer(policy, **bad)


def test_act3d_serve_stops_on_sigint_with_a_client_connected(tmp_path):
    tiny_model(CAMERAS, 32).save_pretrained(tmp_path / "ckpt")
    with serve_subprocess(tmp_path / "ckpt") as (proc, url):
        client = PolicyClient(url, timeout=30)
        assert client.predict(observation()).position.shape == (3,)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "act3d serve: stopped" in out
        with pytest.raises(ConnectionClosed) as closed:
            client.info()
        assert closed.value.rcvd.code == 1001  # going away
