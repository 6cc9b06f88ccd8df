"""``act3d serve CHECKPOINT``: a checkpoint's policy behind a WebSocket (see :mod:`act3d.real_robot.serve`)."""

from __future__ import annotations

import logging
import os
import signal
import threading

from act3d.real_robot.sensors import WorkspaceCheck
from act3d.real_robot.wire import DEFAULT_HOST, DEFAULT_MAX_SIZE, DEFAULT_PORT, TOKEN_ENV

log = logging.getLogger("act3d.serve")


STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _run(args) -> int:
    # Every thread started while serving (torch's, the server's) inherits these signals blocked, and the main
    # thread takes them with sigwait: a stop signal the kernel would hand to another thread can no longer
    # leave the main thread asleep in the server's select().
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        return _serve(args)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _serve(args) -> int:
    import torch

    from act3d.policy import Act3DPolicy
    from act3d.real_robot.serve import PolicyServer, model_workspace
    from act3d.train.checkpoint import resolve_pretrained_model

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
    if args.threads:
        torch.set_num_threads(args.threads)
    policy = Act3DPolicy.from_checkpoint(resolve_pretrained_model(args.checkpoint), device=args.device,
                                         num_ghost_points=args.ghost_points)
    workspace = None if args.no_workspace_check else model_workspace(
        policy, ee_margin=args.ee_margin, min_inside_fraction=args.min_inside_fraction)
    token = os.environ.get(TOKEN_ENV) or None
    server = PolicyServer(policy, args.host, args.port, token=token, max_size=int(args.max_message_mb * 2**20),
                          workspace=workspace, fit=args.fit, protocol=args.protocol).start()
    if token is None and args.host not in ("127.0.0.1", "localhost", "::1"):
        log.warning("listening on %s without a token: anyone who can reach it can drive the robot (set %s)",
                    args.host, TOKEN_ENV)
    protocol = "" if args.protocol == "native" else f", protocol {args.protocol}"
    print(f"act3d serve: listening on {server.url} (cameras {policy.cameras}, image size {policy.image_size}, "
          f"token {'required' if token else 'off'}{protocol})", flush=True)
    serving = threading.Thread(target=server.serve_forever, name="act3d-serve-accept")
    serving.start()
    try:
        signal.sigwait(STOP_SIGNALS)  # SIGINT or SIGTERM
    finally:
        server.shutdown()
        serving.join()
    print("act3d serve: stopped", flush=True)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="serve a checkpoint's policy over WebSocket (msgpack) to a robot",
        epilog=f"Authentication: set {TOKEN_ENV} to a shared secret; clients send it as a bearer token "
               "('Authorization: Api-Key <token>' with --protocol openpi).")
    p.add_argument("checkpoint", help="pretrained_model folder, checkpoints/<step> folder, or training output folder")
    p.add_argument("--host", default=DEFAULT_HOST, help="interface to listen on (0.0.0.0 = every interface)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="TCP port (0 = any free port, printed)")
    p.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    p.add_argument("--ghost-points", type=int, default=None, help="inference ghost points (default: the config's)")
    p.add_argument("--max-message-mb", type=float, default=DEFAULT_MAX_SIZE / 2**20,
                   help="largest request accepted, MiB")
    p.add_argument("--fit", choices=("crop", "resize"), default="crop",
                   help="cameras of another aspect ratio: centre-crop then resize, or resize only")
    p.add_argument("--ee-margin", type=float, default=WorkspaceCheck.ee_margin,
                   help="metres the end effector may lie outside the model's workspace box")
    p.add_argument("--min-inside-fraction", type=float, default=WorkspaceCheck.min_inside_fraction,
                   help="least fraction of valid depth points that must lie inside the workspace box")
    p.add_argument("--no-workspace-check", action="store_true", help="skip both workspace checks")
    p.add_argument("--protocol", choices=("native", "openpi"), default="native",
                   help="native: act3d's requests (act3d.real_robot.client); openpi: openpi's policy-server protocol "
                        "(metadata on connect, bare observation maps, 'actions' replies), for openpi's "
                        "WebsocketClientPolicy")
    p.set_defaults(func=_run)
