"""Record demonstrations on a robot into our demo file format (:mod:`act3d.data.store`).

Recording only observes: the operator moves the robot (teleoperation or kinesthetic teaching) and types
commands in the terminal, one line each (a key, then Enter)::

    Enter   start a demo (its first step is the start state); in ``marked`` mode also: mark a keypose here
    d       demo done: write it (a demo needs at least one keypose)
    q       quit, dropping the demo in progress (Ctrl-C does the same)

Modes (the PerAct / Act3D conventions):

- ``marked``: one control step per operator mark, as in PerAct's real-robot data collection. The demo's steps
  are the start state and the marks; every mark is a keypose.
- ``continuous``: one control step every ``1 / rate`` seconds from start to ``d``; keyposes are then found by
  the keypose rule (:func:`act3d.data.keyposes.detect_keyposes`: gripper changes and stops of the arm). Images
  are kept only for the steps that can be keyposes (still or gripper-changing steps, the first and the last),
  and stored for the start step and the keyposes, as the simulator's recorder does.

Every step stores the observation's end-effector pose and gripper state, every stored frame each camera's
image, depth, K and T_world_camera exactly as the robot's :meth:`get_observation` reports them (a real robot's
sensors fill K and T from the calibration file). A demo is written when the operator says done, so an
interrupted session keeps every finished demo (:class:`act3d.data.store.DemoWriter` commits whole demos only).

Needs h5py (the ``model`` extra) when it writes; importing this module needs numpy only.
"""

from __future__ import annotations

import logging
import math
import select
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from act3d.data.keyposes import KeyposeConfig, detect_keyposes, motion_span
from act3d.data.schema import CameraFrames, Demo
from act3d.errors import ConfigError, ObservationError
from act3d.real_robot.control_loop import Robot
from act3d.types import CameraObservation, Observation

log = logging.getLogger("act3d.real_robot.operator_demos")

MODES = ("marked", "continuous")


@runtime_checkable
class JointStateRobot(Protocol):
    """What recording uses beyond :class:`~act3d.real_robot.control_loop.Robot`, when the robot offers it.

    ``joint_state()`` -> (positions (J,) rad, velocities (J,) rad/s or None). Without it the demo stores
    zero joints (J = 0) and ``continuous`` mode is refused (the keypose rule needs joint velocities); velocities
    None are estimated from consecutive positions and their time stamps.
    """

    def joint_state(self) -> tuple[np.ndarray, np.ndarray | None]: ...


#: (prompt or None, timeout seconds or None = wait) -> the line typed (without newline), or None on timeout.
KeySource = Callable[[str | None, float | None], str | None]


def terminal_keys(prompt: str | None, timeout: float | None) -> str | None:
    """A :data:`KeySource` reading lines from standard input (POSIX: ``select`` waits at most ``timeout``)."""
    if prompt:
        print(prompt, flush=True)
    if timeout is not None:
        ready, _, _ = select.select([sys.stdin], [], [], max(0.0, timeout))
        if not ready:
            return None
    line = sys.stdin.readline()
    if line == "":
        return "q"  # end of input
    return line.rstrip("\n")


@dataclass
class RecordingConfig:
    """out: demo file. instruction: the language instruction stored with every demo. task: the demos' task name.
    mode: ``marked`` or ``continuous``. rate: Hz of ``continuous`` steps. demos: stop after this many written
    demos. append: add to an existing ``out`` (otherwise an existing file is refused). keyposes: the rule's
    thresholds (``continuous``)."""

    out: str
    instruction: str
    task: str = "robot"
    mode: str = "marked"
    rate: float = 10.0
    demos: int = 20
    append: bool = False
    keyposes: KeyposeConfig = field(default_factory=KeyposeConfig)

    def check(self) -> None:
        """Raise a one-line :class:`ConfigError` naming the first bad field."""
        if not isinstance(self.instruction, str) or not self.instruction.strip():
            raise ConfigError(f"instruction: expected a non-empty string, got {self.instruction!r}")
        if not isinstance(self.task, str) or not self.task.strip():
            raise ConfigError(f"task: expected a non-empty string, got {self.task!r}")
        if self.mode not in MODES:
            raise ConfigError(f"mode: expected one of {list(MODES)}, got {self.mode!r}")
        if not isinstance(self.rate, int | float) or not math.isfinite(self.rate) or self.rate <= 0:
            raise ConfigError(f"rate: expected a number of Hz > 0, got {self.rate!r}")
        if not isinstance(self.demos, int) or isinstance(self.demos, bool) or self.demos < 1:
            raise ConfigError(f"demos: expected an integer >= 1, got {self.demos!r}")
        if not self.out or (Path(self.out).exists() and not self.append):
            raise ConfigError(f"out: {self.out} exists; pass append=True (--append) to add demos to it"
                              if self.out else "out: expected a file path")


@dataclass
class RecordingResult:
    """written: indices of the demos written to the file. dropped: demos abandoned (quit, interrupt, no keypose).
    stopped: ``demos`` (the wanted number was reached), ``quit`` (``q`` or end of input) or ``interrupted``."""

    written: list[int] = field(default_factory=list)
    dropped: int = 0
    stopped: str = "demos"


class _Steps:
    """The control steps of one demo, with the images of the steps that may become stored frames."""

    def __init__(self):
        self.ee_position, self.ee_quat, self.gripper_open, self.q, self.qd, self.stamps = [], [], [], [], [], []
        self.views: dict[int, dict[str, CameraObservation]] = {}

    def __len__(self) -> int:
        return len(self.gripper_open)

    def add(self, obs: Observation, joints: tuple[np.ndarray, np.ndarray | None] | None, stamp: float) -> int:
        t = len(self)
        if self.views:
            first = self.views[min(self.views)]
            if set(obs.cameras) != set(first):
                raise ObservationError(f"cameras: step {t} has {sorted(obs.cameras)}, the demo started with "
                                       f"{sorted(first)}")
        self.ee_position.append(np.asarray(obs.ee_position, dtype=np.float64))
        self.ee_quat.append(np.asarray(obs.ee_quat, dtype=np.float64))
        self.gripper_open.append(float(obs.gripper_open))
        self.stamps.append(stamp)
        q, qd = (np.zeros(0), np.zeros(0)) if joints is None else joints
        q = np.asarray(q, dtype=np.float64)
        if qd is None:  # finite differences over the time stamps (0 at the first step)
            qd = np.zeros_like(q) if t == 0 else (q - self.q[-1]) / max(stamp - self.stamps[-2], 1e-6)
        self.q.append(q)
        self.qd.append(np.asarray(qd, dtype=np.float64))
        self.views[t] = obs.cameras
        return t

    def forget_images(self, t: int, config: KeyposeConfig) -> None:
        """Drop step ``t``'s images unless the keypose rule could pick it (kept: the first step, a gripper
        change, all joints still) or it is the newest step (the last step is always a keypose)."""
        if t == 0 or t not in self.views:
            return
        changed = (self.gripper_open[t] > 0.5) != (self.gripper_open[t - 1] > 0.5)
        still = bool(np.all(np.abs(self.qd[t]) <= config.velocity_threshold))
        if not (changed or still):
            del self.views[t]

    def trim_rest(self, config: KeyposeConfig) -> None:
        """Drop the rest before the first motion (keeping the step just before it) and after the last one
        (keeping its first still step and the one after it, as the simulator's recorder does), so that the time
        the operator takes to start and to type ``d`` does not become keyposes."""
        keep = motion_span(self.gripper_open, np.stack(self.qd), config)
        first = keep.start
        for name in ("ee_position", "ee_quat", "gripper_open", "q", "qd", "stamps"):
            setattr(self, name, getattr(self, name)[keep])
        self.views = {t - first: v for t, v in self.views.items() if keep.start <= t < keep.stop}  # kept: still

    def demo(self, config: RecordingConfig, keyposes: np.ndarray, metadata: dict) -> Demo:
        frames = np.unique(np.concatenate([[0], keyposes])).astype(np.int64)
        names = list(self.views[0])
        cameras = {name: CameraFrames(
            rgb=np.stack([self.views[f][name].rgb for f in frames]),
            depth=np.stack([np.asarray(self.views[f][name].depth, dtype=np.float32) for f in frames]),
            intrinsics=np.stack([self.views[f][name].intrinsics for f in frames]),
            extrinsics=np.stack([self.views[f][name].extrinsics for f in frames]),
        ) for name in names}
        T = len(self)
        return Demo(
            task=config.task, variation=0, instructions=[config.instruction],
            ee_position=np.stack(self.ee_position), ee_quat=np.stack(self.ee_quat),
            gripper_open=np.asarray(self.gripper_open, dtype=np.float32),
            joint_positions=np.stack(self.q), joint_velocities=np.stack(self.qd),
            ignore_collisions=np.zeros(T, dtype=np.float32), frame_indices=frames, cameras=cameras,
            keypose_indices=np.asarray(keyposes, dtype=np.int64),
            metadata={**metadata, "duration_s": float(self.stamps[-1] - self.stamps[0])},
        )


def record(robot: Robot, config: RecordingConfig, keys: KeySource = terminal_keys,
           clock: Callable[[], float] = time.monotonic, say: Callable[[str], None] = print,
           metadata: dict | None = None) -> RecordingResult:
    """Record up to ``config.demos`` demos from ``robot`` into ``config.out``, driven by the operator's ``keys``.

    ``keys`` is called with a prompt and no timeout when recording waits for the operator, and in
    ``continuous`` mode with no prompt and the time left to the next step (it returns None when nothing was
    typed). ``clock``: seconds, for the step times. ``say``: progress messages. ``metadata``: extra JSON fields
    stored with every demo (e.g. the robot's name). A KeyboardInterrupt (Ctrl-C) stops recording like ``q``:
    the demos written so far stay, the one in progress is dropped. Ignore-collision flags are stored as 0
    (a demonstration does not say when the planner may accept contacts).
    """
    config.check()
    if config.mode == "continuous" and not isinstance(robot, JointStateRobot):
        raise ConfigError("mode: continuous recording needs joint velocities for the keypose rule, and this robot "
                          "has no joint_state() (act3d.real_robot.operator_demos.JointStateRobot); use mode 'marked'")
    from act3d.data.store import DemoWriter  # h5py: the model extra

    result = RecordingResult()
    base = {"source": "act3d.real_robot.operator_demos", "mode": config.mode, **(metadata or {})}
    if config.mode == "continuous":
        base["rate_hz"] = float(config.rate)
    with DemoWriter(config.out) as writer:
        try:
            while len(result.written) < config.demos:
                steps = _record_one(robot, config, keys, clock, say, len(result.written))
                if steps is None:
                    result.stopped = "quit"
                    break
                if config.mode == "marked":
                    keyposes = np.arange(1, len(steps), dtype=np.int64)
                else:
                    steps.trim_rest(config.keyposes)
                    keyposes = detect_keyposes(np.asarray(steps.gripper_open), np.stack(steps.qd), config.keyposes)
                if len(keyposes) == 0:
                    result.dropped += 1
                    say("demo has no keypose: dropped (mark keyposes with Enter, or move the robot)")
                    continue
                index = writer.append(steps.demo(config, keyposes, base))
                result.written.append(index)
                say(f"wrote demo_{index} to {config.out}: {len(steps)} steps, {len(keyposes)} keyposes "
                    f"({len(result.written)}/{config.demos})")
        except KeyboardInterrupt:
            result.stopped = "interrupted"
    return result


def _record_one(robot: Robot, config: RecordingConfig, keys: KeySource, clock: Callable[[], float],
                say: Callable[[str], None], done: int) -> _Steps | None:
    """One demo's steps, or None when the operator quit (the demo in progress is then dropped)."""
    n = done + 1
    while True:
        key = (keys(f"demo {n}/{config.demos}: move the robot to the start, Enter to begin (q = quit)", None)
               or "").strip().lower()
        if key == "":
            break
        if key == "q":
            return None
        say(f"unknown command {key!r}: Enter or q")
    steps = _Steps()
    joint_state = robot.joint_state if isinstance(robot, JointStateRobot) else None

    def sample() -> int:
        stamp = clock()
        obs = robot.get_observation()
        return steps.add(obs, joint_state() if joint_state else None, stamp)

    sample()
    if config.mode == "marked":
        prompt = f"demo {n}: Enter = keypose here, d = done, q = quit"
        while True:
            key = (keys(prompt, None) or "").strip().lower()
            if key == "":
                t = sample()
                say(f"keypose {t} at {np.round(steps.ee_position[t], 3).tolist()}, "
                    f"gripper {'open' if steps.gripper_open[t] > 0.5 else 'closed'}")
            elif key == "d":
                return steps
            elif key == "q":
                return None
            else:
                say(f"unknown command {key!r}: Enter, d or q")
    say(f"demo {n}: recording at {config.rate:g} Hz; d = done, q = quit")
    period = 1.0 / config.rate
    next_tick = steps.stamps[0] + period
    while True:
        key = keys(None, max(0.0, next_tick - clock()))
        if key is not None:
            key = key.strip().lower()
            if key == "d":
                return steps
            if key == "q":
                return None
            say(f"unknown command {key!r}: d or q")
            continue
        t = sample()
        next_tick += period
        if next_tick < steps.stamps[-1]:  # a slow step delays the next one (no burst of steps after it)
            next_tick = steps.stamps[-1] + period
        steps.forget_images(t - 1, config.keyposes)
