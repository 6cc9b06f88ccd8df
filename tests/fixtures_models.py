"""Tiny untrained models, checkpoints and a policy server in a subprocess, shared by the policy, server,
control-loop and visualisation tests (CPU, seconds)."""

from __future__ import annotations

import os
import re
import select
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from act3d.model import Act3D, Act3DConfig

CAMS = ["front", "left"]


def tiny_model(cameras: list[str], size: int, lower=(-0.3, -0.5, -0.2), upper=(0.9, 0.5, 0.6)) -> Act3D:
    """An untrained CPU-sized model (no image backbone, 300 ghost points) for ``cameras`` at size x size,
    workspace box ``lower`` .. ``upper`` (metres)."""
    cfg = Act3DConfig(backbone="none", language="minilm", embedding_dim=24, num_heads=2, num_ghost_points_eval=300,
                      workspace_lower=lower, workspace_upper=upper,
                      extra={"cameras": cameras, "image_size": [size, size]})
    return Act3D(cfg)


@contextmanager
def serve_subprocess(checkpoint: Path, token: str | None = None, timeout: float = 90.0):
    """``act3d serve CHECKPOINT --port 0`` in another process; yields (process, url) once it listens,
    kills it on the way out if still running."""
    env = {**os.environ, "ACT3D_TOKEN": token or ""}
    proc = subprocess.Popen([sys.executable, "-m", "act3d.cli", "serve", str(checkpoint), "--port", "0",
                             "--threads", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline, seen, url = time.monotonic() + timeout, "", None
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            if select.select([proc.stdout], [], [], 0.5)[0]:
                line = proc.stdout.readline()
                seen += line
                match = re.search(r"listening on (ws://127\.0\.0\.1:\d+)", line)
                url = match.group(1) if match else None
        if url is None:
            proc.kill()
            raise AssertionError(f"act3d serve did not start within {timeout} s: {seen}{proc.stderr.read()}")
        yield proc, url
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def tiny_checkpoint(directory):
    """A tiny untrained Act3D saved as ``directory`` (config.json + model.safetensors)."""
    return tiny_model(CAMS, 64, (0.0, -0.4, 0.0), (1.0, 0.5, 0.6)).save_pretrained(directory)
