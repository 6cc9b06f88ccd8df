"""The control loop: its safety stops on a scripted robot, and a whole simulated episode driven through
``act3d serve`` running in another process over a loopback socket."""

from __future__ import annotations

import signal
from dataclasses import dataclass

import numpy as np
import pytest
from fixtures_models import serve_subprocess, tiny_model

from act3d.real_robot.control_loop import run_episode
from act3d.types import CameraObservation, Keypose, Observation


class ScriptedRobot:
    """Records calls; ``move_results`` are returned by successive ``move_to`` calls."""

    def __init__(self, move_results=(True,)):
        self.calls, self.gripper_open, self.move_results = [], 1.0, list(move_results)

    def get_observation(self) -> Observation:
        view = CameraObservation(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), np.eye(3), np.eye(4))
        return Observation({"front": view}, "", np.array([0.4, 0, 0.3]), np.array([0, 0, 0, 1.0]), self.gripper_open)

    def move_to(self, keypose):
        self.calls.append(("move", keypose.position.tolist()))
        return self.move_results.pop(0) if len(self.move_results) > 1 else self.move_results[0]

    def set_gripper(self, open):
        self.calls.append(("gripper", open))
        self.gripper_open = float(open)


class ScriptedPolicy:
    def __init__(self, keyposes):
        self.keyposes, self.instructions = list(keyposes), []

    def predict(self, obs):
        self.instructions.append(obs.instruction)
        return self.keyposes.pop(0)


def kp(x, gripper_open=True):
    return Keypose(np.array([x, 0.0, 0.2]), np.array([0, 0, 0, 1.0]), gripper_open)


@dataclass
class Failed:
    success: bool = False
    reason: str = "no_path"


def test_the_loop_moves_sets_the_gripper_only_on_change_and_stops_at_max_keyposes():
    robot, policy = ScriptedRobot(), ScriptedPolicy([kp(0.3), kp(0.4, False), kp(0.5, False)])
    result = run_episode(robot, policy, "pick up the cup", max_keyposes=3)
    assert result.stopped == "max_keyposes" and [s.moved for s in result.steps] == [True, True, True]
    assert robot.calls == [("move", [0.3, 0, 0.2]), ("move", [0.4, 0, 0.2]), ("gripper", False),
                           ("move", [0.5, 0, 0.2])]
    assert policy.instructions == ["pick up the cup"] * 3


def test_safety_stops_confirm_bounds_failure_and_done():
    robot = ScriptedRobot()
    seen = []
    result = run_episode(robot, ScriptedPolicy([kp(0.3)]), "go", confirm=lambda k, o: seen.append(k) or False)
    assert result.stopped == "declined" and robot.calls == [] and len(seen) == 1
    result = run_episode(robot, ScriptedPolicy([kp(1.5)]), "go", bounds=((0, -0.5, 0), (1.0, 0.5, 0.8)))
    assert result.stopped == "outside_bounds" and robot.calls == []
    robot = ScriptedRobot([Failed()])
    result = run_episode(robot, ScriptedPolicy([kp(0.3), kp(0.4)]), "go")
    assert result.stopped == "move_failed" and result.steps[0].reason == "no_path" and len(robot.calls) == 1
    result = run_episode(ScriptedRobot([False]), ScriptedPolicy([kp(0.3)]), "go")
    assert result.steps[0].reason == "move_failed"
    result = run_episode(ScriptedRobot(), ScriptedPolicy([kp(0.3), kp(0.4)]), "go", stop_when=lambda: True)
    assert result.stopped == "done" and len(result.steps) == 1
    for bad, match in [(dict(instruction=""), "instruction"), (dict(max_keyposes=0), "max_keyposes"),
                       (dict(bounds=((0, 0, 0), (0, 1, 1))), "bounds")]:
        args = {"instruction": "go", **bad}
        with pytest.raises(ValueError, match=match):
            run_episode(ScriptedRobot(), ScriptedPolicy([]), args.pop("instruction"), **args)


def test_a_simulated_episode_through_a_server_in_another_process(tmp_path):
    from act3d.real_robot.client import PolicyClient
    from act3d.sim.env import EnvConfig, SimEnv
    from act3d.sim.motion.executor import ExecutionResult
    from act3d.sim.sim_robot import SimRobot
    from act3d.sim.world.cameras import DEFAULT_CAMERAS

    tiny_model([c.name for c in DEFAULT_CAMERAS], 64).save_pretrained(tmp_path / "ckpt")
    with serve_subprocess(tmp_path / "ckpt", token="loopback-test") as (proc, url):
        robot = SimRobot(SimEnv("reach_target", EnvConfig(image_size=64)), seed=3)
        moves = []
        original = robot.move_to
        robot.move_to = lambda k: moves.append(original(k)) or moves[-1]
        with PolicyClient(url, token="loopback-test", timeout=60) as client:
            result = run_episode(robot, client, robot.instruction, max_keyposes=2, stop_when=lambda: robot.success)
        robot.close()
        assert 1 <= len(result.steps) <= 2 and len(moves) == len(result.steps)
        assert all(s.keypose.info["timing"]["round_trip_s"] > s.keypose.info["timing"]["inference_s"] > 0
                   for s in result.steps)  # every keypose came back over the socket
        assert all(isinstance(m, ExecutionResult) for m in moves)
        assert all(s.moved or s.reason in ("invalid_keypose", "ik_failed", "goal_in_collision", "no_path",
                                           "tracking_error") for s in result.steps)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "act3d serve: stopped" in out
