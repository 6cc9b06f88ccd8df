"""``act3d sim demos`` loses no work: a run stopped by Ctrl-C, SIGTERM or an error leaves a valid file with every
demo finished in job order, ``--resume`` records only the missing episodes and the file then holds the demos of
an uninterrupted run, bit for bit; a file of another task list, seed, episode count or expert version is refused,
naming the difference; a worker process killed with SIGKILL mid-run costs nothing but time."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("h5py")

from fixtures_processes import pool_workers  # noqa: E402

import act3d.sim.runner.expert_demos as expert_demos  # noqa: E402
from act3d.cli import main  # noqa: E402
from act3d.data.file_check import validate_file  # noqa: E402
from act3d.data.store import DemoReader  # noqa: E402
from act3d.sim.env import EnvConfig  # noqa: E402
from act3d.sim.runner.expert_demos import RECORDING_ATTR, record_demos  # noqa: E402

EPISODES, SEED, SIZE = 4, 7, 32
ARGS = ["sim", "demos", "--tasks", "reach_target", "--episodes", str(EPISODES), "--seed", str(SEED),
        "--image-size", str(SIZE)]


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """An uninterrupted run's file and statistics."""
    path = tmp_path_factory.mktemp("whole") / "whole.hdf5"
    stats = record_demos(["reach_target"], EPISODES, str(path), seed=SEED, config=EnvConfig(image_size=SIZE))
    return path, stats


def assert_same_demos(a: Path, b: Path) -> None:
    """Every demo of ``a`` equals ``b``'s, in order: attributes, metadata and every array (images included)."""
    with DemoReader(a) as ra, DemoReader(b) as rb:
        assert ra.names == rb.names
        for i in range(len(ra)):
            da, db = ra.demo(i), rb.demo(i)
            assert (da.task, da.variation, da.instructions, da.metadata) == (db.task, db.variation, db.instructions,
                                                                             db.metadata)
            for name in ("ee_position", "ee_quat", "gripper_open", "joint_positions", "joint_velocities",
                         "ignore_collisions", "frame_indices", "keypose_indices"):
                x, y = getattr(da, name), getattr(db, name)
                assert x.dtype == y.dtype and np.array_equal(x, y), name
            assert list(da.cameras) == list(db.cameras)
            for cam in da.cameras:
                for field in ("rgb", "depth", "intrinsics", "extrinsics"):
                    x, y = getattr(da.cameras[cam], field), getattr(db.cameras[cam], field)
                    assert x.dtype == y.dtype and np.array_equal(x, y), (cam, field)


def recording(path: Path) -> dict:
    with DemoReader(path) as reader:
        return reader.info(RECORDING_ATTR)


def test_an_interrupted_recording_resumes_with_only_the_missing_episodes(whole, tmp_path, monkeypatch, capsys):
    path, stats = whole
    cut = tmp_path / "cut.hdf5"
    run_jobs, record_job, ran = expert_demos.run_jobs, expert_demos._record_job, []

    def two_then_ctrl_c(jobs, *args, **kwargs):
        for n, result in enumerate(run_jobs(jobs, *args, **kwargs)):
            if n == 2:
                raise KeyboardInterrupt
            yield result

    monkeypatch.setattr(expert_demos, "run_jobs", two_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        record_demos(["reach_target"], EPISODES, str(cut), seed=SEED, config=EnvConfig(image_size=SIZE))
    assert "keeps this run's 2 finished demos (2 of 4 episodes done)" in capsys.readouterr().err
    assert validate_file(cut) == [] and recording(cut)["jobs_done"] == 2

    monkeypatch.setattr(expert_demos, "run_jobs", run_jobs)
    monkeypatch.setattr(expert_demos, "_record_job", lambda job, worker: ran.append(job) or record_job(job, worker))
    assert main([*ARGS, "--out", str(cut), "--resume"]) == 0
    assert [job[1] for job in ran] == [SEED + 2, SEED + 3]  # only the missing episodes
    assert "wrote 4 demos" in capsys.readouterr().out
    assert_same_demos(cut, path)
    assert recording(cut) == recording(path)  # the record of the whole run: all 4 done, the same statistics

    ran.clear()  # a finished run: nothing left to record
    assert record_demos(["reach_target"], EPISODES, str(cut), seed=SEED, config=EnvConfig(image_size=SIZE),
                        resume=True) == stats
    assert ran == []


def test_a_file_of_another_run_is_refused_naming_the_difference(whole, tmp_path, monkeypatch, capsys):
    path, _ = whole
    before = path.read_bytes()
    for change, message in ((["--seed", "8"], "seed 7 there, 8 here"),
                            (["--episodes", "5"], "episodes 4 there, 5 here"),
                            (["--tasks", "reach_target,push_button"],
                             "tasks ['reach_target'] there, ['reach_target', 'push_button'] here"),
                            (["--image-size", "48"], "image_size 32 there, 48 here")):
        args = [*ARGS, "--out", str(path), "--resume", *change]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.startswith("act3d sim: error: --resume: ") and message in err and err.count("\n") == 1, err
    from act3d.sim.tasks import get_task

    monkeypatch.setattr(get_task("reach_target"), "expert_version", 99)
    assert main([*ARGS, "--out", str(path), "--resume"]) == 2
    assert "expert_versions['reach_target'] 1 there, 99 here" in capsys.readouterr().err
    assert path.read_bytes() == before  # refused before anything was written

    other = tmp_path / "older.hdf5"  # a demo file without a recording run's record
    from act3d.data.store import DemoWriter

    with DemoReader(path) as reader, DemoWriter(other) as writer:
        writer.append(reader.demo(0))
    assert main([*ARGS, "--out", str(other), "--resume"]) == 2
    assert "holds no record of a recording run to continue" in capsys.readouterr().err


def _wait_for_size(path: Path, size: int, proc: subprocess.Popen, limit_s: float = 120) -> None:
    """Wait until ``path`` is at least ``size`` bytes (a demo is being or has been written)."""
    end = time.time() + limit_s
    while not (path.exists() and path.stat().st_size >= size):
        assert proc.poll() is None, proc.communicate()
        assert time.time() < end, "no progress"
        time.sleep(0.02)


DEMO_BYTES = 30_000  # the empty file with its record is ~8 KB; a 32 px reach_target demo adds ~65 KB


def test_sigterm_leaves_a_valid_file_that_resumes_to_the_whole_run(whole, tmp_path):
    path, _ = whole
    out = tmp_path / "term.hdf5"
    cmd = [sys.executable, "-m", "act3d.cli", *ARGS, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_size(out, DEMO_BYTES, proc)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted (SIGTERM)" in err and "--resume records the rest" in err
    assert validate_file(out) == []
    record = recording(out)
    with DemoReader(out) as reader:
        assert len(reader) == record["stats"]["reach_target"]["succeeded"] == record["jobs_done"] < EPISODES
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert_same_demos(out, path)


@pytest.mark.slow
def test_a_worker_killed_mid_recording_costs_nothing_but_time(whole, tmp_path):
    path, _ = whole
    out = tmp_path / "killed.hdf5"
    cmd = [sys.executable, "-m", "act3d.cli", *ARGS, "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_size(out, DEMO_BYTES, proc)
        victims = pool_workers(proc.pid)
        assert len(victims) == 2, victims
        os.kill(victims[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=180)  # the test's time limit
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "died (signal SIGKILL)" in err, err
    assert_same_demos(out, path)
    assert recording(out) == recording(path)
