"""Drive a robot keypose by keypose: observe, ask the policy, (optionally) confirm, move, set the gripper.

Any robot works that implements :class:`Robot`; the policy is anything with ``predict(Observation) ->
Keypose``: a :class:`act3d.real_robot.client.PolicyClient` talking to ``act3d serve``, or an in-process
:class:`act3d.policy.Act3DPolicy`. The simulator's adapter is :class:`act3d.sim.sim_robot.SimRobot`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from act3d.errors import ConfigError
from act3d.types import Keypose, Observation

log = logging.getLogger("act3d.real_robot.control_loop")


class Robot(Protocol):
    """What the control loop needs from a robot. Poses in the robot base frame, metres, quaternions xyzw."""

    def get_observation(self) -> Observation:
        """Current calibrated RGB-D views and proprioception (the instruction is filled in by the loop)."""

    def move_to(self, keypose: Keypose) -> object:
        """Plan and execute an arm motion to ``keypose.position`` / ``keypose.quat`` (collision-aware unless
        ``keypose.ignore_collisions``); the gripper is set separately. Returns True / False, or an object whose
        ``success`` says whether the pose was reached (and ``reason`` why not)."""

    def set_gripper(self, open: bool) -> None:
        """Open (True) or close (False) the gripper, blocking until done."""


class Predictor(Protocol):
    def predict(self, obs: Observation) -> Keypose: ...


@dataclass
class Step:
    """One decision: the keypose, whether the arm reached it, why not (None when it did)."""

    keypose: Keypose
    moved: bool
    reason: str | None = None


@dataclass
class EpisodeResult:
    """steps: the decisions made. stopped: ``max_keyposes``, ``done`` (``stop_when`` said so), ``declined``
    (``confirm`` said no), ``outside_bounds`` (a keypose left the safety box) or ``move_failed``."""

    steps: list[Step] = field(default_factory=list)
    stopped: str = "max_keyposes"


def ask_on_terminal(keypose: Keypose, obs: Observation) -> bool:
    """A ``confirm`` callback: print the move and wait for 'y' on standard input (anything else stops)."""
    delta = np.asarray(keypose.position) - np.asarray(obs.ee_position)
    gripper = "open" if keypose.gripper_open else "closed"
    answer = input(f"move to {np.round(keypose.position, 3).tolist()} (delta {np.round(delta, 3).tolist()} m), "
                   f"quat {np.round(keypose.quat, 3).tolist()}, gripper {gripper}, "
                   f"ignore_collisions={keypose.ignore_collisions}? [y/N] ")
    return answer.strip().lower() in ("y", "yes")


def _check_bounds(bounds: tuple[Sequence[float], Sequence[float]] | None) -> tuple[np.ndarray, np.ndarray] | None:
    if bounds is None:
        return None
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
        raise ConfigError(f"bounds: expected (lower (3,), upper (3,)) metres with lower < upper, got {bounds}")
    return lo, hi


def run_episode(robot: Robot, client: Predictor, instruction: str, max_keyposes: int = 25,
                confirm: Callable[[Keypose, Observation], bool] | None = None,
                bounds: tuple[Sequence[float], Sequence[float]] | None = None,
                stop_when: Callable[[], bool] | None = None) -> EpisodeResult:
    """Run at most ``max_keyposes`` decisions of ``instruction`` on ``robot``.

    confirm: called with each keypose before it is executed; False stops the episode without moving
    (:func:`ask_on_terminal` asks a person). bounds: (lower (3,), upper (3,)) metres, a safety box in the
    robot base frame every keypose position must lie in, checked before ``confirm``. stop_when: checked after
    each keypose (e.g. a task-success signal). A failed move stops the episode: on a real robot a planner or
    controller failure wants a person's look before the next motion.
    """
    if not isinstance(instruction, str) or not instruction.strip():
        raise ConfigError(f"instruction: expected a non-empty string, got {instruction!r}")
    if not isinstance(max_keyposes, int) or max_keyposes < 1:
        raise ConfigError(f"max_keyposes: expected an integer >= 1, got {max_keyposes!r}")
    box = _check_bounds(bounds)
    result = EpisodeResult()
    for _ in range(max_keyposes):
        obs = replace(robot.get_observation(), instruction=instruction)
        keypose = client.predict(obs)
        position = np.asarray(keypose.position, dtype=np.float64)
        if box is not None and (np.any(position < box[0]) or np.any(position > box[1])):
            log.warning("keypose %s outside the safety box %s .. %s: stopping", position, *box)
            result.steps.append(Step(keypose, moved=False, reason="outside_bounds"))
            result.stopped = "outside_bounds"
            return result
        if confirm is not None and not confirm(keypose, obs):
            result.steps.append(Step(keypose, moved=False, reason="declined"))
            result.stopped = "declined"
            return result
        outcome = robot.move_to(keypose)
        moved = outcome if isinstance(outcome, bool) else bool(outcome.success)
        if not moved:
            reason = None if isinstance(outcome, bool) else getattr(outcome, "reason", None)
            result.steps.append(Step(keypose, moved=False, reason=reason or "move_failed"))
            result.stopped = "move_failed"
            return result
        if bool(keypose.gripper_open) != (obs.gripper_open > 0.5):
            robot.set_gripper(bool(keypose.gripper_open))
        result.steps.append(Step(keypose, moved=True))
        if stop_when is not None and stop_when():
            result.stopped = "done"
            return result
    return result
