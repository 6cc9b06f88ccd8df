"""Episodes as Ray tasks (``--ray``, act3d.sim.runner.workers): results in job order and identical to the local
pool under the same seeds (recorded demo arrays, evaluation records), the shared settings loaded once per
worker process, an episode whose worker process died run again (each result once), and one-line errors
for a wrong address, a missing ``ray`` install and ``act3d eval --device cuda`` without CUDA.

One local Ray cluster (2 CPUs) serves the whole module, and this process connects to it, so ``--ray auto`` uses it.
The cluster is started by ``ray start --head --block`` in a process of its own: Ray forks its daemons (with a
``preexec_fn``, so a real fork) from the process that starts them, and a fork of a test process that has grown
large late in the suite can fail for memory (``OSError: [Errno 12] Cannot allocate memory``); that process is
launched by ``subprocess`` without a ``preexec_fn`` (vfork: nothing of this process is copied), so these tests
run the same however large this process is. Connecting forks nothing."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")  # installed by `make test` (the `ray` extra); the tests below run there

from act3d.cli import main  # noqa: E402
from act3d.sim.env import EnvConfig  # noqa: E402
from act3d.sim.runner.workers import run_jobs  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children(pid: int) -> set[int]:
    """Process ids whose parent is ``pid``."""
    found = set()
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                found.add(int(entry.name))
        except (OSError, IndexError, ValueError):
            continue
    return found


@pytest.fixture(scope="module")
def cluster():
    """A 2-CPU Ray cluster in processes of its own (module docstring), this process connected to it."""
    import logging

    port, before = _free_port(), _children(os.getpid())
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must stay under 108 bytes
    log = open(Path(temp) / "ray-start.log", "w+")  # noqa: SIM115 (closed below)
    head = subprocess.Popen(
        [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
         "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp}"],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True)  # its own process group
    try:
        end = time.monotonic() + 120
        while True:
            try:
                ray.init(address=f"127.0.0.1:{port}", logging_level=logging.WARNING)
                break
            except ConnectionError:
                if head.poll() is not None or time.monotonic() > end:
                    log.seek(0)
                    raise RuntimeError(f"ray start --head did not start a cluster:\n{log.read()}") from None
                time.sleep(0.5)
        # nothing was forked from this process but the head (vfork): what these tests need does not depend on its size
        assert _children(os.getpid()) - before <= {head.pid}
        # this module's job functions are not importable by the workers: send them by value
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
        yield
    finally:
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
        ray.shutdown()
        # the head and the daemons it started (its process group; its worker processes end with the raylet); a
        # graceful stop takes ~35 s on 2 busy cores, and nothing of this cluster outlives the module
        for sig, wait_s in ((signal.SIGTERM, 5), (signal.SIGKILL, 30)):
            try:
                os.killpg(head.pid, sig)
            except ProcessLookupError:
                break
            try:
                head.wait(wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
        log.close()
        shutil.rmtree(temp, ignore_errors=True)


def _remember(job: int, worker):
    """The worker's process id and every job this process's copy of the settings' list has seen."""
    seen = worker.settings["seen"]
    seen.append(job)
    return os.getpid(), list(seen), worker.settings["factor"] * job


def test_results_come_in_job_order_and_settings_load_once_per_worker_process(cluster, capsys):
    results = list(run_jobs(list(range(8)), _remember, EnvConfig(), ray_address="auto",
                            settings={"seen": [], "factor": 3}))
    assert [r[2] for r in results] == [3 * i for i in range(8)]
    by_process: dict[int, list[list[int]]] = {}
    for _, seen, _ in results:
        assert seen[-1] in range(8)
    for pid, seen, _ in results:
        by_process.setdefault(pid, []).append(seen)
    # one process's tasks share one copy of the settings: each sees what its earlier tasks appended
    for lists in by_process.values():
        for earlier, later in zip(lists, lists[1:], strict=False):
            assert later[: len(earlier)] == earlier
    assert any(len(lists) > 1 for lists in by_process.values()), by_process
    assert "8/8" in capsys.readouterr().err  # the progress bar


def _die_once(job: tuple[int, str], worker):
    """Kill this worker process the first time job 1 or 3 is seen; otherwise note the run and return."""
    i, folder = job
    if i in (1, 3) and not (Path(folder) / f"died_{i}").exists():
        (Path(folder) / f"died_{i}").touch()
        os._exit(1)
    (Path(folder) / f"done_{i}_{os.getpid()}").touch()
    return 10 * i


def test_an_episode_whose_worker_died_is_run_again_and_counted_once(cluster, tmp_path, capsys):
    jobs = [(i, str(tmp_path)) for i in range(5)]
    assert list(run_jobs(jobs, _die_once, EnvConfig(), ray_address="auto")) == [0, 10, 20, 30, 40]
    assert sorted(p.name for p in tmp_path.glob("died_*")) == ["died_1", "died_3"]
    assert sorted(p.name.split("_")[1] for p in tmp_path.glob("done_*")) == ["0", "1", "2", "3", "4"]
    assert "5/5" in capsys.readouterr().err


def _refuse(job: int, worker):
    from act3d.errors import ConfigError

    raise ConfigError(f"job {job}: refused")


def test_an_error_in_a_job_comes_back_as_itself(cluster):
    from act3d.errors import ConfigError

    with pytest.raises(ConfigError, match="^job 0: refused$"):
        list(run_jobs([0, 1], _refuse, EnvConfig(), ray_address="auto"))


@pytest.mark.slow
def test_recorded_demos_are_identical_to_the_local_pool(cluster, tmp_path):
    from act3d.data.store import DemoReader

    common = ["sim", "demos", "--tasks", "reach_target", "--episodes", "2", "--seed", "5", "--image-size", "32"]
    assert main([*common, "--workers", "2", "--out", str(tmp_path / "pool.hdf5")]) == 0
    assert main([*common, "--ray", "auto", "--out", str(tmp_path / "ray.hdf5")]) == 0
    with DemoReader(tmp_path / "pool.hdf5") as a, DemoReader(tmp_path / "ray.hdf5") as b:
        assert len(a) == len(b) == 2
        for i in range(2):
            da, db = a.demo(i), b.demo(i)
            assert da.metadata == db.metadata and da.instructions == db.instructions
            for name in ("ee_position", "ee_quat", "gripper_open", "joint_positions", "joint_velocities",
                         "ignore_collisions", "frame_indices", "keypose_indices"):
                assert np.array_equal(getattr(da, name), getattr(db, name)), name
            assert set(da.cameras) == set(db.cameras)
            for cam in da.cameras:
                for field in ("rgb", "depth", "intrinsics", "extrinsics"):
                    assert np.array_equal(getattr(da.cameras[cam], field), getattr(db.cameras[cam], field))


@pytest.mark.slow
def test_evaluation_is_identical_to_the_local_pool(cluster, tmp_path, monkeypatch):
    from fixtures_models import tiny_model

    tiny_model(["front", "wrist"], 32).save_pretrained(tmp_path / "ckpt")
    # the pool's workers get cores // workers torch threads: one each, as a Ray task has
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    common = ["eval", str(tmp_path / "ckpt"), "--tasks", "reach_target", "--episodes", "2", "--max-keyposes", "2"]
    assert main([*common, "--workers", "2", "--out", str(tmp_path / "pool")]) == 0
    assert main([*common, "--ray", "auto", "--out", str(tmp_path / "ray")]) == 0
    pool, on_ray = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("pool", "ray"))
    assert pool["ray"] is None and on_ray["ray"] == "auto" and on_ray["device"] == "cpu"
    untimed = [[{k: v for k, v in e.items() if k != "seconds"} for e in r["results"][0]["episodes"]]
               for r in (pool, on_ray)]
    assert len(untimed[0]) == 2 and untimed[0] == untimed[1]
    assert all(e["keyposes"] >= 1 for e in untimed[0])


def test_device_cuda_without_cuda_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(["eval", str(tmp_path / "no-such-checkpoint"), "--device", "cuda", "--out", str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("act3d eval: error: --device cuda: CUDA is not available") and err.count("\n") == 1
    assert not (tmp_path / "e").exists()
    assert main(["eval", str(tmp_path / "x"), "--device", "tpu", "--out", str(tmp_path / "e")]) == 2
    assert "--device: must be one of cpu, cuda, auto, got 'tpu'" in capsys.readouterr().err


def test_ray_not_installed_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as it does without the package
    args = ["sim", "demos", "--tasks", "reach_target", "--episodes", "1", "--ray", "auto",
            "--out", str(tmp_path / "d.hdf5")]
    assert main(args) == 2
    assert capsys.readouterr().err == ("act3d sim: error: needs ray, which is not installed: "
                                       "pip install 'act3d[ray]'\n")


SCRIPT = textwrap.dedent('''
    import sys
    from act3d.cli import main

    out = sys.argv[1]
    print(main(["sim", "demos", "--tasks", "reach_target", "--episodes", "1", "--ray", "127.0.0.1:1",
                "--out", out + "/d.hdf5"]))
    print(main(["benchmark", "--tasks", "reach_target", "--ray", "127.0.0.1:1", "--out", out + "/bench"]))
''')


def test_an_address_without_a_cluster_is_one_line_naming_ray(tmp_path):
    """Run apart from this module's Ray instance (a process that already has one uses it as it is)."""
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert done.stdout.split() == ["2", "2"], done.stderr
    errors = [line for line in done.stderr.splitlines() if "error:" in line]
    assert [e.split(":")[0] for e in errors] == ["act3d sim", "act3d benchmark"], done.stderr
    assert all("error: --ray 127.0.0.1:1: cannot connect to a Ray cluster" in e for e in errors), done.stderr
    assert not (tmp_path / "bench").exists()  # refused before any work
