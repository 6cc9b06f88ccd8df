"""The checkpoints shipped in ``pretrained/`` still load with today's code and still solve their tasks
(each README reports its measured success)."""

from pathlib import Path

import pytest

from act3d.model import Act3DConfig
from act3d.sim.suites import SUITES
from act3d.train.checkpoint import resolve_pretrained_model
from act3d.train.config import load_train_config

PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained"
QUICKSTART_TASKS = ["reach_target", "push_button", "pick_and_lift"]
# name -> the named config whose inference settings (ghost points, refinement passes) it ships with
INFERENCE_CONFIG = {"cpu-quickstart": "cpu-quickstart", "cpu-benchmark": "cpu-benchmark",
                    "cpu-peract18": "cpu-quickstart"}
# name -> (tasks it was trained on, tasks checked in simulation, episodes per task, successes required)
SHIPPED = {
    "cpu-quickstart": (QUICKSTART_TASKS, QUICKSTART_TASKS, 4, 10),  # of 12; measured 96% over 225 episodes
    "cpu-benchmark": (list(SUITES["act3d8"]), ["reach_target", "push_button"], 3, 4),  # of 6 (measured: its README)
    # checked to load only: with a third checkpoint evaluated in the test process, the Ray tests later in the
    # suite failed to fork Ray's daemons ("Cannot allocate memory", one clean-clone CI run)
    "cpu-peract18": (list(SUITES["peract18"]), [], 0, 0),
}
SIMULATED = sorted(name for name, (_, tasks, _, _) in SHIPPED.items() if tasks)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_checkpoint_matches_its_training_and_inference_configs(name):
    saved = Act3DConfig.load(resolve_pretrained_model(PRETRAINED / name) / "config.json")
    quickstart = load_train_config("cpu-quickstart").model
    for field in ("backbone", "language", "embedding_dim", "token_colour"):
        assert getattr(saved, field) == getattr(quickstart, field), field
    inference = load_train_config(INFERENCE_CONFIG[name]).model
    for field in ("num_ghost_points_eval", "refine_passes", "rotation_bins"):
        assert getattr(saved, field) == getattr(inference, field), field
    assert saved.extra["cameras"] == ["front", "left_shoulder", "right_shoulder", "wrist"]
    assert set(saved.extra["workspace_bounds"]["tasks"]) == set(SHIPPED[name][0])


@pytest.mark.slow
@pytest.mark.parametrize("name", SIMULATED)
def test_shipped_checkpoint_solves_its_tasks_in_simulation(name):
    pytest.importorskip("mujoco")
    from act3d.sim.env import EnvConfig
    from act3d.sim.runner.evaluate import evaluate
    from act3d.sim.world.render_quality import checkpoint_render_quality
    from act3d.workflows.evaluation import CheckpointPolicy

    _, tasks, episodes, required = SHIPPED[name]
    path = resolve_pretrained_model(PRETRAINED / name)
    quality = checkpoint_render_quality(Act3DConfig.load(path / "config.json").extra)  # as `act3d eval` renders
    result = evaluate(CheckpointPolicy(str(path)), tasks, episodes=episodes, workers=1,
                      config=EnvConfig(render_quality=quality))
    successes = sum(r["success"] for r in result["episodes"])
    assert successes >= required, result["tasks"]
