"""Policy-server request latency (p50 / p95) per request size, printed as JSON.

The server is ``act3d serve`` in its own process on 127.0.0.1 (workspace checks on) with an untrained model of
the CPU config (``cpu-quickstart``: EfficientNet-Lite0 + MiniLM, 4 cameras at 128 x 128, 3000
inference ghost points; random weights, same speed). The client sends four synthetic RGB-D views of a
floor and a box at each camera resolution and measures the round trip; the server reports its decode
(unpack, validate, crop / resize, workspace check) and inference seconds.

    python benchmarks/bench_serve.py                          # every size, 20 requests each
    python benchmarks/bench_serve.py --sizes 128x128 1280x720 --requests 10
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIZES = ("128x128", "256x256", "640x576", "1280x720")  # model-native, paper, Azure Kinect NFOV depth, 720p colour
CAMERA_EYES = {"front": (1.3, 0.0, 0.9), "left_shoulder": (0.3, 0.8, 0.9), "right_shoulder": (0.3, -0.8, 0.9),
               "wrist": (0.2, 0.0, 0.7)}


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


def percentile_ms(seconds: list[float], q: float) -> float:
    """The ``q`` quantile (nearest rank) of ``seconds``, in milliseconds."""
    values = sorted(seconds)
    return round(1000 * values[min(len(values) - 1, int(q * len(values)))], 1)


def summarise(size: str, cameras: int, unit: str, request_bytes: int, timings: list[dict]) -> dict:
    """One row: request size, round-trip p50 / p95 / mean, the server's decode and inference p50 (ms)."""
    def ms(key, q):
        return percentile_ms([t[key] for t in timings], q)

    return {"size": size, "cameras": cameras, "depth_unit": unit, "request_mb": round(request_bytes / 2**20, 2),
            "requests": len(timings), "p50_ms": ms("round_trip_s", 0.5), "p95_ms": ms("round_trip_s", 0.95),
            "mean_ms": round(1000 * statistics.fmean(t["round_trip_s"] for t in timings), 1),
            "server_decode_p50_ms": ms("decode_s", 0.5), "inference_p50_ms": ms("inference_s", 0.5)}


def start_server(checkpoint: Path, threads: int) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "act3d.cli", "serve", str(checkpoint), "--port", "0"]
    if threads:
        cmd += ["--threads", str(threads)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    deadline = time.monotonic() + 180
    for line in proc.stdout:
        match = re.search(r"listening on (ws://\S+)", line)
        if match:
            return proc, match.group(1)
        if time.monotonic() > deadline:
            break
    proc.kill()
    raise RuntimeError("server did not start")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=list(SIZES), help="camera resolutions WxH")
    parser.add_argument("--depth-units", nargs="+", default=["mm", "m"], choices=["mm", "m"])
    parser.add_argument("--requests", type=int, default=20, help="timed requests per size (after 2 warm-up)")
    parser.add_argument("--threads", type=int, default=0, help="server torch threads (0 = torch's default)")
    args = parser.parse_args()

    from act3d import wire
    from act3d.model import Act3D
    from act3d.robot.client import PolicyClient
    from act3d.train.config import load_train_config
    from act3d.types import Observation

    train = load_train_config("cpu-quickstart")
    model_cfg = train.model
    model_cfg.backbone_pretrained = False
    model_cfg.extra = {"cameras": list(train.data.cameras), "image_size": list(train.data.image_size)}
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        Act3D(model_cfg).save_pretrained(Path(tmp) / "ckpt")
        proc, url = start_server(Path(tmp) / "ckpt", args.threads)
        try:
            for size in args.sizes:
                W, H = (int(s) for s in size.lower().split("x"))
                cams = {name: synthetic_view(eye, H, W) for name, eye in CAMERA_EYES.items()}
                obs = Observation(cams, "put the red block in the bowl", np.array([0.0, 0.0, 0.4]),
                                  np.array([1.0, 0.0, 0.0, 0.0]), 1.0)
                for unit in args.depth_units:
                    with PolicyClient(url, depth_unit=unit, timeout=120) as client:
                        request_bytes = len(wire.pack(wire.encode_observation(obs, unit)))
                        timings = []
                        for i in range(args.requests + 2):
                            t = client.predict(obs).info["timing"]
                            if i >= 2:
                                timings.append(t)
                    row = summarise(f"{W}x{H}", len(cams), unit, request_bytes, timings)
                    results.append(row)
                    print(json.dumps(row), file=sys.stderr, flush=True)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    print(json.dumps({"config": "cpu-quickstart", "cpu_count": os.cpu_count(),
                      "load_average_1min": round(os.getloadavg()[0], 2), "results": results}, indent=2))


if __name__ == "__main__":
    main()
