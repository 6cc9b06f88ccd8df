"""Joint-position tracking for the Panda: a time-parameterised joint path followed by a
computed-torque PD controller (gravity and Coriolis compensated, mass-matrix scaled) at the
simulator rate, plus the gripper's position actuators.

A path is timed with a trapezoidal speed profile on its max-norm arc length, so the arm moves
continuously through intermediate waypoints and comes to rest only at the end (the keypose rule
looks for rest).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from act3d.sim.world.scene import FINGER_CLOSED, FINGER_OPEN, Scene


@dataclass
class ControlConfig:
    """Control rate (s), joint speed (rad/s) and acceleration (rad/s^2) limits, PD gains."""

    control_dt: float = 0.05
    max_velocity: float = 1.0
    contact_velocity: float = 0.3  # for motions allowed to touch things (ignore_collisions)
    max_acceleration: float = 4.0
    kp: float = 400.0
    kd: float = 40.0
    settle_tol: float = 2e-3  # rad
    max_settle_steps: int = 10
    gripper_min_time: float = 0.15
    gripper_max_time: float = 1.2


class TimedPath:
    """Piecewise-linear joint path (N, 7) with a trapezoidal speed profile on s = max-norm arc length."""

    def __init__(self, waypoints: np.ndarray, vmax: float, amax: float):
        self.w = np.asarray(waypoints, dtype=np.float64)
        seg = np.max(np.abs(np.diff(self.w, axis=0)), axis=1) if len(self.w) > 1 else np.zeros(0)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        L = float(self.s[-1])
        self.length = L
        ta = vmax / amax
        if L < vmax * ta:  # triangular profile
            ta = np.sqrt(L / amax)
            vmax = amax * ta
        self.vmax, self.amax, self.ta = vmax, amax, ta
        self.duration = 0.0 if L == 0 else 2 * ta + (L - vmax * ta) / vmax

    def _profile(self, t: float) -> tuple[float, float, float]:
        T, ta, v, a = self.duration, self.ta, self.vmax, self.amax
        if t <= 0 or T == 0:
            return 0.0, 0.0, 0.0
        if t >= T:
            return self.length, 0.0, 0.0
        if t < ta:
            return 0.5 * a * t * t, a * t, a
        if t > T - ta:
            r = T - t
            return self.length - 0.5 * a * r * r, a * r, -a
        return 0.5 * a * ta * ta + v * (t - ta), v, 0.0

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference position, velocity, acceleration (7,) at time t (seconds)."""
        s, sd, sdd = self._profile(t)
        if len(self.w) == 1 or self.length == 0:
            return self.w[-1].copy(), np.zeros(7), np.zeros(7)
        k = int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.w) - 2))
        ds = self.s[k + 1] - self.s[k]
        direction = (self.w[k + 1] - self.w[k]) / ds if ds > 0 else np.zeros(7)
        q = self.w[k] + direction * (s - self.s[k])
        return q, direction * sd, direction * sdd


class JointController:
    """Drives the arm's torque motors towards a joint reference; the fingers by position actuators."""

    def __init__(self, scene: Scene, config: ControlConfig | None = None):
        self.scene = scene
        self.config = config or ControlConfig()
        m = scene.model
        self.substeps = max(1, int(round(self.config.control_dt / m.opt.timestep)))
        self._M = np.zeros((m.nv, m.nv))
        self._ctrl_lo = m.actuator_ctrlrange[scene.arm_actuators, 0]
        self._ctrl_hi = m.actuator_ctrlrange[scene.arm_actuators, 1]
        self.q_hold = scene.arm_q()

    def set_gripper(self, open_: bool) -> None:
        self.scene.data.ctrl[self.scene.finger_actuators] = FINGER_OPEN if open_ else FINGER_CLOSED

    def substep(self, q_ref: np.ndarray, qd_ref: np.ndarray, qdd_ref: np.ndarray) -> None:
        sc, cfg = self.scene, self.config
        m, d = sc.model, sc.data
        mujoco.mj_fullM(m, self._M, d.qM)
        dof = sc.arm_dof
        acc = qdd_ref + cfg.kp * (q_ref - d.qpos[sc.arm_qpos]) + cfg.kd * (qd_ref - d.qvel[dof])
        tau = self._M[np.ix_(dof, dof)] @ acc + d.qfrc_bias[dof]
        d.ctrl[sc.arm_actuators] = np.clip(tau, self._ctrl_lo, self._ctrl_hi)
        mujoco.mj_step(m, d)

    def hold_step(self) -> None:
        """One control period holding the last reference."""
        zero = np.zeros(7)
        for _ in range(self.substeps):
            self.substep(self.q_hold, zero, zero)

    def track(self, path: TimedPath, on_step) -> int:
        """Follow ``path``; calls ``on_step()`` after every control period; returns periods used."""
        cfg = self.config
        n = int(np.ceil(path.duration / cfg.control_dt)) if path.duration > 0 else 0
        dt = self.scene.model.opt.timestep
        t = 0.0
        for _ in range(n):
            for _ in range(self.substeps):
                t += dt
                self.substep(*path.sample(t))
            on_step()
        self.q_hold = path.w[-1].copy()
        steps = n
        for _ in range(cfg.max_settle_steps):
            self.hold_step()
            on_step()
            steps += 1
            if np.max(np.abs(self.scene.arm_q() - self.q_hold)) < cfg.settle_tol:
                break
        return steps

    def actuate_gripper(self, open_: bool) -> None:
        """Open or close the fingers, holding the arm, until they stop (one macro control step)."""
        cfg, sc = self.config, self.scene
        self.set_gripper(open_)
        zero = np.zeros(7)
        t, dt = 0.0, sc.model.opt.timestep
        while t < cfg.gripper_max_time:
            self.substep(self.q_hold, zero, zero)
            t += dt
            if t >= cfg.gripper_min_time and np.all(np.abs(sc.data.qvel[sc.finger_dof]) < 2e-3):
                break
