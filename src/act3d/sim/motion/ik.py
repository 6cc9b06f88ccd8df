"""Inverse kinematics of one site: mink's differential-IK quadratic program, built by one compiled kernel.

Each iteration solves, for the joint step ``dq`` (nv,),

    min  1/2 |W_f (J_f dq + e_f)|^2 + 1/2 w_p^2 |dq - (q_post - q)|^2 + 1/2 damping |dq|^2
    s.t. -gain (q - lower) <= dq <= gain (upper - q)          (limited joints)

with ``e_f = log(T_site^-1 T_target)`` the site's body-frame SE(3) error, ``J_f`` its Jacobian through
the SE(3) log (``-Jl^-1(e_f) J_body``), ``W_f = diag(position_cost x 3, orientation_cost x 3)``.
This is the problem ``mink.build_ik`` builds from a ``FrameTask``, a ``PostureTask`` and a
``ConfigurationLimit`` (mink 0.0.x; formulas of Sola et al., "A micro Lie theory", 2018), solved with
the same solver (quadprog); ``tests/test_sim_ik.py`` checks both against mink. mink builds it through
Python objects for every Lie-group operation (about 3 ms per iteration on a 2-core CPU). Here the
SE(3) log, its Jacobian, the QP's matrices and the convergence test are one numba-compiled function
(:func:`_qp_terms`, compiled once and cached on disk), so an iteration is MuJoCo's kinematics, that
function and quadprog.

Only hinge and slide joints (no free or ball joints), so configuration differences are subtractions.
"""

from __future__ import annotations

import math

import mujoco
import numba
import numpy as np
from quadprog import solve_qp

from act3d.geometry import quat_to_matrix, quat_wxyz_to_xyzw, quat_xyzw_to_wxyz

_EPS = float(np.finfo(np.float64).eps)


@numba.njit(cache=True)
def _skew(v0: float, v1: float, v2: float) -> np.ndarray:
    s = np.zeros((3, 3))
    s[0, 1] = -v2
    s[0, 2] = v1
    s[1, 0] = v2
    s[1, 2] = -v0
    s[2, 0] = -v1
    s[2, 1] = v0
    return s


@numba.njit(cache=True)
def _so3_log(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation vector (3,) of the unit quaternion (w, x, y, z)."""
    v = np.array([x, y, z])
    norm_sq = x * x + y * y + z * z
    if norm_sq < _EPS:
        return (2.0 / w - 2.0 / 3.0 * norm_sq / w**3) * v
    norm = math.sqrt(norm_sq)
    if abs(w) < _EPS:
        return (math.pi if w > 0.0 else -math.pi) / norm * v
    return 2.0 * math.atan2(-norm if w < 0 else norm, abs(w)) / norm * v


@numba.njit(cache=True)
def _se3_q(v: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """The coupling block Q (3, 3) of SE(3)'s left Jacobian at the twist (v (3,), omega (3,))."""
    theta_sq = omega @ omega
    if theta_sq < _EPS:
        b = 1.0 / 6.0 + theta_sq / 120.0
        c = -1.0 / 24.0 + theta_sq / 720.0
        d = -1.0 / 60.0
    else:
        theta = math.sqrt(theta_sq)
        s, co = math.sin(theta), math.cos(theta)
        b = (theta - s) / (theta_sq * theta)
        c = (1.0 - theta_sq / 2.0 - co) / (theta_sq * theta_sq)
        d = (2.0 * theta - 3.0 * s + theta * co) / (2.0 * theta_sq * theta_sq * theta)
    V, W = _skew(v[0], v[1], v[2]), _skew(omega[0], omega[1], omega[2])
    VW = V @ W
    WV = VW.T
    WVW = WV @ W
    VWW = VW @ W
    return 0.5 * V + b * (WV + VW + WVW) - c * (VWW - VWW.T - 3 * WVW) + d * (WVW @ W + W @ WVW)


@numba.njit(cache=True)
def _qp_terms(site_pos, site_mat, err_quat, target_pos, target_mat, jacp, jacr, weights, q, q_posture,
              posture_sq, damping, limited_qpos, lower, upper, gain, H, c, b):
    """The QP at the site pose (position (3,), row-major rotation (9,)) and Jacobians (3, nv) x 2, into
    ``H`` (nv, nv), ``c`` (nv,) and ``b`` (2 x limited,); ``err_quat`` (4,) wxyz is the rotation from
    the site to the target. Returns the site's distance to the target: (metres, radians)."""
    R = site_mat.reshape(3, 3)
    omega = _so3_log(err_quat[0], err_quat[1], err_quat[2], err_quat[3])
    theta_sq = omega @ omega
    S = _skew(omega[0], omega[1], omega[2])
    S2 = S @ S
    eye = np.eye(3)
    if theta_sq < _EPS:
        v_inv = eye - 0.5 * S + S2 / 12.0
    else:
        half = 0.5 * math.sqrt(theta_sq)
        v_inv = eye - 0.5 * S + (1.0 - 2.0 * half * math.cos(half) / (2.0 * math.sin(half))) / theta_sq * S2
    v = v_inv @ (R.T @ (target_pos - site_pos))  # the error twist (v, omega): site -> target, body frame
    n = q.shape[0]
    jac_body = np.empty((6, n))
    jac_body[:3] = R.T @ jacp
    jac_body[3:] = R.T @ jacr
    if theta_sq < _EPS:  # Jl^-1 of SE(3) is the identity there
        jl_jac = jac_body
    else:
        theta = math.sqrt(theta_sq)
        a = (1.0 / theta**2) * (1.0 - (theta * math.sin(theta) / (2.0 * (1.0 - math.cos(theta)))))
        j_inv = eye - 0.5 * S + a * S2
        jl_inv = np.zeros((6, 6))
        jl_inv[:3, :3] = j_inv
        jl_inv[3:, 3:] = j_inv
        jl_inv[:3, 3:] = -j_inv @ _se3_q(v, omega) @ j_inv
        jl_jac = jl_inv @ jac_body
    error = np.empty(6)
    error[:3] = v
    error[3:] = omega
    wj = np.empty((6, n))
    for i in range(6):
        wj[i] = weights[i] * -jl_jac[i]
    H[:] = wj.T @ wj
    for i in range(n):
        H[i, i] += posture_sq + damping
    c[:] = (weights * error) @ wj + posture_sq * (q - q_posture)
    m = limited_qpos.shape[0]
    for k in range(m):
        qd = q[limited_qpos[k]]
        b[k] = -(gain * (upper[k] - qd))
        b[m + k] = -(gain * (qd - lower[k]))
    d = site_pos - target_pos
    cos_angle = (np.trace(target_mat.T @ R) - 1) / 2
    return math.sqrt(d @ d), math.acos(min(max(cos_angle, -1.0), 1.0))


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
        self._lower = model.jnt_range[limited, 0].copy()
        self._upper = model.jnt_range[limited, 1].copy()
        self._limited_qpos = model.jnt_qposadr[limited].astype(np.int64)
        n = model.nv
        # quadprog's form: C^T dq >= b, with C = -[P; -P]^T for the projection P onto the limited dofs
        proj = np.eye(n)[model.jnt_dofadr[limited]]
        self._C = -np.vstack([proj, -proj]).T
        self._jacp = np.zeros((3, n))
        self._jacr = np.zeros((3, n))
        self._quat = np.zeros(4)
        self._err_quat = np.zeros(4)

    def set_configuration(self, q: np.ndarray) -> None:
        """Forward kinematics at q (nq,): the site's pose and Jacobian follow."""
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def site_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and rotation matrix (3, 3) of the site at the last configuration."""
        return self.data.site_xpos[self.site], self.data.site_xmat[self.site].reshape(3, 3)

    def _fill_qp(self, position, target_wxyz, target_mat, q_posture, H, c, b) -> tuple[float, float]:
        """:func:`_qp_terms` at the configuration last given to :meth:`set_configuration`."""
        d = self.data
        site_mat = d.site_xmat[self.site]
        mujoco.mju_mat2Quat(self._quat, site_mat)
        mujoco.mju_negQuat(self._quat, self._quat)
        mujoco.mju_mulQuat(self._err_quat, self._quat, target_wxyz)
        mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, self.site)
        return _qp_terms(d.site_xpos[self.site], site_mat, self._err_quat, position, target_mat, self._jacp,
                         self._jacr, self.weights, d.qpos, q_posture, self.posture_sq, self.damping,
                         self._limited_qpos, self._lower, self._upper, self.gain, H, c, b)

    def qp(self, position: np.ndarray, target_wxyz: np.ndarray, q_posture: np.ndarray):
        """The QP at the configuration last given to :meth:`set_configuration`, in quadprog's form:
        minimise 1/2 dq^T H dq + c^T dq subject to C^T dq >= b. Returns (H (nv, nv), c (nv,), C, b)."""
        n = self.model.nv
        H, c, b = np.empty((n, n)), np.empty(n), np.empty(self._C.shape[1])
        target_wxyz = np.asarray(target_wxyz, dtype=np.float64)
        target_mat = quat_to_matrix(quat_wxyz_to_xyzw(target_wxyz))
        self._fill_qp(np.asarray(position, dtype=np.float64), target_wxyz, target_mat,
                      np.asarray(q_posture, dtype=np.float64), H, c, b)
        return H, c, self._C, b

    def solve(self, q0: np.ndarray, position: np.ndarray, quat_xyzw: np.ndarray, iterations: int,
              position_tol: float, rotation_tol: float) -> np.ndarray | None:
        """Configuration (nq,) putting the site within ``position_tol`` metres and ``rotation_tol``
        radians of the pose (position (3,), quaternion (4,) xyzw), from ``q0`` (nq,) clipped to the joint
        limits, which is also the posture target; None when not converged in ``iterations`` steps."""
        position = np.asarray(position, dtype=np.float64)
        quat_xyzw = np.asarray(quat_xyzw, dtype=np.float64)
        target_wxyz = quat_xyzw_to_wxyz(quat_xyzw)
        target_mat = quat_to_matrix(quat_xyzw)
        q = np.array(q0, dtype=np.float64)
        # MuJoCo's soft limits let a joint (a pressed finger) sit a hair outside them; the QP's limit
        # constraints would then be infeasible
        q[self._limited_qpos] = np.clip(q[self._limited_qpos], self._lower, self._upper)
        q_posture = q.copy()
        n = self.model.nv
        H, c, b = np.empty((n, n)), np.empty(n), np.empty(self._C.shape[1])
        self.set_configuration(q)
        self._fill_qp(position, target_wxyz, target_mat, q_posture, H, c, b)
        for _ in range(iterations):
            try:
                dq = solve_qp(H, -c, self._C, b, 0)[0]
            except ValueError:  # inconsistent constraints: the start lies outside the limits
                return None
            q = q + dq
            self.set_configuration(q)
            # the distance at q, and the QP from q for the next iteration
            pos_err, rot_err = self._fill_qp(position, target_wxyz, target_mat, q_posture, H, c, b)
            if pos_err < position_tol and rot_err < rotation_tol:
                return q
        return None
