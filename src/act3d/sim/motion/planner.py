"""Motion planning for the Panda: inverse kinematics on the grip site (:mod:`act3d.sim.motion.ik`, mink's QP),
a straight-line path first, otherwise OMPL's RRTConnect in 7-D joint space, both checked for
collisions with MuJoCo on a scratch ``MjData``.

Collision rule: a configuration is invalid when a robot geom (or an object held in the gripper)
penetrates something by more than ``penetration_tol`` metres, except (a) contacts inside the gripper,
(b) geom pairs already touching at the start of the motion (resting / grasp contacts), and
(c) with ``ignore_collisions``, any contact of the gripper or the held object.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from act3d.errors import Act3DError, ConfigError
from act3d.geometry import quat_angle
from act3d.sim.motion.ik import SiteIK
from act3d.sim.world.scene import ARM_JOINTS, FINGER_JOINTS, GRIP_SITE, HOME_QPOS, Scene, joint_ids, robot_model


class PlanningError(Act3DError):
    """A target that cannot be reached or planned to; ``reason`` is a short machine-readable tag."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass
class PlannerConfig:
    """Tolerances (metres / radians), budgets and resolutions.

    ``goal_backoff`` (metres, 0 = off) is an executor option, off by default everywhere: when the gripper
    collides at a keypose's goal (``goal_in_collision``), :class:`~act3d.sim.motion.executor.KeyposeExecutor`
    retries the goal moved back along the gripper's approach axis (its z axis, away from the fingertips)
    in steps of ``goal_backoff_step`` up to ``goal_backoff``, and executes the first that plans. It is meant
    for a policy's predictions a few millimetres inside an object (demos are recorded with it off)."""

    ik_position_tol: float = 1e-3
    ik_rotation_tol: float = 1e-2
    ik_iterations: int = 150
    ik_random_seeds: int = 10
    posture_cost: float = 1e-3
    line_step: float = 0.01  # Cartesian metres between straight-line IK waypoints
    line_rot_step: float = 0.08  # radians between straight-line IK waypoints
    max_joint_jump: float = 0.25  # radians between consecutive straight-line waypoints
    check_step: float = 0.02  # radians between collision checks along a joint-space segment
    penetration_tol: float = 1e-3
    # a gripper contact this much deeper than penetration_tol at one IK solution collides at every other
    # (solutions differ by < 2 * ik_position_tol + 2 * ik_rotation_tol * 0.15 m at the gripper's geoms)
    gripper_margin: float = 5e-3
    # RRTConnect's budget, in collision checks rather than seconds, so that a plan does not depend on
    # the machine's speed or load (4,000 checks take about 3 s on a 2-core CPU, 700-1,600 checks/s)
    rrt_max_checks: int = 4000
    rrt_range: float = 0.5
    limit_margin: float = 0.03  # radians kept clear of the joint limits (MuJoCo's limits are soft)
    preferred_clearance: float = 0.15  # radians: IK goals closer to a joint limit rank last
    line_clearance: float = 0.03  # radians: a straight line coming closer to a joint limit is rejected
    goal_backoff: float = 0.0
    goal_backoff_step: float = 0.0025

    def __post_init__(self):
        if not (np.isfinite(self.goal_backoff) and self.goal_backoff >= 0):
            raise ConfigError(f"goal_backoff: must be >= 0 metres (0 = off), got {self.goal_backoff}")
        if not (np.isfinite(self.goal_backoff_step) and self.goal_backoff_step > 0):
            raise ConfigError(f"goal_backoff_step: must be > 0 metres, got {self.goal_backoff_step}")


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - t) * th) * q0 + np.sin(t * th) * q1) / np.sin(th)


class MotionPlanner:
    """Plans joint paths (N, 7) for :class:`Scene`'s arm. Deterministic given ``seed``."""

    def __init__(self, scene: Scene, config: PlannerConfig | None = None, seed: int = 0):
        self.scene = scene
        self.config = config or PlannerConfig()
        self.rng = np.random.default_rng(seed)
        self._scratch = mujoco.MjData(scene.model)
        # IK runs on the robot alone (the scene without its objects): the objects' joints only added
        # decoupled, motionless variables to every QP, and most of its cost
        ik_model = robot_model()
        self._ik = SiteIK(ik_model, GRIP_SITE, position_cost=1.0, orientation_cost=0.5,
                          posture_cost=self.config.posture_cost, damping=1e-4)
        order = ik_model.jnt_qposadr[joint_ids(ik_model, (*ARM_JOINTS, *FINGER_JOINTS))]  # arm's 7, fingers'
        self._ik_arm, self._ik_fingers = order[: len(ARM_JOINTS)], order[len(ARM_JOINTS):]
        if ik_model.nq != len(order):
            raise RuntimeError(f"the robot model has {ik_model.nq} joint coordinates, expected the arm's and fingers'")
        self._robot = set(scene.robot_geoms.tolist())
        self._gripper = set(scene.gripper_geoms.tolist())
        self._held: tuple[int, np.ndarray] | None = None  # (free joint qpos address, T_hand_object)
        self._held_geoms: set[int] = set()
        self._allowed: set[tuple[int, int]] = set()
        self._ignore = False

    def seed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    # -- inverse kinematics ---------------------------------------------------------------------
    def ik(self, position: np.ndarray, quat_xyzw: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        """Joint angles (7,) putting the grip site at the pose, or None if not converged."""
        cfg, sc = self.config, self.scene
        q = np.empty(len(self._ik_arm) + len(self._ik_fingers))
        q[self._ik_arm] = q_seed
        q[self._ik_fingers] = sc.data.qpos[sc.finger_qpos]
        qa = self._ik.solve(q, position, quat_xyzw, cfg.ik_iterations, cfg.ik_position_tol, cfg.ik_rotation_tol)
        if qa is None:
            return None
        qa = qa[self._ik_arm]
        lo, hi = sc.arm_limits[:, 0] + cfg.limit_margin / 2, sc.arm_limits[:, 1] - cfg.limit_margin / 2
        return qa if np.all(qa >= lo) and np.all(qa <= hi) else None

    def ik_candidates(self, position, quat_xyzw, q_current) -> list[np.ndarray]:
        """IK solutions from the current configuration, home and random seeds (a second, larger
        batch of random seeds only when the first finds nothing), best first: clear of the joint
        limits, then nearest to ``q_current``.

        Raises :class:`PlanningError` ``goal_in_collision`` at the first solution whose gripper is
        blocked (:meth:`gripper_blocked`; call :meth:`prepare` first): every solution would collide.
        The random seeds of a batch are drawn before it runs, so stopping early leaves the generator
        where the full search would have.
        """
        lo, hi = self.scene.arm_limits[:, 0], self.scene.arm_limits[:, 1]
        n = self.config.ik_random_seeds
        sols: list[np.ndarray] = []
        for seeds in ([q_current, HOME_QPOS] + [self.rng.uniform(lo, hi) for _ in range(n)],
                      [self.rng.uniform(lo, hi) for _ in range(2 * n)]):
            for s in seeds:
                q = self.ik(position, quat_xyzw, s)
                if q is not None and not sols and self.gripper_blocked(q):
                    raise PlanningError("goal_in_collision", "the gripper collides at the goal pose")
                if q is not None and not any(np.max(np.abs(q - o)) < 1e-2 for o in sols):
                    sols.append(q)
            if sols:
                break
        return sorted(sols, key=lambda q: (self.clearance(q) < self.config.preferred_clearance,
                                           float(np.max(np.abs(q - q_current)))))

    def clearance(self, q: np.ndarray) -> float:
        """Smallest distance (radians) of arm configuration ``q`` to a joint limit."""
        lim = self.scene.arm_limits
        return float(np.min(np.minimum(q - lim[:, 0], lim[:, 1] - q)))

    # -- collision checking ---------------------------------------------------------------------
    def _contacts(self, q: np.ndarray, depth: float | None = None) -> set[tuple[int, int]]:
        """Geom pairs (robot or held object first) penetrating at arm configuration ``q`` by more than
        ``depth`` metres (default ``penetration_tol``)."""
        m, d, sc = self.scene.model, self._scratch, self.scene
        d.qpos[sc.arm_qpos] = q
        if self._held is not None:
            mujoco.mj_kinematics(m, d)
            adr, T_ho = self._held
            hand = sc.model.body("gripper0_right_gripper").id
            T_wh = np.eye(4)
            T_wh[:3, :3] = d.xmat[hand].reshape(3, 3)
            T_wh[:3, 3] = d.xpos[hand]
            T = T_wh @ T_ho
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, T[:3, :3].reshape(-1))
            d.qpos[adr:adr + 3] = T[:3, 3]
            d.qpos[adr + 3:adr + 7] = quat
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        mover = self._robot | self._held_geoms
        out = set()
        depth = self.config.penetration_tol if depth is None else depth
        for c in d.contact[: d.ncon]:
            if c.dist > -depth:
                continue
            g1, g2 = int(c.geom1), int(c.geom2)
            if g2 in mover and g1 not in mover:
                g1, g2 = g2, g1
            if g1 not in mover:
                continue  # the environment touching itself
            grip = self._gripper | self._held_geoms
            if g1 in grip and g2 in grip:
                continue
            if self._ignore and g1 in grip:
                continue
            out.add((g1, g2))
        return out

    def valid(self, q: np.ndarray) -> bool:
        """True when arm configuration ``q`` (7,) is within limits and collision-free."""
        lo, hi = self.scene.arm_limits[:, 0], self.scene.arm_limits[:, 1]
        if np.any(q < lo - 1e-6) or np.any(q > hi + 1e-6):
            return False
        return not (self._contacts(q) - self._allowed)

    def gripper_blocked(self, q: np.ndarray) -> bool:
        """True when, at arm configuration ``q``, the gripper or the held object penetrates something by
        more than ``penetration_tol + gripper_margin`` (a contact not present at the start, and not
        ignored): every configuration putting the grip site at the same pose then collides."""
        grip = self._gripper | self._held_geoms
        deep = self._contacts(q, self.config.penetration_tol + self.config.gripper_margin) - self._allowed
        return any(g1 in grip for g1, _ in deep)

    def segment_valid(self, qa: np.ndarray, qb: np.ndarray) -> bool:
        n = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / self.config.check_step)))
        return all(self.valid(qa + (qb - qa) * (i / n)) for i in range(1, n + 1))

    def prepare(self, ignore_collisions: bool, held_body: int | None) -> None:
        """Snapshot the world, attach a held object, and allow the contacts present at the start."""
        sc = self.scene
        self._scratch.qpos[:] = sc.data.qpos
        self._scratch.qvel[:] = 0
        self._ignore = ignore_collisions
        self._held, self._held_geoms = None, set()
        if held_body is not None:
            jnt = sc.model.body_jntadr[held_body]
            hand = sc.data.body("gripper0_right_gripper")
            obj = sc.data.xpos[held_body], sc.data.xmat[held_body].reshape(3, 3)
            T_wh, T_wo = np.eye(4), np.eye(4)
            T_wh[:3, :3], T_wh[:3, 3] = hand.xmat.reshape(3, 3), hand.xpos
            T_wo[:3, :3], T_wo[:3, 3] = obj[1], obj[0]
            self._held = (int(sc.model.jnt_qposadr[jnt]), np.linalg.inv(T_wh) @ T_wo)
            self._held_geoms = {g for g in range(sc.model.ngeom) if sc.model.geom_bodyid[g] == held_body}
        self._allowed = set()
        self._allowed = self._contacts(sc.arm_q())

    # -- paths ----------------------------------------------------------------------------------
    def straight_line(self, position, quat_xyzw, q_start) -> np.ndarray | None:
        """Cartesian straight line (linear position, slerped orientation) as joint waypoints, or None."""
        cfg = self.config
        p0, q0 = self.scene.ee_pose()
        dist = float(np.linalg.norm(np.asarray(position) - p0))
        ang = float(quat_angle(q0, quat_xyzw))
        n = max(1, int(np.ceil(max(dist / cfg.line_step, ang / cfg.line_rot_step))))
        path, q = [q_start], q_start
        quat_xyzw = np.asarray(quat_xyzw, dtype=np.float64)
        for i in range(1, n + 1):
            t = i / n
            qi = self.ik(p0 + t * (np.asarray(position) - p0), _slerp(q0, quat_xyzw, t), q)
            if qi is None or np.max(np.abs(qi - q)) > cfg.max_joint_jump or not self.segment_valid(q, qi):
                return None
            if not self._ignore and self.clearance(qi) < cfg.line_clearance:
                # heading into a joint limit: a goal from several IK seeds does better. Not for a contact
                # move (ignore_collisions): the line is its path, and a joint-space detour that ignores
                # the gripper's contacts sweeps through what it touches (IK keeps limit_margin / 2).
                return None
            path.append(qi)
            q = qi
        return np.array(path)

    def rrt_connect(self, q_start: np.ndarray, q_goal: np.ndarray) -> np.ndarray | None:
        """OMPL RRTConnect in joint space, then deterministic shortcutting; (N, 7) or None."""
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        # Re-seeding per call makes every plan reproducible (OMPL complains that sampling already
        # started, but new planners do draw from the re-seeded generator): silence it.
        ou.setLogLevel(ou.LOG_NONE)
        ou.RNG.setSeed(int(self.rng.integers(1, 2**31 - 1)))
        space = ob.RealVectorStateSpace(7)
        bounds = ob.RealVectorBounds(7)
        for i, (lo, hi) in enumerate(self.scene.arm_limits):
            bounds.setLow(i, float(lo))
            bounds.setHigh(i, float(hi))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        checks = 0

        def valid(state) -> bool:
            nonlocal checks
            checks += 1
            return self.valid(np.array([state[i] for i in range(7)]))

        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(self.config.check_step / space.getMaximumExtent())
        start, goal = space.allocState(), space.allocState()
        for i in range(7):
            start[i], goal[i] = float(q_start[i]), float(q_goal[i])
        ss.setStartAndGoalStates(start, goal)
        planner = og.RRTConnect(si)
        planner.setRange(self.config.rrt_range)
        ss.setPlanner(planner)
        budget = ob.PlannerTerminationCondition(lambda: checks >= self.config.rrt_max_checks)
        if not ss.solve(budget) or not ss.haveExactSolutionPath():
            return None
        states = ss.getSolutionPath().getStates()
        path = np.array([[s[i] for i in range(7)] for s in states])
        return self.shortcut(path)

    def shortcut(self, path: np.ndarray) -> np.ndarray:
        """Greedy shortcutting: from each waypoint jump to the farthest one reachable in a line."""
        out, i = [path[0]], 0
        while i < len(path) - 1:
            j = len(path) - 1
            while j > i + 1 and not self.segment_valid(path[i], path[j]):
                j -= 1
            out.append(path[j])
            i = j
        return np.array(out)

    def plan(
        self, position: np.ndarray, quat_xyzw: np.ndarray, ignore_collisions: bool = False,
        held_body: int | None = None,
    ) -> tuple[np.ndarray, str]:
        """Joint path (N, 7) from the current configuration to the grip-site pose, and the method
        that found it: ``line`` (Cartesian straight line), ``joint_line`` (straight in joint space to
        an IK goal) or ``rrt``.

        Raises :class:`PlanningError` with reason ``ik_failed`` (unreachable), ``goal_in_collision``
        or ``no_path``.
        """
        self.prepare(ignore_collisions, held_body)
        q_start = self.scene.arm_q()
        line = self.straight_line(position, quat_xyzw, q_start)
        if line is not None:
            return line, "line"
        goals = self.ik_candidates(position, quat_xyzw, q_start)
        if not goals:
            raise PlanningError("ik_failed", f"no IK solution for position {np.round(position, 3).tolist()}")
        goals = [g for g in goals if self.valid(g)]
        if not goals:
            raise PlanningError("goal_in_collision", "every IK solution collides")
        for g in goals[:3]:
            if self.segment_valid(q_start, g):
                return np.array([q_start, g]), "joint_line"
            path = self.rrt_connect(q_start, g)
            if path is not None:
                return path, "rrt"
        raise PlanningError("no_path", "RRTConnect found no collision-free path")
