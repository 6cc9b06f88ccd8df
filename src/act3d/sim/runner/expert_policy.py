"""The scripted expert as a policy: it replays the task's keyposes, computed from privileged
simulator state, through the same ``predict`` interface (and executor) a learned policy uses."""

from __future__ import annotations

from act3d.sim.env import SimEnv
from act3d.types import Keypose, Observation


class ExpertPolicy:
    """``predict`` returns the next scripted keypose of ``env``'s current episode (the last one again
    once the script is exhausted). Call :meth:`reset` after every ``env.reset``."""

    def __init__(self, env: SimEnv):
        self.env = env
        self._plan: list[Keypose] | None = None
        self._next = 0

    def reset(self) -> None:
        self._plan, self._next = None, 0

    def predict(self, observation: Observation) -> Keypose:
        if self._plan is None:
            self._plan = self.env.task.expert(self.env.scene)
        k = self._plan[min(self._next, len(self._plan) - 1)]
        self._next += 1
        return k


def expert_factory(env: SimEnv) -> ExpertPolicy:
    """Policy factory for :func:`act3d.sim.runner.evaluate.evaluate` (picklable, for worker processes)."""
    return ExpertPolicy(env)
