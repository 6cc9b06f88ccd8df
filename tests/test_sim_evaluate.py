"""Evaluation: the expert evaluated as a policy succeeds; planner failures are told apart from
policy failures; failed episodes get a category; a repeated keypose that changed nothing ends the
episode; an observation is rendered again only after the simulator stepped; the goal-backoff option is off
by default, and counted when it moves a keypose; the CLI lists tasks and runs an evaluation."""

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from act3d.cli import main  # noqa: E402
from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig  # noqa: E402
from act3d.sim.runner.evaluate import evaluate  # noqa: E402
from act3d.sim.runner.expert_policy import expert_factory  # noqa: E402
from act3d.sim.tasks import TASKS  # noqa: E402
from act3d.types import Keypose  # noqa: E402
from act3d.viz.project import keypose_video_frame  # noqa: E402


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
        assert set(r["variations"]) == {0, 1} and sum(r["failure_categories"].values()) == 0
    assert all(e["failure"] is None and e["stop"] == "success" for e in res["episodes"])
    assert all(e["seed"] >= EVAL_SEED_OFFSET for e in res["episodes"])
    assert res["mean_success_rate"] == 1.0


class Hover:
    """A policy that always asks for the same reachable pose, near no target."""

    def predict(self, observation):
        return Keypose(np.array([0.45, 0.0, 0.35]), np.array([1.0, 0.0, 0.0, 0.0]), True)


def test_planner_failures_are_counted_apart_and_episodes_go_on(tmp_path):
    res = evaluate(Unreachable(), ["reach_target"], episodes=1, max_keyposes=3,
                   config=EnvConfig(image_size=32), video_dir=str(tmp_path), stop_on_repeat=False,
                   annotate=keypose_video_frame)
    r = res["tasks"]["reach_target"]
    assert r["success_rate"] == 0.0 and r["planner_failures"] == 1 and r["policy_failures"] == 0
    ep = res["episodes"][0]
    assert ep["keyposes"] == 3 and ep["failure_reasons"] == ["ik_failed"] * 3 and ep["stop"] == "max_keyposes"
    assert ep["video"].endswith(".gif") and (tmp_path / ep["video"].split("/")[-1]).exists()
    # a deviating keypose is the policy's fault even though the planner failed on it
    assert ep["failure"]["category"] == "position" and r["failure_categories"]["position"] == 1
    assert res["stop_on_repeat"] is False and r["stopped_early"] == 0


class IntoTheTable:
    """A policy that always asks for a top-down grip with the closed fingertips a few millimetres into the table."""

    def predict(self, observation):
        from act3d.sim.tasks.base import top_down_quat
        from act3d.sim.world.scene import TABLE_TOP_Z

        return Keypose(np.array([0.5, 0.0, TABLE_TOP_Z + 0.005]), top_down_quat(0.0), False)


def test_goal_backoff_is_off_by_default_and_counted_when_on():
    from act3d.sim.motion.planner import PlannerConfig

    off = evaluate(IntoTheTable(), ["reach_target"], episodes=1, max_keyposes=2, cameras=False, stop_on_repeat=False)
    ep = off["episodes"][0]
    assert ep["failure_reasons"] == ["goal_in_collision"] * 2 and ep["backed_off"] == 0
    assert off["tasks"]["reach_target"]["backed_off_keyposes"] == 0
    on = evaluate(IntoTheTable(), ["reach_target"], episodes=1, max_keyposes=2, cameras=False, stop_on_repeat=False,
                  config=EnvConfig(planner=PlannerConfig(goal_backoff=0.01)))
    ep = on["episodes"][0]
    assert "goal_in_collision" not in ep["failure_reasons"] and ep["backed_off"] >= 1
    assert on["tasks"]["reach_target"]["backed_off_keyposes"] == ep["backed_off"]


def test_early_stop_on_a_repeated_keypose_that_changed_nothing():
    res = evaluate(Unreachable(), ["reach_target"], episodes=1, max_keyposes=5, config=EnvConfig(image_size=32))
    ep = res["episodes"][0]
    assert ep["stop"] == "repeated_keypose" and ep["keyposes"] == 1 and ep["failure_reasons"] == ["ik_failed"]
    assert res["tasks"]["reach_target"]["stopped_early"] == 1 and res["stop_on_repeat"] is True
    # the first execution moves the arm, the second changes nothing, the third is not executed
    ep = evaluate(Hover(), ["reach_target"], episodes=1, max_keyposes=5, cameras=False)["episodes"][0]
    assert ep["stop"] == "repeated_keypose" and ep["keyposes"] == 2 and ep["failure_reasons"] == []
    assert ep["failure"]["category"] == "position"
    assert set(ep["seconds"]) == {"policy", "execute", "observe"}


class OutAndBack:
    """Asks, in turn, for a pose out of reach (the planner fails, the simulator does not step) and for a
    reachable one a little higher each time; keeps each observation it is given beside a new rendering."""

    def __init__(self, env):
        self.env, self.seen = env, []

    def predict(self, observation):
        self.seen.append((observation, self.env.observe()))
        n = len(self.seen)
        position = [2.0, 0.0, 0.3] if n % 2 else [0.45, 0.0, 0.33 + 0.03 * n]
        return Keypose(np.array(position), np.array([1.0, 0.0, 0.0, 0.0]), True)


def test_the_observation_is_reused_after_a_keypose_that_ran_no_control_step_and_equals_a_new_rendering():
    policies = []

    def factory(env):
        policies.append(OutAndBack(env))
        return policies[-1]

    ep = evaluate(factory, ["reach_target"], episodes=1, max_keyposes=4, config=EnvConfig(image_size=32),
                  stop_on_repeat=False)["episodes"][0]
    assert ep["keyposes"] == 4 and ep["failure_reasons"] == ["ik_failed", "ik_failed"]
    seen = policies[0].seen
    assert seen[1][0] is seen[0][0] and seen[3][0] is seen[2][0]  # after each planner failure: reused
    assert seen[2][0] is not seen[1][0]  # after the arm moved: rendered again
    for given, fresh in seen:
        for name, view in fresh.cameras.items():
            assert np.array_equal(given.cameras[name].rgb, view.rgb)
            assert np.array_equal(given.cameras[name].depth, view.depth)
        assert np.array_equal(given.ee_position, fresh.ee_position) and given.gripper_open == fresh.gripper_open
    assert not np.array_equal(seen[0][1].ee_position, seen[2][1].ee_position)


class Counting(Hover):
    """Hover, counting its episodes."""

    def __init__(self):
        self.episodes = 0

    def reset(self):
        self.episodes += 1


def without_times(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "seconds"} for r in records]


def test_completed_episodes_are_not_run_again_and_the_result_is_the_same():
    whole, saved = Counting(), []
    full = evaluate(whole, ["reach_target", "push_button"], episodes=2, max_keyposes=2, cameras=False,
                    on_record=saved.append)
    assert whole.episodes == 4 and saved == full["episodes"] and full["reused_episodes"] == 0
    rest = Counting()
    resumed = evaluate(rest, ["reach_target", "push_button"], episodes=2, max_keyposes=2, cameras=False,
                       completed=saved[:1] + saved[2:3], on_record=saved.append)
    assert rest.episodes == 2 and resumed["reused_episodes"] == 2 and len(saved) == 6
    assert without_times(resumed["episodes"]) == without_times(full["episodes"])  # in job order
    assert resumed["episodes"][0] is saved[0] and resumed["tasks"] == {
        t: {**v, "seconds_per_episode": resumed["tasks"][t]["seconds_per_episode"]} for t, v in full["tasks"].items()}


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
    assert main(["sim", "eval", "--tasks", "reach_target", "--episodes", "1", "--no-cameras", "--goal-backoff", "0.01",
                 "--out", str(out)]) == 0  # the expert with the option: reach_target's never needs it
    saved = json.loads(out.read_text())["tasks"]["reach_target"]
    assert saved["success_rate"] == 1.0 and saved["backed_off_keyposes"] == 0
    capsys.readouterr()
    assert main(["sim", "eval", "--tasks", "reach_target", "--episodes", "1", "--goal-backoff", "-1"]) == 2
    assert "goal_backoff" in capsys.readouterr().err
    assert main(["sim", "eval", "--tasks", "reach_targt", "--episodes", "1"]) == 2
    assert "valid tasks" in capsys.readouterr().err


@pytest.mark.slow
def test_evaluation_in_worker_processes_matches_one_process():
    one = evaluate(expert_factory, ["pick_and_lift"], episodes=2, seed=4, workers=1, cameras=False)
    two = evaluate(expert_factory, ["pick_and_lift"], episodes=2, seed=4, workers=2, cameras=False)
    assert [e["success"] for e in one["episodes"]] == [e["success"] for e in two["episodes"]]
    untimed = [{t: {k: v for k, v in r.items() if k != "seconds_per_episode"} for t, r in res["tasks"].items()}
               for res in (one, two)]
    assert untimed[0] == untimed[1]
