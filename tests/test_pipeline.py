"""End to end on a tiny scale: simulator demos -> train -> checkpoint -> resume -> evaluate."""

import json

import pytest

from act3d.train.config import load_train_config
from act3d.train.loop import train
from act3d.train.resume import extend_run
from act3d.workflows.evaluation import evaluate_checkpoint

TINY = ["data.image_size=[64,64]", "data.val_fraction=0.0", "data.feature_cache=false", "model.backbone=none",
        "model.embedding_dim=24", "model.num_heads=2", "model.num_ghost_points_eval=300", "optim.batch_size=2",
        "checkpoint.every=2", "log.every=1", "log.val_every=1000"]


@pytest.mark.slow
def test_demos_train_resume_evaluate(tmp_path):
    from act3d.sim.env import EnvConfig
    from act3d.sim.runner.expert_demos import record_demos

    demos = tmp_path / "demos.hdf5"
    stats = record_demos(["reach_target"], 2, str(demos), seed=0, config=EnvConfig(image_size=64))
    assert stats["reach_target"]["succeeded"] == 2

    base = [f"output_dir={tmp_path / 'run'}", f'data.paths=["{demos}"]', *TINY]
    first = train(load_train_config("cpu-quickstart", [*base, "optim.steps=2"]))
    assert first.step == 2
    resumed = train(extend_run(load_train_config("cpu-quickstart", [*base, "optim.steps=4"])), resume=True)
    assert resumed.step == 4

    report = evaluate_checkpoint(tmp_path / "run", ["reach_target"], tmp_path / "eval", episodes=1, max_keyposes=2)
    assert report["summary"]["tasks"]["reach_target"]["episodes_per_run"] == 1
    saved = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert saved["results"][0]["episodes"][0]["keyposes"] <= 2
    success_table, failures = (tmp_path / "eval" / "report.md").read_text().split("## Failure categories")
    assert success_table.count("reach_target") == 1 and "`out_of_keyposes`" in failures
    assert (tmp_path / "eval" / "success.png").stat().st_size > 0
