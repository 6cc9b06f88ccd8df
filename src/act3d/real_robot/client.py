"""``PolicyClient``: talk to ``act3d serve`` from the robot's computer.

    with PolicyClient("ws://127.0.0.1:8765", token=os.environ.get("ACT3D_TOKEN")) as client:
        keypose = client.predict(observation)   # Keypose; keypose.info["timing"] has the seconds
"""

from __future__ import annotations

import itertools
import time
from contextlib import ExitStack
from typing import Any

from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.frames import CloseCode
from websockets.sync.client import ClientConnection, connect

from act3d.errors import Act3DError, ConfigError
from act3d.real_robot import wire
from act3d.types import Keypose, Observation


class ServerError(Act3DError, RuntimeError):
    """The server refused a request. ``code``: one of :data:`act3d.real_robot.wire.ERROR_CODES`, ``unauthorized`` or
    ``too_large``; ``field``: the offending request field (or None); ``message``: the server's words."""

    def __init__(self, code: str, field: str | None, message: str):
        super().__init__(f"[{code}] {message}")
        self.code, self.field, self.message = code, field, message


class PolicyClient:
    """One WebSocket connection to a policy server.

    url: ``ws://host:port``. token: the server's shared secret (None if it runs without one).
    timeout: seconds to wait for one response. depth_unit: how depth travels (``"mm"``: uint16, half the
    bytes; ``"m"``: float32). The server's :meth:`info` is fetched on connect into :attr:`server_info`.
    """

    def __init__(self, url: str = "ws://127.0.0.1:8765", token: str | None = None, timeout: float = 60.0,
                 open_timeout: float = 10.0, depth_unit: str = "mm"):
        if depth_unit not in ("mm", "m"):
            raise ConfigError(f"depth_unit: expected 'mm' or 'm', got {depth_unit!r}")
        if not timeout > 0:
            raise ConfigError(f"timeout: expected seconds > 0, got {timeout}")
        self.url, self.timeout, self.depth_unit = url, timeout, depth_unit
        headers = {"Authorization": f"Bearer {token}"} if token else None
        self._stack = ExitStack()  # websockets >= 17 wants connect() entered as a context manager
        try:
            self._ws: ClientConnection = self._stack.enter_context(connect(
                url, additional_headers=headers, open_timeout=open_timeout, compression=None, proxy=None,
                max_size=2**24))
        except InvalidStatus as err:
            body = err.response.body.decode(errors="replace").strip()
            if err.response.status_code == 401:
                raise ServerError("unauthorized", "token", body) from None
            raise
        self._ids = itertools.count()
        self.server_info: dict = {}
        self.server_info = self.info()

    def _call(self, request: dict) -> dict:
        request_id = next(self._ids)
        payload = wire.pack({**request, "id": request_id})
        limit = self.server_info.get("max_size")
        if limit is not None and len(payload) > limit:
            raise ServerError("too_large", "message", f"request of {len(payload)} bytes exceeds the server's "
                              f"max_size of {limit} bytes (send fewer or smaller cameras, or depth_unit='mm')")
        deadline = time.monotonic() + self.timeout
        try:
            self._ws.send(payload)
            while True:  # skip late answers to requests that timed out earlier
                response = wire.unpack(self._ws.recv(timeout=max(0.0, deadline - time.monotonic())))
                if response.get("id") == request_id:
                    break
        except ConnectionClosed as err:
            if err.rcvd is not None and err.rcvd.code == CloseCode.MESSAGE_TOO_BIG:
                raise ServerError("too_large", "message", f"server closed the connection: {err.rcvd.reason}") from None
            raise
        if not response.get("ok"):
            e = response["error"]
            raise ServerError(e["code"], e.get("field"), e["message"])
        return response

    def info(self) -> dict:
        """The server's cameras, image_size, workspace_lower / upper, max_size, fit, workspace_check."""
        return self._call({"type": "info"})

    def predict(self, obs: Observation) -> Keypose:
        """The next keypose for ``obs``. ``info["timing"]``: the server's decode_s, wait_s, inference_s,
        server_s, plus round_trip_s measured here. Raises :class:`ServerError` when the server refuses."""
        start = time.perf_counter()
        response = self._call(wire.encode_observation(obs, self.depth_unit))
        keypose = wire.decode_keypose(response)
        keypose.info["timing"]["round_trip_s"] = time.perf_counter() - start
        return keypose

    def predict_raw(self, request: dict[str, Any]) -> dict:
        """Send a hand-built ``predict`` request (see :mod:`act3d.real_robot.wire`) and return the raw response."""
        return self._call({**request, "type": "predict"})

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
