"""``act3d eval --resume``: an evaluation interrupted by an error keeps its finished episodes in
OUT/episodes.jsonl, and resuming runs only the rest and gives the records of an uninterrupted evaluation;
a resumed evaluation can grow by a run; a changed setting is refused naming it, and nothing is overwritten; a worker
process killed mid-evaluation costs nothing but time."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("mujoco")

from fixtures_models import tiny_model  # noqa: E402
from fixtures_processes import pool_workers  # noqa: E402

import act3d.sim.runner.evaluate as sim_evaluate  # noqa: E402
from act3d.cli import main  # noqa: E402

ARGS = ["--tasks", "reach_target", "--episodes", "3", "--max-keyposes", "1"]


def without_times(records):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in records]


def episodes(out):
    return [r["episodes"] for r in json.loads((out / "results.json").read_text())["results"]]


@pytest.mark.slow
def test_an_interrupted_evaluation_resumes_with_the_same_records(tmp_path, monkeypatch, capsys):
    checkpoint = tmp_path / "ckpt"
    tiny_model(["front", "wrist"], 32).save_pretrained(checkpoint)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main(["eval", str(checkpoint), *ARGS, "--out", str(whole)]) == 0

    run_episode, calls = sim_evaluate._episode, []

    def failing_third(job, worker):
        calls.append(job)
        if len(calls) == 3:
            raise RuntimeError("simulated crash")
        return run_episode(job, worker)

    monkeypatch.setattr(sim_evaluate, "_episode", failing_third)
    with pytest.raises(RuntimeError, match="simulated crash"):
        main(["eval", str(checkpoint), *ARGS, "--out", str(cut)])
    monkeypatch.setattr(sim_evaluate, "_episode", run_episode)
    assert len((cut / "episodes.jsonl").read_text().splitlines()) == 1 + 2 and not (cut / "results.json").exists()

    capsys.readouterr()
    assert main(["eval", str(checkpoint), *ARGS, "--out", str(cut), "--resume"]) == 0
    assert "2 saved episode(s) of this run" in capsys.readouterr().out
    report = json.loads((cut / "results.json").read_text())
    assert report["reused_episodes"] == 2 and len(calls) == 3
    assert [without_times(r) for r in episodes(cut)] == [without_times(r) for r in episodes(whole)]
    assert "2 episodes reused from `episodes.jsonl`" in (cut / "report.md").read_text()

    # one more run: the first run's 3 episodes are reused, the second run's 3 are new
    assert main(["eval", str(checkpoint), *ARGS, "--runs", "2", "--out", str(cut), "--resume"]) == 0
    report = json.loads((cut / "results.json").read_text())
    assert report["reused_episodes"] == 3 and len(report["results"]) == 2
    assert len((cut / "episodes.jsonl").read_text().splitlines()) == 1 + 6

    log, results = (cut / "episodes.jsonl").read_bytes(), (cut / "results.json").read_bytes()
    capsys.readouterr()
    assert main(["eval", str(checkpoint), *ARGS, "--out", str(cut), "--resume", "--goal-backoff", "0.01"]) != 0
    assert "goal_backoff 0.0 there, 0.01 here" in capsys.readouterr().err
    assert (cut / "episodes.jsonl").read_bytes() == log and (cut / "results.json").read_bytes() == results
    assert report["refine_passes"] == 0 and "Refinement passes: 0" in (cut / "report.md").read_text()
    for flag, value, message in (("--refine-passes", "1", "refine_passes 0 there, 1 here"),
                                 ("--refine-passes", "-1", "refine_passes=-1: must be >= 0"),
                                 ("--ghost-points", "0", "--ghost-points=0: must be >= 3")):
        assert main(["eval", str(checkpoint), *ARGS, "--out", str(cut), "--resume", flag, value]) != 0
        assert message in capsys.readouterr().err
        assert (cut / "episodes.jsonl").read_bytes() == log and (cut / "results.json").read_bytes() == results


@pytest.mark.slow
def test_a_worker_killed_mid_evaluation_costs_nothing_but_time(tmp_path):
    """kill -9 of a worker process while `act3d eval --workers 2` runs: the command still ends with every episode,
    and each is the episode of an evaluation without the kill."""
    import torch

    checkpoint = tmp_path / "ckpt"
    tiny_model(["front", "wrist"], 32).save_pretrained(checkpoint)
    args = ["eval", str(checkpoint), "--tasks", "reach_target", "--episodes", "3", "--max-keyposes", "2"]
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    proc = subprocess.Popen([sys.executable, "-m", "act3d.cli", *args, "--workers", "2", "--out", str(killed)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log, end = killed / "episodes.jsonl", time.time() + 180
        while not (log.exists() and len(log.read_text().splitlines()) >= 2):  # the header and one episode
            assert proc.poll() is None and time.time() < end, proc.communicate()
            time.sleep(0.02)
        victims = pool_workers(proc.pid)
        assert len(victims) == 2, victims
        os.kill(victims[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=240)  # the test's time limit
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "died (signal SIGKILL)" in err, err

    # the same evaluation without the kill, here, with the torch threads a pool worker gets (cores // 2)
    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // 2))
    try:
        assert main([*args, "--out", str(whole)]) == 0
    finally:
        torch.set_num_threads(threads)
    assert [without_times(r) for r in episodes(killed)] == [without_times(r) for r in episodes(whole)]
    saved = [json.loads(line)["record"] for line in log.read_text().splitlines()[1:]]
    assert without_times(saved) == without_times(episodes(whole)[0])  # each saved once, in episode order
