"""Helpers for tests that run commands in processes: finding a command's pool workers, and a policy server
served from a thread."""

from __future__ import annotations

import threading
from pathlib import Path


def pool_workers(pid: int) -> list[int]:
    """Process ids of the multiprocessing (spawn) workers whose parent is ``pid`` (read from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


def running(srv):
    """Start ``srv`` (an ``act3d.real_robot.serve.PolicyServer``) and serve it from a daemon thread:
    -> (srv, thread)."""
    srv.start()
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    return srv, thread


def stop(srv, thread: threading.Thread) -> None:
    """Shut ``srv`` down and check its thread ended."""
    srv.shutdown()
    thread.join(timeout=10)
    assert not thread.is_alive()
