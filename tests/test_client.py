"""PolicyClient against a scripted loopback server: timeouts skip late answers, refusals become ServerError."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from websockets.sync.server import serve

from act3d.errors import FieldError
from act3d.real_robot import wire
from act3d.real_robot.client import PolicyClient, ServerError
from act3d.types import CameraObservation, Keypose, Observation

OBS = Observation({"front": CameraObservation(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32),
                                              np.diag([4.0, 4.0, 1.0]), np.eye(4))},
                  "go", np.zeros(3), np.array([0, 0, 0, 1.0]), 1.0)


def scripted_handler(connection):
    """info -> immediately; the first predict answers after 0.6 s; predicts with gripper_open 0 are refused."""
    first = True
    for message in connection:
        request = wire.unpack(message)
        if request["type"] == "info":
            connection.send(wire.pack({"ok": True, "type": "info", "id": request["id"], "max_size": 10_000}))
            continue
        if first:
            time.sleep(0.6)
            first = False
        if request["gripper_open"] == 0.0:
            response = wire.error_response(FieldError("gripper_open", "refused"), request["id"])
        else:
            x = float(request["id"])
            response = wire.keypose_response(Keypose(np.array([x, 0, 0]), np.array([0, 0, 0, 1.0]), True),
                                             {"server_s": 0.0}, request["id"])
        connection.send(wire.pack(response))


@pytest.fixture
def url():
    with serve(scripted_handler, "127.0.0.1", 0) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        yield f"ws://127.0.0.1:{server.socket.getsockname()[1]}"
        server.shutdown()
    thread.join(timeout=10)


def test_a_timed_out_request_does_not_leak_its_late_answer_into_the_next(url):
    with PolicyClient(url, timeout=0.3) as client:
        with pytest.raises(TimeoutError):
            client.predict(OBS)  # id 1, answered late
        client.timeout = 5.0
        kp = client.predict(OBS)  # id 2: the late answer to id 1 is skipped
        assert kp.position[0] == 2.0 and kp.info["timing"]["round_trip_s"] > 0


def test_refusals_and_oversized_requests_raise_server_errors(url):
    with PolicyClient(url, timeout=5.0) as client:
        client.predict(OBS)
        with pytest.raises(ServerError, match="gripper_open: refused") as err:
            client.predict(Observation(OBS.cameras, "go", np.zeros(3), np.array([0, 0, 0, 1.0]), 0.0))
        assert err.value.code == "bad_request" and err.value.field == "gripper_open"
        big = CameraObservation(np.zeros((64, 64, 3), np.uint8), np.ones((64, 64), np.float32), np.eye(3), np.eye(4))
        with pytest.raises(ServerError, match="exceeds the server's max_size of 10000 bytes") as err:
            client.predict(Observation({"front": big}, "go", np.zeros(3), np.array([0, 0, 0, 1.0]), 1.0))
        assert err.value.code == "too_large"


def test_arguments_and_unreachable_servers():
    with pytest.raises(ValueError, match="depth_unit"):
        PolicyClient("ws://127.0.0.1:1", depth_unit="cm")
    with pytest.raises(ValueError, match="timeout"):
        PolicyClient("ws://127.0.0.1:1", timeout=0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: connections are refused
        with pytest.raises(OSError):
            PolicyClient(f"ws://127.0.0.1:{port}", open_timeout=2.0)
