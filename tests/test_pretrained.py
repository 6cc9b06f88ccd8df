"""The checkpoint shipped in ``pretrained/cpu-quickstart`` still loads with today's code and still
solves its tasks (its README reports 96% over 25 x 3 episodes)."""

from pathlib import Path

import pytest

from act3d.checkpoint import resolve_pretrained_model
from act3d.config import load_train_config
from act3d.model import Act3DConfig

SHIPPED = Path(__file__).resolve().parents[1] / "pretrained" / "cpu-quickstart"
TASKS = ["reach_target", "push_button", "pick_and_lift"]


def test_shipped_checkpoint_matches_the_quickstart_config():
    saved = Act3DConfig.load(resolve_pretrained_model(SHIPPED) / "config.json")
    quickstart = load_train_config("cpu-quickstart").model
    for field in ("backbone", "language", "embedding_dim", "token_colour", "num_ghost_points_eval"):
        assert getattr(saved, field) == getattr(quickstart, field), field
    assert saved.extra["cameras"] == ["front", "left_shoulder", "right_shoulder", "wrist"]
    assert set(saved.extra["workspace_bounds"]["tasks"]) == set(TASKS)


@pytest.mark.slow
def test_shipped_checkpoint_solves_its_tasks_in_simulation():
    pytest.importorskip("mujoco")
    from act3d.evaluation import CheckpointPolicy
    from act3d.sim.evaluate import evaluate

    result = evaluate(CheckpointPolicy(str(resolve_pretrained_model(SHIPPED))), TASKS, episodes=4, workers=1)
    successes = sum(r["success"] for r in result["episodes"])
    assert successes >= 10, result["tasks"]  # of 12; measured 96% over 225 episodes
