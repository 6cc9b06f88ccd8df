"""``act3d benchmark``: bad input is refused by name before any work; demo files are reused only when
they hold what was asked for; a tiny end-to-end run writes its report and a rerun reuses its demos."""

import json

import pytest
from fixtures_data import make_demo

from act3d.cli import main
from act3d.data.store import DemoWriter
from act3d.workflows.demos_train_eval import DEMO_FILE, DEMO_RECORD, prepare_demos

TINY = ["data.image_size=[64,64]", "data.val_fraction=0.0", "data.feature_cache=false", "model.backbone=none",
        "model.language=none", "model.embedding_dim=24", "model.num_heads=2", "model.num_ghost_points_train=90",
        "model.num_ghost_points_eval=300", "optim.batch_size=2", "optim.steps=2", "checkpoint.every=2",
        "log.every=1", "log.val_every=1000"]


def run(tmp_path, *args):
    return main(["benchmark", "--out", str(tmp_path / "bench"), "--workers", "1", *args])


@pytest.mark.parametrize("args, named", [
    (["--tasks", "reach_targt"], "--tasks"),
    (["--tasks", ","], "--tasks"),
    (["--demos", "0"], "--demos"),
    (["--episodes", "0"], "--episodes"),
    (["--runs", "0"], "--runs"),
    (["--max-keyposes", "0"], "--max-keyposes"),
    (["--config", "no-such-config"], "no-such-config"),
    (["--set", "optim.nope=1"], "optim.nope"),
    (["--set", "data.image_size=[64,96]"], "data.image_size"),
    (["--goal-backoff", "-0.01"], "goal_backoff"),
    (["--camera-swing", "-5"], "camera_swing"),
    (["--camera-swing", "30", "--camera-lift", "2"], "camera_lift"),
])
def test_bad_arguments_are_named_before_any_work(tmp_path, capsys, args, named):
    assert run(tmp_path, "--tasks", "reach_target", *args) == 2
    assert named in capsys.readouterr().err
    assert not (tmp_path / "bench").exists()


def write_demo_file(folder, n=2, record=None):
    folder.mkdir(parents=True, exist_ok=True)
    with DemoWriter(folder / DEMO_FILE) as w:
        for i in range(n):
            w.append(make_demo(task="reach_target", seed=i))
    if record is not None:
        (folder / DEMO_RECORD).write_text(json.dumps(record))


def test_demo_files_that_do_not_match_are_refused(tmp_path):
    asked = {"tasks": ["reach_target"], "demos": 2, "seed": 0, "image_size": 64,
             "expert_versions": {"reach_target": 1}, "counts": {"reach_target": 2}}
    write_demo_file(tmp_path / "a")
    with pytest.raises(ValueError, match="--out: .* not recorded by a finished"):
        prepare_demos(tmp_path / "a", ["reach_target"], 2, 64, 1)
    write_demo_file(tmp_path / "b", record={**asked, "demos": 3})
    with pytest.raises(ValueError, match=r"demos 3 \(asked 2\)"):
        prepare_demos(tmp_path / "b", ["reach_target"], 2, 64, 1)
    write_demo_file(tmp_path / "c", record=asked)
    with pytest.raises(ValueError, match=r"image_size 64 \(asked 128\)"):
        prepare_demos(tmp_path / "c", ["reach_target"], 2, 128, 1)
    write_demo_file(tmp_path / "d", n=1, record=asked)
    with pytest.raises(ValueError, match="holds {'reach_target': 1}"):
        prepare_demos(tmp_path / "d", ["reach_target"], 2, 64, 1)
    write_demo_file(tmp_path / "e", record=asked)
    got = prepare_demos(tmp_path / "e", ["reach_target"], 2, 64, 1)
    assert got["reused"] and got["counts"] == {"reach_target": 2}
    # a record from before the render presets holds 'full' images: not reused for 'fast'
    with pytest.raises(ValueError, match=r"render_quality full \(asked fast\)"):
        prepare_demos(tmp_path / "e", ["reach_target"], 2, 64, 1, render_quality="fast")
    assert prepare_demos(tmp_path / "e", ["reach_target"], 2, 64, 1, render_quality="full")["reused"]
    # demos of an older expert are not reused, and nothing saved is touched
    write_demo_file(tmp_path / "f", record={**asked, "expert_versions": {"reach_target": 0}})
    before = (tmp_path / "f" / DEMO_FILE).read_bytes()
    with pytest.raises(ValueError, match=r"expert_versions \{'reach_target': 0\} \(asked \{'reach_target': 1\}\)"):
        prepare_demos(tmp_path / "f", ["reach_target"], 2, 64, 1)
    assert (tmp_path / "f" / DEMO_FILE).read_bytes() == before


@pytest.mark.slow
def test_tiny_benchmark_end_to_end_then_rerun_reuses_demos(tmp_path, capsys, monkeypatch):
    pytest.importorskip("mujoco")
    args = ["--tasks", "reach_target", "--demos", "2", "--episodes", "1", "--runs", "1", "--max-keyposes", "2",
            "--set", *TINY]
    assert run(tmp_path, *args) == 0
    out = tmp_path / "bench"
    first = capsys.readouterr().out
    assert "recorded: {'reach_target': 2}" in first and "[4/4] done" in first
    report = (out / "report.md").read_text()
    assert "| reach_target |" in report and "## Failure categories" in report and "`wrong_object`" in report
    assert "goal backoff off" in report and "Goal backoff: off" in (out / "eval" / "report.md").read_text()
    saved = json.loads((out / "benchmark.json").read_text())
    assert saved["train_step"] == 2 and saved["settings"]["demos"] == 2 and not saved["demos"]["reused"]
    assert set(saved["seconds"]) == {"demos", "train", "eval", "total"}
    assert json.loads((out / DEMO_RECORD).read_text())["counts"] == {"reach_target": 2}

    def no_recording(*a, **k):
        raise AssertionError("demos recorded again")

    monkeypatch.setattr("act3d.sim.runner.expert_demos.record_demos", no_recording)
    # the rerun also evaluates the same episode with the cameras moved, and reports both
    assert run(tmp_path, *args, "--camera-swing", "30", "--camera-lift", "0.05") == 0
    second = capsys.readouterr().out
    assert "reused: {'reach_target': 2}" in second and "(resuming)" in second
    saved = json.loads((out / "benchmark.json").read_text())
    assert saved["demos"]["reused"] and saved["summary_cameras_moved"]["tasks"]["reach_target"]
    assert "eval_moved" in saved["seconds"] and saved["settings"]["camera_swing"] == 30.0
    assert "## Success with the cameras moved (+/-30 degrees, raised 0.05 m" in (out / "report.md").read_text()
    moved_report = (out / "eval_moved" / "report.md").read_text()
    assert "swung +/-30 degrees about the workspace centre, raised 0.05 m" in moved_report
    # the finished evaluation's episode is reused from eval/episodes.jsonl, not run again
    assert json.loads((out / "eval" / "results.json").read_text())["reused_episodes"] == 1


def test_an_interrupted_benchmark_recording_is_resumed(tmp_path, monkeypatch):
    pytest.importorskip("mujoco")
    import act3d.sim.runner.expert_demos as expert_demos

    run_jobs, record_job, ran = expert_demos.run_jobs, expert_demos._record_job, []

    def one_then_ctrl_c(jobs, *args, **kwargs):
        for n, result in enumerate(run_jobs(jobs, *args, **kwargs)):
            if n == 1:
                raise KeyboardInterrupt
            yield result

    monkeypatch.setattr(expert_demos, "run_jobs", one_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        prepare_demos(tmp_path, ["reach_target"], 2, 32, 1)
    monkeypatch.setattr(expert_demos, "run_jobs", run_jobs)
    monkeypatch.setattr(expert_demos, "_record_job", lambda job, worker: ran.append(job) or record_job(job, worker))
    got = prepare_demos(tmp_path, ["reach_target"], 2, 32, 1)
    assert [job[1] for job in ran] == [1] and got["counts"] == {"reach_target": 2} and not got["reused"]
    assert got["record"]["reach_target"]["attempted"] == 2
