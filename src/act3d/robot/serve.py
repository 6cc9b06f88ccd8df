"""``act3d serve CHECKPOINT``: an Act3D policy behind a WebSocket, msgpack messages (schema in :mod:`act3d.robot.wire`).

One model per process; connections are served by one thread each and inference is serialised by a lock, so
several clients may connect at once. A malformed request gets an error response naming the field and the
connection stays open; a message over ``max_size`` bytes closes that connection with code 1009
("message too big"); a missing or wrong token is refused at the handshake with HTTP 401. The server
listens on 127.0.0.1 unless given another host. SIGINT / SIGTERM close every connection and exit with 0.
"""

from __future__ import annotations

import hmac
import logging
import threading
import time
from dataclasses import asdict, replace
from http import HTTPStatus

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import Server, ServerConnection, serve

from act3d.errors import ConfigError, FieldError
from act3d.policy import Act3DPolicy
from act3d.robot import wire
from act3d.robot.sensors import WorkspaceCheck, check_workspace
from act3d.robot.wire import DEFAULT_HOST, DEFAULT_MAX_SIZE, DEFAULT_PORT
from act3d.views import fit_view

log = logging.getLogger("act3d.robot.serve")


def model_workspace(policy: Act3DPolicy, **limits) -> WorkspaceCheck:
    """The model's workspace box with :class:`WorkspaceCheck` ``limits`` (ee_margin, min_inside_fraction)."""
    cfg = policy.model.config
    return WorkspaceCheck(tuple(cfg.workspace_lower), tuple(cfg.workspace_upper), **limits)


class PolicyServer:
    """Serve ``policy`` on ws://host:port (``port=0`` picks a free port; see :attr:`port` after :meth:`start`).

    token: shared secret clients send as ``Authorization: Bearer <token>`` (None = no authentication).
    max_size: largest accepted message in bytes. workspace: scene checks (None = none).
    fit: how cameras of another aspect ratio reach the model's resolution (:func:`act3d.views.fit_view`).
    """

    def __init__(self, policy: Act3DPolicy, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 token: str | None = None, max_size: int = DEFAULT_MAX_SIZE,
                 workspace: WorkspaceCheck | None = None, fit: str = "crop"):
        if fit not in ("crop", "resize"):
            raise ConfigError(f"fit: expected 'crop' or 'resize', got {fit!r}")
        if max_size <= 0:
            raise ConfigError(f"max_size: expected a positive number of bytes, got {max_size}")
        if token is not None and not token:
            raise ConfigError("token: empty (give None for no authentication)")
        self.policy = policy
        self.host, self._port = host, port
        self.token = token
        self.max_size = max_size
        self.workspace = workspace
        self.fit = fit
        self._lock = threading.Lock()
        self._server: Server | None = None

    # -- lifecycle --------------------------------------------------------------------------------

    def start(self) -> PolicyServer:
        """Bind and listen (returns at once; call :meth:`serve_forever` or run it in a thread)."""
        self._server = serve(
            self._handle, self.host, self._port, process_request=self._authenticate, max_size=self.max_size,
            compression=None,
        )
        return self

    @property
    def port(self) -> int:
        if self._server is None:
            raise RuntimeError("server not started")
        return self._server.socket.getsockname()[1]

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def serve_forever(self) -> None:
        """Accept connections until :meth:`shutdown` (from another thread or a signal handler)."""
        if self._server is None:
            self.start()
        self._server.serve_forever()

    def shutdown(self) -> None:
        """Stop accepting, close open connections (code 1001), wait for their handlers. Idempotent."""
        if self._server is not None:
            self._server.shutdown()

    def __enter__(self) -> PolicyServer:
        return self.start() if self._server is None else self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    # -- protocol ---------------------------------------------------------------------------------

    def _authenticate(self, connection: ServerConnection, request):
        if self.token is None:
            return None
        header = request.headers.get("Authorization", "")
        given = header[len("Bearer "):] if header.startswith("Bearer ") else ""
        if hmac.compare_digest(given.encode(), self.token.encode()):
            return None
        problem = "wrong" if given else "missing"
        log.warning("refused %s: %s token", connection.remote_address, problem)
        return connection.respond(HTTPStatus.UNAUTHORIZED, f"token: {problem} (send 'Authorization: Bearer <token>')\n")

    def _handle(self, connection: ServerConnection) -> None:
        peer = connection.remote_address
        log.info("client %s connected", peer)
        try:
            for message in connection:
                connection.send(self.answer(message))
        except ConnectionClosed as closed:
            log.info("client %s: connection closed (%s)", peer, closed)
        else:
            log.info("client %s disconnected", peer)

    def info(self) -> dict:
        """What a client needs to know: cameras, resolution, workspace, limits."""
        cfg = self.policy.model.config
        return {
            "ok": True, "type": "info", "protocol": wire.PROTOCOL_VERSION, "cameras": list(self.policy.cameras),
            "image_size": list(self.policy.image_size), "workspace_lower": list(cfg.workspace_lower),
            "workspace_upper": list(cfg.workspace_upper), "max_size": self.max_size, "fit": self.fit,
            "workspace_check": asdict(self.workspace) if self.workspace else None,
        }

    def answer(self, message: bytes | str) -> bytes:
        """One request (msgpack bytes) -> one response (msgpack bytes). Never raises."""
        start = time.perf_counter()
        request_id = None
        try:
            request = wire.decode_request(wire.unpack(message))
            request_id = request.get("id")
            if request["type"] == "info":
                return wire.pack({**self.info(), "id": request_id})
            obs = wire.decode_observation(request)
            missing = [c for c in self.policy.cameras if c not in obs.cameras]
            if missing:
                raise FieldError("cameras", f"missing {missing} (the model uses {self.policy.cameras}, "
                                            f"got {list(obs.cameras)})")
            obs = replace(obs, cameras={c: fit_view(obs.cameras[c], self.policy.image_size, self.fit)
                                        for c in self.policy.cameras})
            inside = check_workspace(obs, self.workspace) if self.workspace else None
            decoded = time.perf_counter()
            with self._lock:
                acquired = time.perf_counter()
                keypose = self.policy.predict(obs)
            done = time.perf_counter()
            timing = {"decode_s": decoded - start, "wait_s": acquired - decoded, "inference_s": done - acquired,
                      "server_s": done - start}
            return wire.pack(wire.keypose_response(keypose, timing, request_id, workspace_inside_fraction=inside))
        except Exception as err:  # every failure becomes a response; the connection keeps serving
            response = wire.error_response(err, request_id)
            if response["error"]["code"] == "internal":
                log.exception("request %r failed", request_id)
            else:
                log.info("request %r rejected: %s", request_id, err)
            return wire.pack(response)
