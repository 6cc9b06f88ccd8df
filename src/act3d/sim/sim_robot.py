"""The simulator as a :class:`act3d.real_robot.control_loop.Robot`, so the real-robot path (server, client,
control loop) runs end to end without hardware."""

from __future__ import annotations

import numpy as np

from act3d.sim.env import SimEnv
from act3d.sim.motion.executor import ExecutionResult
from act3d.types import Keypose, Observation


class SimRobot:
    """Wraps a :class:`SimEnv`; the constructor starts an episode (``reset(seed, variation)``).
    :attr:`success` is the task's latched success flag (for ``run_episode(stop_when=...)``)."""

    def __init__(self, env: SimEnv, seed: int = 0, variation: int | None = None):
        self.env = env
        self.reset(seed, variation)

    def reset(self, seed: int, variation: int | None = None) -> Observation:
        return self.env.reset(seed, variation)

    @property
    def instruction(self) -> str:
        return self.env.instruction

    @property
    def success(self) -> bool:
        return self.env.success

    def get_observation(self) -> Observation:
        return self.env.observe()

    def move_to(self, keypose: Keypose) -> ExecutionResult:
        """Arm motion only: the gripper keeps its current state."""
        return self.env.step(Keypose(keypose.position, keypose.quat, gripper_open=self.env.executor.gripper_open,
                                     ignore_collisions=keypose.ignore_collisions))

    def set_gripper(self, open: bool) -> None:
        position, quat = self.env.scene.ee_pose()
        self.env.step(Keypose(position, quat, gripper_open=bool(open)))

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The arm's 7 joint positions (rad) and velocities (rad/s), for recording
        (:class:`act3d.real_robot.operator_demos.JointStateRobot`)."""
        return self.env.scene.arm_q(), self.env.scene.arm_qd()

    def close(self) -> None:
        self.env.close()
