"""``act3d record``: demonstrations from a robot driven by a scripted operator (the simulator's expert moving
:class:`SimRobot` and typing the keys), in both modes; Ctrl-C keeps the finished demos; bad settings."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import threading

import numpy as np
import pytest

from act3d.cli import main
from act3d.data.file_check import validate_file
from act3d.data.keyposes import detect_keyposes
from act3d.data.store import DemoReader
from act3d.errors import ConfigError
from act3d.real_robot.operator_demos import RecordingConfig, record
from act3d.types import CameraObservation, Observation

TASK = "pick_and_lift"
INSTRUCTION = "pick up the red block and lift it"


@pytest.fixture(scope="module")
def robot():
    from act3d.sim.env import EnvConfig, SimEnv
    from act3d.sim.sim_robot import SimRobot
    from act3d.sim.world.cameras import DEFAULT_CAMERAS

    cameras = tuple(c for c in DEFAULT_CAMERAS if c.name in ("front", "wrist"))  # a fixed one and the wrist's
    r = SimRobot(SimEnv(TASK, EnvConfig(image_size=32, cameras=cameras)), seed=0)
    yield r
    r.close()


def operate(robot, keypose) -> None:
    """What the operator does to reach one keypose: move the arm, then set the gripper."""
    robot.move_to(keypose)
    if bool(keypose.gripper_open) != bool(robot.env.executor.gripper_open):
        robot.set_gripper(bool(keypose.gripper_open))


def marked_operator(robot, seeds, interrupt_after_marks=None, plans=None):
    """A key source: per demo, reset the scene, press Enter, then for each expert keypose move there and press
    Enter; ``d`` at the end. After the demos, Ctrl-C after ``interrupt_after_marks`` marks of one more demo."""
    def script():
        for seed in seeds:
            robot.reset(seed)
            plan = robot.env.task.expert(robot.env.scene)
            if plans is not None:
                plans.append(plan)
            yield ""
            for kp in plan:
                operate(robot, kp)
                yield ""
            yield "d"
        if interrupt_after_marks is not None:
            robot.reset(99)
            yield ""
            for _ in range(interrupt_after_marks):
                yield ""
            raise KeyboardInterrupt
        yield "q"

    steps = script()
    return lambda prompt, timeout: next(steps)


def config(tmp_path, **changes) -> RecordingConfig:
    return RecordingConfig(**{"out": str(tmp_path / "demos.hdf5"), "instruction": INSTRUCTION, "task": TASK,
                              **changes})


def test_marked_keyposes_are_the_operators_and_ctrl_c_keeps_the_finished_demos(robot, tmp_path):
    plans = []
    cfg = config(tmp_path, demos=5)
    result = record(robot, cfg, keys=marked_operator(robot, [0], interrupt_after_marks=2, plans=plans),
                    say=lambda _: None)
    assert (result.written, result.dropped, result.stopped) == ([0], 0, "interrupted")
    assert validate_file(cfg.out) == []
    with DemoReader(cfg.out) as reader:
        assert len(reader) == 1  # the second demo, interrupted after two marks, is not in the file
        for i, plan in enumerate(plans):
            demo = reader.demo(i)
            assert demo.instructions == [INSTRUCTION] and demo.task == TASK
            assert demo.keypose_indices.tolist() == list(range(1, len(plan) + 1))
            assert demo.frame_indices.tolist() == list(range(len(plan) + 1))
            marked = demo.ee_position[demo.keypose_indices]
            wanted = np.array([kp.position for kp in plan])
            assert np.abs(marked - wanted).max() < 0.01  # the arm was where the operator marked
            assert demo.gripper_open[demo.keypose_indices].tolist() == [float(kp.gripper_open) for kp in plan]
            assert demo.joint_positions.shape == (len(plan) + 1, 7)
            for name, view in robot.get_observation().cameras.items():  # the robot's calibration, every frame
                assert np.allclose(demo.cameras[name].intrinsics, view.intrinsics)
                if name != "wrist":  # fixed cameras; the wrist camera's pose follows the hand
                    assert np.allclose(demo.cameras[name].extrinsics, view.extrinsics)
            assert not np.allclose(demo.cameras["wrist"].extrinsics[0], demo.cameras["wrist"].extrinsics[-1])


class GatedOperator:
    """The expert drives the arm from a thread, ``control_steps`` simulator control steps per recorder step: the
    key source lets the thread run that many each time the recorder waits for its next step, and answers ``d``
    once the expert has finished (after ``idle_steps`` of rest). All rendering stays on the recorder's thread."""

    def __init__(self, robot, seed, idle_steps=0, control_steps=1):
        self.robot, self.seed, self.control_steps, self.count = robot, seed, control_steps, 0
        self.go, self.paused = threading.Semaphore(0), threading.Semaphore(0)
        self.thread, self.finished, self.plan = None, False, None
        self.idle_before = self.idle_after = idle_steps  # steps the operator rests before and after the motion

    def _gate(self, _env) -> None:
        self.count += 1
        if self.count % self.control_steps == 0:
            self.paused.release()
            self.go.acquire()

    def _run(self) -> None:
        try:
            for kp in self.plan:
                operate(self.robot, kp)
        finally:
            self.robot.env.step_listeners = []
            self.finished = True
            self.paused.release()

    def __call__(self, prompt, timeout):
        if self.plan is None:  # the start prompt
            self.robot.reset(self.seed)
            self.plan = self.robot.env.task.expert(self.robot.env.scene)
            return ""
        if self.idle_before > 0:
            self.idle_before -= 1
            return None
        if self.finished:
            if self.idle_after > 0:
                self.idle_after -= 1
                return None
            return "d"
        if self.thread is None:
            self.robot.env.step_listeners = [self._gate]
            self.thread = threading.Thread(target=self._run, daemon=True)
            self.thread.start()
        else:
            self.go.release()
        self.paused.acquire()
        if self.finished:
            self.thread.join()
        return None


def test_continuous_recording_finds_the_experts_keyposes_by_the_keypose_rule(robot, tmp_path):
    cfg = config(tmp_path, mode="continuous", rate=10.0, demos=1)
    operator = GatedOperator(robot, seed=0, idle_steps=3, control_steps=2)  # 10 Hz of the 20 Hz controller
    result = record(robot, cfg, keys=operator, say=lambda _: None)
    assert result.written == [0] and validate_file(cfg.out) == []
    with DemoReader(cfg.out) as reader:
        demo = reader.demo(0)
    assert demo.num_steps > 5 * len(operator.plan)  # many steps per keypose motion
    assert np.abs(demo.joint_velocities[1]).max() > 0.1  # the rest before the motion is trimmed ...
    assert np.abs(demo.joint_velocities[-3]).max() > 0.1  # ... and the rest after it, but for two steps
    assert demo.keypose_indices.tolist() == detect_keyposes(demo.gripper_open, demo.joint_velocities).tolist()
    assert demo.frame_indices.tolist() == [0, *demo.keypose_indices.tolist()]
    found = demo.ee_position[demo.keypose_indices]
    wanted = np.array([kp.position for kp in operator.plan])
    assert found.shape == wanted.shape  # one keypose found per expert keypose, at the expert's keypose
    assert np.abs(found - wanted).max() < 0.01
    assert demo.metadata["rate_hz"] == 10.0 and demo.metadata["mode"] == "continuous"


class StillRobot:
    """A robot with one tiny camera and no joint state."""

    def get_observation(self) -> Observation:
        view = CameraObservation(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32),
                                 np.array([[4.0, 0, 2], [0, 4, 2], [0, 0, 1]]), np.eye(4))
        return Observation({"front": view}, "", np.array([0.4, 0, 0.3]), np.array([0, 0, 0, 1.0]), 1.0)

    def move_to(self, keypose):
        return True

    def set_gripper(self, open):
        pass


def scripted(*keys):
    it = iter(keys)
    return lambda prompt, timeout: next(it)


def test_a_robot_without_joint_state_records_marked_demos_with_no_joints(tmp_path):
    cfg = config(tmp_path, demos=1)
    result = record(StillRobot(), cfg, keys=scripted("", "x", "", "", "d"), say=lambda _: None)
    assert result.written == [0] and validate_file(cfg.out) == []
    with DemoReader(cfg.out) as reader:
        demo = reader.demo(0)
    assert demo.keypose_indices.tolist() == [1, 2] and demo.joint_positions.shape == (3, 0)


def test_a_demo_without_keyposes_is_dropped_and_quit_keeps_the_file(tmp_path):
    cfg = config(tmp_path, demos=3)
    result = record(StillRobot(), cfg, keys=scripted("", "d", "", "", "d", "q"), say=lambda _: None)
    assert (result.written, result.dropped, result.stopped) == ([0], 1, "quit")
    assert validate_file(cfg.out) == []


@pytest.mark.parametrize("changes, field", [
    ({"rate": 0}, "rate"), ({"rate": -5.0}, "rate"), ({"rate": float("nan")}, "rate"),
    ({"instruction": "  "}, "instruction"), ({"instruction": ""}, "instruction"), ({"mode": "auto"}, "mode"),
    ({"demos": 0}, "demos"), ({"task": ""}, "task"), ({"out": "EXISTING"}, "out"),
    ({"mode": "continuous"}, "mode"),  # StillRobot has no joint_state: the keypose rule cannot run
])
def test_bad_settings_are_one_line_config_errors_naming_the_field(tmp_path, changes, field):
    if changes.get("out") == "EXISTING":
        existing = tmp_path / "old.hdf5"
        existing.write_bytes(b"")
        changes = {"out": str(existing)}
    with pytest.raises(ConfigError) as err:
        record(StillRobot(), config(tmp_path, **changes), keys=scripted(), say=lambda _: None)
    message = str(err.value)
    assert message.startswith(f"{field}:") and "\n" not in message


def test_the_record_command_reads_the_keys_from_the_terminal(tmp_path, monkeypatch, capsys):
    out = tmp_path / "cli.hdf5"
    monkeypatch.setattr("sys.stdin", io.StringIO("\n\n\nd\n"))  # start, two keyposes, done
    argv = ["record", "--robot", f"{__name__}:StillRobot", "--out", str(out), "--instruction", INSTRUCTION,
            "--demos", "1"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1]) == {
        "out": str(out), "written": 1, "dropped": 0, "stopped": "demos"}
    assert validate_file(out) == []
    with DemoReader(out) as reader:
        assert reader.demo(0).keypose_indices.tolist() == [1, 2] and reader.demo(0).task == "robot"
    assert main(argv) == 2  # the file exists now
    assert capsys.readouterr().err.startswith(f"act3d record: error: out: {out} exists")
    monkeypatch.setattr("sys.stdin", io.StringIO("\n\nd\n"))
    assert main([*argv, "--append"]) == 0 and validate_file(out) == []
    with DemoReader(out) as reader:
        assert len(reader) == 2


@pytest.mark.parametrize("args, message", [
    (["--rate", "0", "--mode", "continuous"], "rate: expected a number of Hz > 0"),
    (["--robot", "no_such_module_xyz:make"], "robot: cannot load 'no_such_module_xyz:make'"),
    (["--robot", "just-a-name"], "robot: expected 'sim:TASK' or 'package.module:factory'"),
    (["--robot", "sim:no_such_task"], "robot: unknown task 'no_such_task'"),
    (["--robot", "os:sep"], "robot: 'os:sep' gave a str without get_observation, move_to, set_gripper()"),
])
def test_the_record_command_reports_bad_arguments_in_one_line(tmp_path, capsys, args, message):
    argv = ["record", "--robot", f"{__name__}:StillRobot", "--out", str(tmp_path / "x.hdf5"),
            "--instruction", INSTRUCTION, *args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"act3d record: error: {message}") and err.count("\n") == 1


def test_the_recording_module_imports_without_torch_h5py_or_mujoco():
    code = "import sys, act3d.real_robot.operator_demos; print(sorted({'torch', 'h5py', 'mujoco'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
