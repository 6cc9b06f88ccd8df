"""``act3d serve CHECKPOINT``: an Act3D policy behind a WebSocket, msgpack messages (schema in
:mod:`act3d.real_robot.wire`).

One model per process; each connection is served by its own thread, which decodes and validates its
requests, fits the views to the model's resolution, runs the workspace check and encodes the instruction
(:meth:`PolicyServer._prepare`) in parallel with other connections and with inference. Prepared requests
go to one inference thread that runs them in batches (:meth:`PolicyServer._batch_loop`): a batch closes
``batch_window_s`` after its first request was queued, as soon as it holds ``max_batch`` requests, or as
soon as every connected client has a request in it; it runs as one ``predict_batch`` and each answer goes
back to its own connection. If the batch fails, its requests run one by one, so one bad request fails
alone. Each request samples its ghost points from the policy's seed as if it ran alone, so an answer
depends on its observation only, not on batching or on other clients.

A malformed request gets an error response naming the field and the connection stays open; a message
over ``max_size`` bytes closes that connection with code 1009 ("message too big"); a missing, wrong or
repeated token is refused at the handshake with HTTP 401. The server listens on 127.0.0.1 unless given
another host. SIGINT / SIGTERM close every connection and exit with 0.

``protocol="openpi"`` (``act3d serve --protocol openpi``) frames the same requests the way openpi's policy
server does, so that openpi's ``WebsocketClientPolicy`` can use the policy as it is: on connect the server first
sends one metadata map (:meth:`PolicyServer.openpi_metadata`); then each binary frame is a bare observation map
(:func:`act3d.real_robot.wire.decode_openpi_request`) answered by the action map in openpi's array layout
(:func:`act3d.real_robot.wire.openpi_response`, with ``server_timing``). The token travels as
``Authorization: Api-Key <token>``; a refused request is answered by a text frame ``"<code>: <message>"``
(the error codes and messages of the native protocol), then the connection is closed (code 1008, or 1011 for
an internal error); ``GET /healthz`` answers 200 without a token. Decoding, limits, batching and errors are
the native protocol's: one request-handling core (:meth:`PolicyServer._reply`), two framings.
"""

from __future__ import annotations

import hmac
import logging
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field, replace
from http import HTTPStatus
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.frames import CloseCode
from websockets.sync.server import Server, ServerConnection, serve

import act3d
from act3d.errors import ConfigError, FieldError
from act3d.policy import Act3DPolicy
from act3d.real_robot import wire
from act3d.real_robot.sensors import WorkspaceCheck, check_workspace
from act3d.real_robot.wire import DEFAULT_HOST, DEFAULT_MAX_SIZE, DEFAULT_PORT
from act3d.types import Keypose, Observation
from act3d.views import fit_view

log = logging.getLogger("act3d.real_robot.serve")

DEFAULT_MAX_BATCH = 16  # requests per predict_batch; 1 = no batching (one inference at a time)
DEFAULT_BATCH_WINDOW_S = 0.005  # how long a batch waits for more requests after its first one
PROTOCOLS = ("native", "openpi")
#: the authorization scheme each protocol's clients send the token with
AUTH_SCHEMES = {"native": "Bearer", "openpi": "Api-Key"}


def model_workspace(policy: Act3DPolicy, **limits) -> WorkspaceCheck:
    """The model's workspace box with :class:`WorkspaceCheck` ``limits`` (ee_margin, min_inside_fraction)."""
    cfg = policy.model.config
    return WorkspaceCheck(tuple(cfg.workspace_lower), tuple(cfg.workspace_upper), **limits)


@dataclass
class _Job:
    """One prepared ``predict`` request on its way through the inference thread (times: perf_counter s)."""

    obs: Observation
    request_id: Any
    inside: float | None
    received: float
    queued: float
    done: threading.Event = field(default_factory=threading.Event)
    keypose: Keypose | None = None
    error: Exception | None = None
    started: float = 0.0
    finished: float = 0.0
    batch_size: int = 0


class PolicyServer:
    """Serve ``policy`` on ws://host:port (``port=0`` picks a free port; see :attr:`port` after :meth:`start`).

    token: shared secret clients send as ``Authorization: Bearer <token>`` (``Api-Key <token>`` under
    ``protocol="openpi"``; None = no authentication).
    max_size: largest accepted message in bytes. workspace: scene checks (None = none).
    fit: how cameras of another aspect ratio reach the model's resolution (:func:`act3d.views.fit_view`).
    max_batch: most requests per inference (1 = no batching). batch_window_s: how long a batch waits for
    more requests after its first one (seconds). protocol: ``native`` (the module's) or ``openpi`` (openpi's
    framing of the same requests, module docstring).
    """

    def __init__(self, policy: Act3DPolicy, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 token: str | None = None, max_size: int = DEFAULT_MAX_SIZE,
                 workspace: WorkspaceCheck | None = None, fit: str = "crop",
                 max_batch: int = DEFAULT_MAX_BATCH, batch_window_s: float = DEFAULT_BATCH_WINDOW_S,
                 protocol: str = "native"):
        if protocol not in PROTOCOLS:
            raise ConfigError(f"protocol: expected one of {list(PROTOCOLS)}, got {protocol!r}")
        if fit not in ("crop", "resize"):
            raise ConfigError(f"fit: expected 'crop' or 'resize', got {fit!r}")
        if max_size <= 0:
            raise ConfigError(f"max_size: expected a positive number of bytes, got {max_size}")
        if token is not None and not token:
            raise ConfigError("token: empty (give None for no authentication)")
        if not (isinstance(max_batch, int) and max_batch >= 1):
            raise ConfigError(f"max_batch: expected an integer >= 1, got {max_batch!r}")
        if not 0 <= batch_window_s <= 1:
            raise ConfigError(f"batch_window_s: expected seconds in [0, 1], got {batch_window_s!r}")
        self.policy = policy
        self.host, self._port = host, port
        self.token = token
        self.max_size = max_size
        self.workspace = workspace
        self.fit = fit
        self.max_batch, self.batch_window_s = max_batch, batch_window_s
        self.protocol = protocol
        self._server: Server | None = None
        self._cond = threading.Condition()  # guards the fields below
        self._pending: deque[_Job] = deque()
        self._clients = 0
        self._closing = False
        self._batcher: threading.Thread | None = None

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
        """Stop accepting, close open connections (code 1001), wait for their handlers, then stop the
        inference thread once it has answered every queued request. Idempotent."""
        if self._server is not None:
            self._server.shutdown()
        with self._cond:
            self._closing = True
            self._cond.notify_all()
            batcher = self._batcher
        if batcher is not None:
            batcher.join()

    def __enter__(self) -> PolicyServer:
        return self.start() if self._server is None else self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    # -- protocol ---------------------------------------------------------------------------------

    def _authenticate(self, connection: ServerConnection, request):
        if self.protocol == "openpi" and request.path == "/healthz":
            return connection.respond(HTTPStatus.OK, "OK\n")
        if self.token is None:
            return None
        scheme = AUTH_SCHEMES[self.protocol] + " "
        headers = request.headers.get_all("Authorization")
        header = headers[0] if len(headers) == 1 else ""
        given = header[len(scheme):] if header.startswith(scheme) else ""
        if hmac.compare_digest(given.encode(), self.token.encode()):
            return None
        problem = (f"{len(headers)} Authorization headers" if len(headers) > 1 else "wrong" if given
                   else "missing")
        log.warning("refused %s: %s token", connection.remote_address, problem)
        return connection.respond(HTTPStatus.UNAUTHORIZED,
                                  f"token: {problem} (send one 'Authorization: {scheme}<token>')\n")

    def _handle(self, connection: ServerConnection) -> None:
        peer = connection.remote_address
        log.info("client %s connected", peer)
        with self._cond:
            self._clients += 1
        try:
            if self.protocol == "openpi":
                self._openpi_session(connection)
            else:
                for message in connection:
                    received = time.perf_counter()
                    request = self._unpack(message)
                    message = None  # the raw bytes are not needed any more: one copy of the arrays from here on
                    connection.send(self._respond(request, received))
        except ConnectionClosed as closed:
            log.info("client %s: connection closed (%s)", peer, closed)
        else:
            log.info("client %s disconnected", peer)
        finally:
            with self._cond:
                self._clients -= 1
                self._cond.notify_all()  # a batch waiting for this client need not wait any more

    def _openpi_session(self, connection: ServerConnection) -> None:
        """One openpi client: the metadata, then an action map per observation map, until the client leaves or
        a request is refused (a text frame with the error, then a close)."""
        connection.send(wire.pack_openpi(self.openpi_metadata()))
        previous_ms = None
        for message in connection:
            received = time.perf_counter()
            request = self._unpack(message)
            message = None  # the raw bytes are not needed any more: one copy of the arrays from here on
            response = self._reply(request, received, wire.decode_openpi_request)
            if not response["ok"]:
                error = response["error"]
                connection.send(f"{error['code']}: {error['message']}")  # openpi clients raise on a text frame
                internal = error["code"] == "internal"
                connection.close(CloseCode.INTERNAL_ERROR if internal else CloseCode.POLICY_VIOLATION,
                                 f"{error['code']}: the error is in the previous frame")
                return
            timing = {f"{k[:-2]}_ms" if k != "inference_s" else "infer_ms": v * 1e3
                      for k, v in response["timing"].items()}
            if previous_ms is not None:
                timing["prev_total_ms"] = previous_ms  # the previous request, received to answer sent
            connection.send(wire.pack_openpi(wire.openpi_response(response, timing)))
            previous_ms = (time.perf_counter() - received) * 1e3

    def openpi_metadata(self) -> dict:
        """What an openpi client receives on connect: :meth:`info`'s cameras, image size, workspace box and
        limits, the msgpack limits, the act3d version, the observation fields expected
        (:data:`act3d.real_robot.wire.OPENPI_OBSERVATION`) and the reply's ``actions`` columns."""
        info = {k: v for k, v in self.info().items() if k not in ("ok", "type", "protocol")}
        return {
            "protocol": "openpi", "act3d_version": act3d.__version__, "wire_version": wire.PROTOCOL_VERSION, **info,
            "msgpack_limits": {"max_depth": wire.MAX_DEPTH, "max_containers": wire.MAX_CONTAINERS,
                               "max_container_len": wire.MAX_CONTAINER_LEN, "max_str_bytes": wire.MAX_STR_BYTES},
            "auth": f"Authorization: {AUTH_SCHEMES['openpi']} <token>" if self.token else None,
            "observation": wire.OPENPI_OBSERVATION,
            "actions": {"shape": [1, len(wire.OPENPI_ACTION_FIELDS)], "dtype": "float64",
                        "fields": list(wire.OPENPI_ACTION_FIELDS)},
        }

    def info(self) -> dict:
        """What a client needs to know: cameras, resolution, workspace, limits."""
        cfg = self.policy.model.config
        return {
            "ok": True, "type": "info", "protocol": wire.PROTOCOL_VERSION, "cameras": list(self.policy.cameras),
            "image_size": list(self.policy.image_size), "workspace_lower": list(cfg.workspace_lower),
            "workspace_upper": list(cfg.workspace_upper), "max_size": self.max_size, "fit": self.fit,
            "workspace_check": asdict(self.workspace) if self.workspace else None,
            "max_instruction_chars": wire.MAX_INSTRUCTION_CHARS, "max_camera_pixels": wire.MAX_CAMERA_PIXELS,
            "max_batch": self.max_batch, "batch_window_s": self.batch_window_s,
        }

    def answer(self, message: bytes | str) -> bytes:
        """One request (msgpack bytes) -> one response (msgpack bytes). Never raises; may be called from
        several threads at once (their requests are batched)."""
        received = time.perf_counter()
        return self._respond(self._unpack(message), received)

    @staticmethod
    def _unpack(message: bytes | str) -> Any:
        """msgpack -> the request object, or the :class:`FieldError` refusing it (answered by :meth:`_respond`)."""
        try:
            return wire.unpack(message)
        except FieldError as err:
            return err

    def _respond(self, request: Any, received: float) -> bytes:
        """A decoded request (or the error decoding it) -> response bytes. Never raises."""
        return wire.pack(self._reply(request, received))

    def _reply(self, request: Any, received: float, decode=wire.decode_request) -> dict:
        """The request-handling core of both protocols: a decoded request (or the error decoding it), its
        envelope checked by ``decode`` -> the response (:func:`act3d.real_robot.wire.keypose_response`, the
        info, or :func:`act3d.real_robot.wire.error_response`). Never raises."""
        request_id = None
        try:
            if isinstance(request, Exception):
                raise request
            request = decode(request)
            request_id = request.get("id")
            if request["type"] == "info":
                return {**self.info(), "id": request_id}
            job = self._prepare(request, received)
            self._run(job)
            timing = {"decode_s": job.queued - received, "wait_s": job.started - job.queued,
                      "inference_s": job.finished - job.started, "server_s": time.perf_counter() - received}
            return wire.keypose_response(job.keypose, timing, request_id, workspace_inside_fraction=job.inside,
                                         batch_size=job.batch_size)
        except Exception as err:  # every failure becomes a response; the connection keeps serving
            response = wire.error_response(err, request_id)
            if response["error"]["code"] == "internal":
                log.exception("request %r failed", request_id)
            else:
                log.info("request %r rejected: %s", request_id, err)
            return response

    # -- preparation (connection threads) and inference (one thread) --------------------------------

    def _prepare(self, request: dict, received: float) -> _Job:
        """Everything before inference, on the connection's thread: validate, fit the views to the model's
        resolution, check the workspace, encode the instruction (into the text encoder's cache)."""
        obs = wire.decode_observation(request)
        missing = [c for c in self.policy.cameras if c not in obs.cameras]
        if missing:
            raise FieldError("cameras", f"missing {missing} (the model uses {self.policy.cameras}, "
                                        f"got {list(obs.cameras)})")
        obs = replace(obs, cameras={c: fit_view(obs.cameras[c], self.policy.image_size, self.fit)
                                    for c in self.policy.cameras})
        inside = check_workspace(obs, self.workspace) if self.workspace else None
        self.policy.model.encode_instructions([obs.instruction])
        return _Job(obs, request.get("id"), inside, received, time.perf_counter())

    def _run(self, job: _Job) -> None:
        """Queue ``job`` for the inference thread and wait for it; raises the job's error."""
        with self._cond:
            if self._closing:
                raise RuntimeError("server shutting down")
            if self._batcher is None:
                self._batcher = threading.Thread(target=self._batch_loop, name="act3d-serve-inference",
                                                 daemon=True)
                self._batcher.start()
            self._pending.append(job)
            self._cond.notify_all()
        job.done.wait()
        if job.error is not None:
            raise job.error

    def _batch_loop(self) -> None:
        """The inference thread: take batches from the queue until :meth:`shutdown` and the queue is empty."""
        while True:
            with self._cond:
                while not self._pending and not self._closing:
                    self._cond.wait()
                if not self._pending:
                    return
                deadline = self._pending[0].queued + self.batch_window_s
                while (len(self._pending) < min(self.max_batch, self._clients) and not self._closing
                       and (remaining := deadline - time.perf_counter()) > 0):
                    self._cond.wait(remaining)
                batch = [self._pending.popleft() for _ in range(min(self.max_batch, len(self._pending)))]
            try:
                self._infer(batch)
            finally:  # never leave a connection waiting, whatever happened
                for job in batch:
                    if not job.done.is_set():
                        job.error = job.error or RuntimeError("inference thread failed")
                        job.done.set()

    def _infer(self, batch: list[_Job]) -> None:
        """Run ``batch`` as one ``predict_batch``; if that fails, each job alone (so only bad ones fail)."""
        groups = [batch]
        while groups:
            jobs = groups.pop(0)
            started = time.perf_counter()
            try:
                keyposes = self.policy.predict_batch([j.obs for j in jobs], seeds=[self.policy.seed] * len(jobs))
            except Exception as err:
                if len(jobs) > 1:
                    log.info("batch of %d failed (%s): running its requests one by one", len(jobs), err)
                    groups.extend([j] for j in jobs)
                    continue
                keyposes = [None]
                jobs[0].error = err
            finished = time.perf_counter()
            for job, keypose in zip(jobs, keyposes, strict=True):
                job.keypose, job.started, job.finished, job.batch_size = keypose, started, finished, len(jobs)
                job.done.set()
