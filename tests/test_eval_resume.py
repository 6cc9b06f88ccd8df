"""``act3d eval --resume``: an evaluation interrupted by an error keeps its finished episodes in
OUT/episodes.jsonl, and resuming runs only the rest and gives the records of an uninterrupted evaluation;
a resumed evaluation can grow by a run; a changed setting is refused naming it, and nothing is overwritten."""

import json

import pytest

pytest.importorskip("mujoco")

from fixtures_models import tiny_model  # noqa: E402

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
