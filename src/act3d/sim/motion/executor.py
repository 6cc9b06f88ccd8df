"""The keypose executor shared by the scripted experts and learned policies:
keypose -> IK -> straight line or RRTConnect -> joint tracking -> open/close the gripper.

Each keypose is executed as an arm motion followed, if the gripper command changes, by one gripper
actuation recorded as a single control step (so the keypose rule sees the gripper change right
after the arm comes to rest). Failures are returned, never raised.

Option ``PlannerConfig.goal_backoff`` (metres, 0 = off): a goal where the gripper collides is retried
moved back along the gripper's approach axis, in ``goal_backoff_step`` steps up to ``goal_backoff``;
the result's ``backoff`` says how far the executed goal was moved.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from act3d.geometry import is_unit_quat, quat_angle, quat_normalize, quat_to_matrix
from act3d.sim.motion.controller import ControlConfig, JointController, TimedPath
from act3d.sim.motion.planner import MotionPlanner, PlannerConfig, PlanningError
from act3d.sim.world.scene import Scene
from act3d.types import Keypose


@dataclass
class ExecutionResult:
    """Outcome of one keypose. ``reason`` (None on success): ``invalid_keypose``, ``ik_failed``,
    ``goal_in_collision``, ``no_path`` (planner failures) or ``tracking_error``.
    ``planner``: ``line``, ``joint_line``, ``rrt`` or ``none`` (no arm motion). Final errors in
    metres / radians, from the executed goal: the keypose's, or that moved back by ``backoff`` metres
    along the gripper's approach axis (``PlannerConfig.goal_backoff``). ``scene_changed``: set by
    :meth:`act3d.sim.env.SimEnv.step` (None from the executor alone)."""

    success: bool
    reason: str | None = None
    planner: str = "none"
    control_steps: int = 0
    position_error: float = float("nan")
    rotation_error: float = float("nan")
    backoff: float = 0.0
    scene_changed: bool | None = None


def backoff_distances(goal_backoff: float, step: float) -> list[float]:
    """Distances (metres) a colliding goal is retried at: ``step``, ``2 * step``, ... up to ``goal_backoff``
    (``goal_backoff`` itself last when it is not a multiple of ``step``); [] when ``goal_backoff`` is 0."""
    n = int(np.floor(goal_backoff / step + 1e-9))
    out = [step * (i + 1) for i in range(n)]
    if goal_backoff > 0 and (not out or goal_backoff - out[-1] > 1e-9):
        out.append(goal_backoff)
    return out


class KeyposeExecutor:
    """Executes :class:`Keypose` s on a :class:`Scene`. ``on_step(executor)`` runs after every
    control step (recording, success checks)."""

    def __init__(
        self, scene: Scene, planner_config: PlannerConfig | None = None,
        control_config: ControlConfig | None = None, seed: int = 0,
    ):
        self.scene = scene
        self.planner = MotionPlanner(scene, planner_config, seed=seed)
        self.controller = JointController(scene, control_config)
        self.gripper_open = True
        self.ignore_collisions = False
        self.on_step: Callable[[KeyposeExecutor], None] | None = None
        self.tracking_tol = (0.01, np.deg2rad(5.0))

    def reset(self, seed: int) -> None:
        """Call after the scene is reset: re-seed the planner, open the gripper, hold the arm."""
        self.planner.seed(seed)
        self.gripper_open = True
        self.ignore_collisions = False
        self.controller.q_hold = self.scene.arm_q()
        self.controller.set_gripper(True)

    def _step_done(self) -> None:
        if self.on_step is not None:
            self.on_step(self)

    def execute(self, keypose: Keypose) -> ExecutionResult:
        pos = np.asarray(keypose.position, dtype=np.float64).reshape(-1)
        quat = np.asarray(keypose.quat, dtype=np.float64).reshape(-1)
        if pos.shape != (3,) or quat.shape != (4,) or not np.all(np.isfinite(pos)) or not is_unit_quat(quat, 0.05):
            return ExecutionResult(False, "invalid_keypose")
        quat = quat_normalize(quat)
        self.ignore_collisions = bool(keypose.ignore_collisions)
        steps, planner, backoff = 0, "none", 0.0
        p0, q0 = self.scene.ee_pose()
        if np.linalg.norm(pos - p0) > 1e-3 or quat_angle(q0, quat) > np.deg2rad(0.5):
            try:
                path, planner, pos, backoff = self._plan(pos, quat)
            except PlanningError as err:
                return ExecutionResult(False, err.reason)
            cfg = self.controller.config
            vmax = cfg.contact_velocity if self.ignore_collisions else cfg.max_velocity
            steps += self.controller.track(TimedPath(path, vmax, cfg.max_acceleration), self._step_done)
        if bool(keypose.gripper_open) != self.gripper_open:
            self.gripper_open = bool(keypose.gripper_open)
            self.controller.actuate_gripper(self.gripper_open)
            self._step_done()
            steps += 1
        p, q = self.scene.ee_pose()
        perr, rerr = float(np.linalg.norm(p - pos)), float(quat_angle(q, quat))
        ok = perr < self.tracking_tol[0] and rerr < self.tracking_tol[1]
        return ExecutionResult(ok, None if ok else "tracking_error", planner, steps, perr, rerr, backoff)

    def _plan(self, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, str, np.ndarray, float]:
        """(joint path, planner method, executed goal position (3,) in metres, backoff in metres) to the
        pose, or to it moved back along the approach axis when the gripper collides there and
        ``goal_backoff`` allows; raises :class:`PlanningError` with the first attempt's reason when
        nothing plans."""
        cfg, held = self.planner.config, self.held_body()
        try:
            return (*self.planner.plan(pos, quat, self.ignore_collisions, held), pos, 0.0)
        except PlanningError as err:
            first = err
            if err.reason != "goal_in_collision":
                raise
        approach = quat_to_matrix(quat)[:, 2]
        for d in backoff_distances(cfg.goal_backoff, cfg.goal_backoff_step):
            goal = pos - d * approach
            try:
                return (*self.planner.plan(goal, quat, self.ignore_collisions, held), goal, d)
            except PlanningError as err:
                if err.reason != "goal_in_collision":
                    break  # backed off far enough to clear the collision, but no path or no IK: stop here
        raise first

    def held_body(self) -> int | None:
        """A free body pinched by both fingers (the gripper closed), else None."""
        if self.gripper_open:
            return None
        sc = self.scene
        m, d = sc.model, sc.data
        left = {m.body("gripper0_leftfinger").id, m.body("gripper0_finger_joint1_tip").id}
        right = {m.body("gripper0_rightfinger").id, m.body("gripper0_finger_joint2_tip").id}
        touching: dict[int, set[str]] = {}
        for c in d.contact[: d.ncon]:
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            for a, b in ((b1, b2), (b2, b1)):
                if a in left or a in right:
                    touching.setdefault(b, set()).add("l" if a in left else "r")
        for b, sides in touching.items():
            if len(sides) == 2 and m.body_jntnum[b] == 1 and m.jnt_type[m.body_jntadr[b]] == 0:
                return b
        return None
