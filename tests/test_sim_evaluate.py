"""Evaluation: the expert evaluated as a policy succeeds; planner failures are told apart from
policy failures; the CLI lists tasks and runs an evaluation."""

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from act3d.cli import main  # noqa: E402
from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig  # noqa: E402
from act3d.sim.evaluate import evaluate  # noqa: E402
from act3d.sim.experts import expert_factory  # noqa: E402
from act3d.sim.tasks import TASKS  # noqa: E402
from act3d.types import Keypose  # noqa: E402


class Unreachable:
    """A policy that always asks for a pose far out of reach."""

    def predict(self, observation):
        assert observation.cameras["front"].rgb.shape == (32, 32, 3)
        return Keypose(np.array([2.0, 0.0, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]), True)


def test_expert_as_a_policy_succeeds():
    res = evaluate(expert_factory, ["reach_target", "push_button"], episodes=2, seed=0, cameras=False)
    for t in ("reach_target", "push_button"):
        r = res["tasks"][t]
        assert r["success_rate"] == 1.0 and r["planner_failures"] == 0 and r["policy_failures"] == 0
        assert set(r["variations"]) == {0, 1}
    assert all(e["seed"] >= EVAL_SEED_OFFSET for e in res["episodes"])
    assert res["mean_success_rate"] == 1.0


def test_planner_failures_are_counted_apart_and_episodes_go_on(tmp_path):
    res = evaluate(Unreachable(), ["reach_target"], episodes=1, max_keyposes=3,
                   config=EnvConfig(image_size=32), video_dir=str(tmp_path))
    r = res["tasks"]["reach_target"]
    assert r["success_rate"] == 0.0 and r["planner_failures"] == 1 and r["policy_failures"] == 0
    ep = res["episodes"][0]
    assert ep["keyposes"] == 3 and ep["failure_reasons"] == ["ik_failed"] * 3
    assert ep["video"].endswith(".gif") and (tmp_path / ep["video"].split("/")[-1]).exists()


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="unknown task"):
        evaluate(expert_factory, ["nope"], episodes=1)
    with pytest.raises(ValueError, match="episodes"):
        evaluate(expert_factory, ["reach_target"], episodes=0)


def test_cli_list_prints_every_task(capsys):
    assert main(["sim", "list"]) == 0
    out = capsys.readouterr().out
    for name, task in TASKS.items():
        assert name in out and task.example_instruction(0) in out


def test_cli_eval_and_unknown_task(tmp_path, capsys):
    out = tmp_path / "res.json"
    assert main(["sim", "eval", "--tasks", "reach_target", "--episodes", "1", "--no-cameras", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["tasks"]["reach_target"]["success_rate"] == 1.0
    assert main(["sim", "eval", "--tasks", "reach_targt", "--episodes", "1"]) == 2
    assert "valid tasks" in capsys.readouterr().err


@pytest.mark.slow
def test_evaluation_in_worker_processes_matches_one_process():
    one = evaluate(expert_factory, ["pick_and_lift"], episodes=2, seed=4, workers=1, cameras=False)
    two = evaluate(expert_factory, ["pick_and_lift"], episodes=2, seed=4, workers=2, cameras=False)
    assert [e["success"] for e in one["episodes"]] == [e["success"] for e in two["episodes"]]
    assert one["tasks"] == two["tasks"]
