"""Policy-server latency (p50 / p95) per request size and per number of concurrent clients, as JSON.

Concurrent clients are measured with dynamic batching off ("before": ``max_batch=1``, one inference at a time)
and on ("after"), with the ratios; with ``--before-source DIR`` the "before" server is instead the server of
another checkout of this project (e.g. ``git worktree add DIR <commit>``), run from ``DIR/src`` as it was then.

Each server runs in its own process on 127.0.0.1 (workspace checks on) with an untrained model (built in that
process, by that process's code) of a training config (``cpu-quickstart`` by default: EfficientNet-Lite0 +
MiniLM, 4 cameras at 128 x 128, 3000 inference ghost points; random weights, same speed). Clients send four
synthetic RGB-D views of a floor and a box and measure the round trip; the server reports its decode (unpack,
validate, crop / resize, workspace check, instruction encoding), queue wait, inference seconds and batch size.
Both servers stay up for the whole run and the client counts alternate between them, so a change of machine
load hits both alike.

    python benchmarks/bench_serve.py                             # every size, then 1 / 4 / 20 clients
    python benchmarks/bench_serve.py --sizes --clients 1 4 20 --requests 10     # concurrency only
    python benchmarks/bench_serve.py --sizes 128x128 --depth-units mm --clients 2 --requests 2   # smoke
    python benchmarks/bench_serve.py --sizes --clients 1 4 20 --before-source /tmp/old   # an older server
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

SIZES = ("128x128", "256x256", "640x576", "1280x720")  # model-native, paper, Azure Kinect NFOV depth, 720p colour
CAMERA_EYES = {"front": (1.3, 0.0, 0.9), "left_shoulder": (0.3, 0.8, 0.9), "right_shoulder": (0.3, -0.8, 0.9),
               "wrist": (0.2, 0.0, 0.7)}
WARMUP = 2  # untimed requests per client before the timed ones


def synthetic_view(eye, H: int, W: int):
    """A camera at ``eye`` looking at a floor (z = 0.01) with a 20 cm box (top at z = 0.1) at (0.2, 0, *)."""
    from act3d import geometry
    from act3d.types import CameraObservation

    K = np.array([[0.8 * W, 0, (W - 1) / 2], [0, 0.8 * W, (H - 1) / 2], [0, 0, 1]])
    T = geometry.look_at(eye, (0.1, 0.0, 0.0))
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1) @ T[:3, :3].T
    t_top = (0.1 - T[2, 3]) / rays[..., 2]
    hit = T[:3, 3] + t_top[..., None] * rays
    on_box = np.all(np.abs(hit[..., :2] - (0.2, 0.0)) <= 0.1, axis=-1)
    depth = np.where(on_box, t_top, (0.01 - T[2, 3]) / rays[..., 2]).astype(np.float32)
    rgb = np.full((H, W, 3), 110, np.uint8)
    rgb[on_box] = (200, 30, 30)
    return CameraObservation(rgb, depth, K, T)


def synthetic_observation(size: str):
    from act3d.types import Observation

    W, H = (int(s) for s in size.lower().split("x"))
    cams = {name: synthetic_view(eye, H, W) for name, eye in CAMERA_EYES.items()}
    return Observation(cams, "put the red block in the bowl", np.array([0.0, 0.0, 0.4]),
                       np.array([1.0, 0.0, 0.0, 0.0]), 1.0)


def percentile_ms(seconds: list[float], q: float) -> float:
    """The ``q`` quantile (nearest rank) of ``seconds``, in milliseconds."""
    values = sorted(seconds)
    return round(1000 * values[min(len(values) - 1, int(q * len(values)))], 1)


def summarise(timings: list[dict]) -> dict:
    """Round-trip p50 / p95 / max / mean, the server's total max and its decode, wait and inference p50 (ms),
    mean batch size; a server timing an older server does not report is left out."""
    def ms(key, q):
        return percentile_ms([t[key] for t in timings], q)

    out = {"requests": len(timings), "p50_ms": ms("round_trip_s", 0.5), "p95_ms": ms("round_trip_s", 0.95),
           "max_ms": ms("round_trip_s", 1.0),
           "mean_ms": round(1000 * statistics.fmean(t["round_trip_s"] for t in timings), 1)}
    reported = {k for k in timings[0] if all(t.get(k) is not None for t in timings)}
    for name, key, q in (("server_max_ms", "server_s", 1.0), ("server_decode_p50_ms", "decode_s", 0.5),
                         ("wait_p50_ms", "wait_s", 0.5), ("inference_p50_ms", "inference_s", 0.5)):
        if key in reported:
            out[name] = ms(key, q)
    if "batch_size" in reported:
        out["mean_batch_size"] = round(statistics.fmean(t["batch_size"] for t in timings), 2)
    return out


def measure(url: str, obs, clients: int, requests: int, depth_unit: str = "mm") -> dict:
    """``clients`` connections, each sending ``WARMUP`` + ``requests`` requests back to back (the timed ones
    start together); every timed request's timing, plus the requests per second over the timed part."""
    from act3d.real_robot.client import PolicyClient

    connections = [PolicyClient(url, depth_unit=depth_unit, timeout=600) for _ in range(clients)]
    barrier = threading.Barrier(clients + 1)
    timings: list[dict] = []
    errors: list[BaseException] = []

    def work(client):
        try:
            for _ in range(WARMUP):
                client.predict(obs)
            barrier.wait()
            for _ in range(requests):
                kp = client.predict(obs)
                timings.append({**kp.info["timing"], "batch_size": kp.info["batch_size"]})
        except BaseException as err:  # reported after the join
            errors.append(err)
            barrier.abort()

    threads = [threading.Thread(target=work, args=(c,)) for c in connections]
    for t in threads:
        t.start()
    barrier.wait()
    start = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - start
    for c in connections:
        c.close()
    if errors:
        raise errors[0]
    return {**summarise(timings), "requests_per_s": round(len(timings) / wall, 2)}


def start_server(args, max_batch: int, window_ms: float, source: str | None = None) -> tuple[subprocess.Popen, str]:
    """This script in ``--serve`` mode, in its own process (from ``source``/src when given: an older checkout,
    served without the batching options it may not have); returns it and its URL once it listens."""
    cmd = [sys.executable, __file__, "--serve", args.config, "--threads", str(args.threads), "--device",
           args.device, "--max-batch", str(max_batch), "--batch-window-ms", str(window_ms)]
    env = dict(os.environ)
    if source is not None:
        cmd.append("--no-batching-options")
        env["PYTHONPATH"] = str(Path(source).resolve() / "src")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    deadline = time.monotonic() + 300
    for line in proc.stdout:
        match = re.search(r"listening on (ws://\S+)", line)
        if match:
            return proc, match.group(1)
        if time.monotonic() > deadline:
            break
    proc.kill()
    raise RuntimeError("server did not start")


def serve(config: str, threads: int, device: str, max_batch: int, window_ms: float, batching_options: bool) -> None:
    """``--serve``: what ``act3d serve`` does for an untrained ``config`` model, with the batching options
    (workspace check on, port 0). Only this process's ``act3d`` is used (it may be an older checkout's)."""
    import logging

    import torch

    from act3d.model import Act3D
    from act3d.policy import Act3DPolicy
    from act3d.real_robot.serve import PolicyServer, model_workspace
    from act3d.train.config import load_train_config

    logging.basicConfig(level=logging.WARNING)
    if threads:
        torch.set_num_threads(threads)
    train = load_train_config(config)
    model_cfg = train.model
    model_cfg.backbone_pretrained = False
    model_cfg.extra = {"cameras": list(train.data.cameras), "image_size": list(train.data.image_size)}
    policy = Act3DPolicy(Act3D(model_cfg).eval().to(device), device=device)
    batching = {"max_batch": max_batch, "batch_window_s": window_ms / 1000} if batching_options else {}
    server = PolicyServer(policy, port=0, workspace=model_workspace(policy), **batching).start()
    print(f"listening on {server.url}", flush=True)
    try:
        server.serve_forever()
    finally:
        server.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="*", default=list(SIZES),
                        help="camera resolutions WxH for the one-client sweep (none: skip it)")
    parser.add_argument("--depth-units", nargs="+", default=["mm", "m"], choices=["mm", "m"])
    parser.add_argument("--clients", nargs="*", type=int, default=[1, 4, 20],
                        help="concurrent client counts, each before and after batching (none: skip)")
    parser.add_argument("--client-size", default="128x128", help="camera resolution for the concurrency runs")
    parser.add_argument("--requests", type=int, default=10,
                        help=f"timed requests per client and row (after {WARMUP} warm-up)")
    parser.add_argument("--config", default="cpu-quickstart", help="training config whose model is served")
    parser.add_argument("--threads", type=int, default=0, help="server torch threads (0 = torch's default)")
    parser.add_argument("--device", default="cpu", help="server torch device, e.g. cpu or cuda")
    parser.add_argument("--max-batch", type=int, help="'after' server's max_batch (default: the server's)")
    parser.add_argument("--batch-window-ms", type=float, help="'after' server's batch window (default: the server's)")
    parser.add_argument("--before-source", metavar="DIR",
                        help="the 'before' server from this checkout of the project (its src/), not max_batch=1")
    parser.add_argument("--serve", metavar="CONFIG", help=argparse.SUPPRESS)  # a server process of this run
    parser.add_argument("--no-batching-options", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        return serve(args.serve, args.threads, args.device, args.max_batch, args.batch_window_ms,
                     not args.no_batching_options)
    if args.before_source and not (Path(args.before_source) / "src" / "act3d").is_dir():
        parser.error(f"--before-source {args.before_source}: no src/act3d there")
    from act3d.real_robot.serve import DEFAULT_BATCH_WINDOW_S, DEFAULT_MAX_BATCH

    args.max_batch = DEFAULT_MAX_BATCH if args.max_batch is None else args.max_batch
    args.batch_window_ms = 1000 * DEFAULT_BATCH_WINDOW_S if args.batch_window_ms is None else args.batch_window_ms

    from act3d.real_robot import wire

    sizes, concurrency = [], []
    servers = {"before": start_server(args, 1, 0.0, args.before_source),
               "after": start_server(args, args.max_batch, args.batch_window_ms)}
    urls = {name: url for name, (_, url) in servers.items()}
    try:
        for size in args.sizes:
            obs = synthetic_observation(size)
            for unit in args.depth_units:
                request_bytes = len(wire.pack(wire.encode_observation(obs, unit)))
                row = {"size": size, "cameras": len(obs.cameras), "depth_unit": unit,
                       "request_mb": round(request_bytes / 2**20, 2),
                       **measure(urls["after"], obs, 1, args.requests, unit)}
                sizes.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
        obs = synthetic_observation(args.client_size)
        for n in args.clients:
            row = {"clients": n, "size": args.client_size}
            for name in ("before", "after"):
                row[name] = measure(urls[name], obs, n, args.requests)
            row["p50_ratio"] = round(row["before"]["p50_ms"] / row["after"]["p50_ms"], 2)
            row["p95_ratio"] = round(row["before"]["p95_ms"] / row["after"]["p95_ms"], 2)
            row["throughput_ratio"] = round(row["after"]["requests_per_s"] / row["before"]["requests_per_s"], 2)
            concurrency.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    finally:
        for proc, _ in servers.values():
            proc.terminate()
            proc.wait(timeout=60)
    print(json.dumps({"config": args.config, "device": args.device, "threads": args.threads,
                      "cpu_count": os.cpu_count(),
                      "load_average_1min": round(os.getloadavg()[0], 2),
                      "before": ({"source": args.before_source} if args.before_source else {"max_batch": 1}),
                      "after": {"max_batch": args.max_batch, "batch_window_ms": args.batch_window_ms},
                      "requests_per_client": args.requests, "sizes": sizes, "concurrency": concurrency}, indent=2))


if __name__ == "__main__":
    main()
