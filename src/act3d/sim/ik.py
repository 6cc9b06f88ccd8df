"""Inverse kinematics of one site: mink's differential-IK quadratic program, built in plain numpy.

Each iteration solves, for the joint step ``dq`` (nv,),

    min  1/2 |W_f (J_f dq + e_f)|^2 + 1/2 w_p^2 |dq - (q_post - q)|^2 + 1/2 damping |dq|^2
    s.t. -gain (q - lower) <= dq <= gain (upper - q)          (limited joints)

with ``e_f = log(T_site^-1 T_target)`` the site's body-frame SE(3) error, ``J_f`` its Jacobian through
the SE(3) log (``-Jl^-1(e_f) J_body``), ``W_f = diag(position_cost x 3, orientation_cost x 3)``.
This is the problem ``mink.build_ik`` builds from a ``FrameTask``, a ``PostureTask`` and a
``ConfigurationLimit`` (mink 0.0.x; formulas of Sola et al., "A micro Lie theory", 2018), solved with
the same solver (quadprog); ``tests/test_sim_ik.py`` checks both against mink. mink builds it through
Python objects for every Lie-group operation (about 3 ms per iteration on a 2-core CPU, most of an
expert episode's time); here it is a few small numpy products.

Only hinge and slide joints (no free or ball joints), so configuration differences are subtractions.
"""

from __future__ import annotations

import mujoco
import numpy as np
from quadprog import solve_qp

from act3d.geometry import quat_to_matrix, quat_xyzw_to_wxyz

_EPS = np.finfo(np.float64).eps
_CONJUGATE = np.array([1.0, -1.0, -1.0, -1.0])
_EYE3 = np.eye(3)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _so3_log(wxyz: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a unit quaternion (w, x, y, z)."""
    w, v = wxyz[0], wxyz[1:]
    norm_sq = v @ v
    if norm_sq < _EPS:
        return (2.0 / w - 2.0 / 3.0 * norm_sq / w**3) * v
    norm = np.sqrt(norm_sq)
    if abs(w) < _EPS:
        return (np.pi if w > 0.0 else -np.pi) / norm * v
    return 2.0 * np.arctan2(-norm if w < 0 else norm, abs(w)) / norm * v


def _so3_left_jacobian_inverse(omega: np.ndarray) -> np.ndarray:
    theta = np.sqrt(omega @ omega)
    if theta < _EPS:
        t2 = theta**2
        a = (1.0 / 12.0) * (1.0 + t2 / 60.0 * (1.0 + t2 / 42.0 * (1.0 + t2 / 40.0)))
    else:
        a = (1.0 / theta**2) * (1.0 - (theta * np.sin(theta) / (2.0 * (1.0 - np.cos(theta)))))
    s = _skew(omega)
    return _EYE3 - 0.5 * s + a * (s @ s)


def _se3_q(xi: np.ndarray) -> np.ndarray:
    """The coupling block Q (3, 3) of SE(3)'s left Jacobian at the twist ``xi`` = (v, omega)."""
    theta_sq = xi[3:] @ xi[3:]
    if theta_sq < _EPS:
        b = 1.0 / 6.0 + theta_sq / 120.0
        c = -1.0 / 24.0 + theta_sq / 720.0
        d = -1.0 / 60.0
    else:
        theta = np.sqrt(theta_sq)
        s, co = np.sin(theta), np.cos(theta)
        b = (theta - s) / (theta_sq * theta)
        c = (1.0 - theta_sq / 2.0 - co) / (theta_sq * theta_sq)
        d = (2.0 * theta - 3.0 * s + theta * co) / (2.0 * theta_sq * theta_sq * theta)
    V, W = _skew(xi[:3]), _skew(xi[3:])
    VW = V @ W
    WV = VW.T
    WVW = WV @ W
    VWW = VW @ W
    return 0.5 * V + b * (WV + VW + WVW) - c * (VWW - VWW.T - 3 * WVW) + d * (WVW @ W + W @ WVW)


def _se3_left_jacobian_inverse(xi: np.ndarray) -> np.ndarray:
    if xi[3:] @ xi[3:] < _EPS:
        return np.eye(6)
    j_inv = _so3_left_jacobian_inverse(xi[3:])
    out = np.zeros((6, 6))
    out[:3, :3] = out[3:, 3:] = j_inv
    out[:3, 3:] = -j_inv @ _se3_q(xi) @ j_inv
    return out


def _se3_log(rotation_wxyz: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Twist (6,) = (v, omega) of the rigid transform (rotation quaternion, translation)."""
    omega = _so3_log(rotation_wxyz)
    theta_sq = omega @ omega
    s = _skew(omega)
    s2 = s @ s
    if theta_sq < _EPS:
        v_inv = _EYE3 - 0.5 * s + s2 / 12.0
    else:
        half = 0.5 * np.sqrt(theta_sq)
        v_inv = _EYE3 - 0.5 * s + (1.0 - 2.0 * half * np.cos(half) / (2.0 * np.sin(half))) / theta_sq * s2
    return np.concatenate([v_inv @ translation, omega])


class SiteIK:
    """Iterative IK of ``site`` on ``model`` (its own ``MjData``): :meth:`solve` from a start
    configuration q (nq,) to a target pose, within the joint limits."""

    def __init__(self, model: mujoco.MjModel, site: str, position_cost: float = 1.0, orientation_cost: float = 0.5,
                 posture_cost: float = 1e-3, damping: float = 1e-4, limit_gain: float = 0.95):
        bad = [j for j in range(model.njnt) if model.jnt_type[j] not in (mujoco.mjtJoint.mjJNT_HINGE,
                                                                         mujoco.mjtJoint.mjJNT_SLIDE)]
        if bad:
            raise ValueError(f"SiteIK needs hinge and slide joints only; joints {bad} are not")
        self.model = model
        self.data = mujoco.MjData(model)
        self.site = model.site(site).id
        self.weights = np.array([position_cost] * 3 + [orientation_cost] * 3)
        self.posture_sq = posture_cost**2
        self.damping = damping
        self.gain = limit_gain
        limited = model.jnt_limited.astype(bool)
        self._limited_dof = model.jnt_dofadr[limited]
        self._lower = model.jnt_range[limited, 0]
        self._upper = model.jnt_range[limited, 1]
        self._limited_qpos = model.jnt_qposadr[limited]
        n = model.nv
        # quadprog's form: C^T dq >= b, with C = -[P; -P]^T for the projection P onto the limited dofs
        proj = np.eye(n)[self._limited_dof]
        self._C = -np.vstack([proj, -proj]).T
        self._diag = np.diag_indices(n)
        self._jacp = np.zeros((3, n))
        self._jacr = np.zeros((3, n))
        self._quat = np.zeros(4)

    def set_configuration(self, q: np.ndarray) -> None:
        """Forward kinematics at q (nq,): the site's pose and Jacobian follow."""
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def site_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and rotation matrix (3, 3) of the site at the last configuration."""
        return self.data.site_xpos[self.site], self.data.site_xmat[self.site].reshape(3, 3)

    def qp(self, position: np.ndarray, target_wxyz: np.ndarray, q_posture: np.ndarray):
        """The QP at the configuration last given to :meth:`set_configuration`, in quadprog's form:
        minimise 1/2 dq^T H dq + c^T dq subject to C^T dq >= b. Returns (H (nv, nv), c (nv,), C, b)."""
        q = self.data.qpos
        p, R = self.site_pose()
        mujoco.mju_mat2Quat(self._quat, R.ravel())
        err_quat = np.zeros(4)
        mujoco.mju_mulQuat(err_quat, self._quat * _CONJUGATE, target_wxyz)
        error = _se3_log(err_quat, R.T @ (position - p))  # (6,) body twist, site -> target
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site)
        jac_body = np.vstack([R.T @ self._jacp, R.T @ self._jacr])
        wj = self.weights[:, None] * (-_se3_left_jacobian_inverse(error) @ jac_body)
        H = wj.T @ wj
        H[self._diag] += self.posture_sq + self.damping
        c = (self.weights * error) @ wj + self.posture_sq * (q - q_posture)
        qd = q[self._limited_qpos]
        b = -np.concatenate([self.gain * (self._upper - qd), self.gain * (qd - self._lower)])
        return H, c, self._C, b

    def solve(self, q0: np.ndarray, position: np.ndarray, quat_xyzw: np.ndarray, iterations: int,
              position_tol: float, rotation_tol: float) -> np.ndarray | None:
        """Configuration (nq,) putting the site within ``position_tol`` metres and ``rotation_tol``
        radians of the pose (position (3,), quaternion (4,) xyzw), from ``q0`` (nq,) clipped to the joint
        limits, which is also the posture target; None when not converged in ``iterations`` steps."""
        position = np.asarray(position, dtype=np.float64)
        quat_xyzw = np.asarray(quat_xyzw, dtype=np.float64)
        target_wxyz = quat_xyzw_to_wxyz(quat_xyzw)
        R_target = quat_to_matrix(quat_xyzw)
        q = np.array(q0, dtype=np.float64)
        # MuJoCo's soft limits let a joint (a pressed finger) sit a hair outside them; the QP's limit
        # constraints would then be infeasible
        q[self._limited_qpos] = np.clip(q[self._limited_qpos], self._lower, self._upper)
        q_posture = q.copy()
        self.set_configuration(q)
        for _ in range(iterations):
            H, c, C, b = self.qp(position, target_wxyz, q_posture)
            try:
                dq = solve_qp(H, -c, C, b, 0)[0]
            except ValueError:  # inconsistent constraints: the start lies outside the limits
                return None
            q = q + dq
            self.set_configuration(q)
            p, R = self.site_pose()
            pos_err = np.linalg.norm(p - position)
            rot_err = np.arccos(np.clip((np.trace(R_target.T @ R) - 1) / 2, -1, 1))
            if pos_err < position_tol and rot_err < rotation_tol:
                return q
        return None
