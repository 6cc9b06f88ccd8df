"""SiteIK builds and solves the QP that mink builds (FrameTask + PostureTask + ConfigurationLimit)."""

import mink
import mujoco
import numpy as np
import pytest
import qpsolvers
from mink.solve_ik import build_ik

import act3d.sim  # noqa: F401  (headless rendering setup before mujoco models are built)
from act3d.geometry import quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from act3d.sim.motion.ik import SiteIK
from act3d.sim.world.scene import GRIP_SITE, HOME_QPOS, robot_model

POSTURE_COST = 1e-3


def _mink_problem(model, q, q_posture, position, quat_xyzw):
    conf = mink.Configuration(model)
    conf.update(q)
    frame = mink.FrameTask(GRIP_SITE, "site", position_cost=1.0, orientation_cost=0.5)
    frame.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(quat_xyzw_to_wxyz(quat_xyzw)), position))
    posture = mink.PostureTask(model, cost=POSTURE_COST)
    posture.set_target(q_posture)
    return conf, [frame, posture], [mink.ConfigurationLimit(model)]


def _mink_solve(model, q0, position, quat_xyzw, iterations, position_tol, rotation_tol):
    """The loop the planner ran on mink before SiteIK: same tolerances, same stopping rule."""
    conf, tasks, limits = _mink_problem(model, q0, q0.copy(), position, quat_xyzw)
    site = model.site(GRIP_SITE).id
    R_target = np.empty(9)
    mujoco.mju_quat2Mat(R_target, quat_xyzw_to_wxyz(quat_xyzw))
    R_target = R_target.reshape(3, 3)
    for _ in range(iterations):
        vel = qpsolvers.solve_problem(build_ik(conf, tasks, 1.0, 1e-4, limits), solver="quadprog").x
        if vel is None:
            return None
        conf.integrate_inplace(vel, 1.0)
        pos_err = np.linalg.norm(conf.data.site_xpos[site] - position)
        R = conf.data.site_xmat[site].reshape(3, 3)
        if pos_err < position_tol and np.arccos(np.clip((np.trace(R_target.T @ R) - 1) / 2, -1, 1)) < rotation_tol:
            return conf.q.copy()
    return None


def _random_problem(rng, model):
    lo, hi = model.jnt_range.T
    q = rng.uniform(lo, hi)
    q_posture = rng.uniform(lo, hi)
    position = np.array([0.5, 0.0, 0.3]) + rng.uniform(-0.2, 0.2, 3)
    quat = rng.normal(size=4)
    return q, q_posture, position, quat / np.linalg.norm(quat)


def test_the_qp_is_minks_qp():
    model = robot_model()
    ik = SiteIK(model, GRIP_SITE, posture_cost=POSTURE_COST)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, q_posture, position, quat = _random_problem(rng, model)
        conf, tasks, limits = _mink_problem(model, q, q_posture, position, quat)
        problem = build_ik(conf, tasks, 1.0, 1e-4, limits)
        ik.set_configuration(q)
        H, c, C, b = ik.qp(position, quat_xyzw_to_wxyz(quat), q_posture)
        np.testing.assert_allclose(H, problem.P, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(c, problem.q, rtol=1e-9, atol=1e-12)
        # mink: G dq <= h; quadprog's form here: C^T dq >= b
        np.testing.assert_allclose(C.T, -problem.G, atol=0)
        np.testing.assert_allclose(b, -problem.h, rtol=1e-12, atol=1e-15)


def test_the_qp_is_minks_qp_at_the_target():
    """At (or a hair from) the target the rotation error is below machine epsilon: the small-angle branches
    of the SE(3) log and its Jacobian, which random targets never reach."""
    model = robot_model()
    ik = SiteIK(model, GRIP_SITE, posture_cost=POSTURE_COST)
    rng = np.random.default_rng(2)
    lo, hi = model.jnt_range.T
    for offset in (0.0, 1e-9, 0.01):
        q = rng.uniform(lo, hi)
        ik.set_configuration(q)
        p, R = ik.site_pose()
        wxyz = np.empty(4)
        mujoco.mju_mat2Quat(wxyz, R.ravel())
        position = p + offset
        quat = quat_wxyz_to_xyzw(wxyz)
        conf, tasks, limits = _mink_problem(model, q, q, position, quat)
        problem = build_ik(conf, tasks, 1.0, 1e-4, limits)
        H, c, _, _ = ik.qp(position, wxyz, q)
        np.testing.assert_allclose(H, problem.P, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(c, problem.q, rtol=1e-9, atol=1e-12)


def test_solutions_match_minks_iterations():
    model = robot_model()
    ik = SiteIK(model, GRIP_SITE, posture_cost=POSTURE_COST)
    rng = np.random.default_rng(1)
    lo, hi = model.jnt_range.T
    home = np.concatenate([HOME_QPOS, [0.02, -0.02]]).clip(lo, hi)  # arm, then fingers
    ik.set_configuration(home)
    start = ik.site_pose()[0].copy()
    converged = 0
    for i in range(10):
        # half from random configurations (most do not converge), half from near home
        q0 = rng.uniform(lo, hi) if i % 2 else (home + rng.uniform(-0.4, 0.4, len(home))).clip(lo, hi)
        position = start + rng.uniform(-0.1, 0.1, 3)
        quat = np.array([1.0, 0.0, 0.0, 0.0])  # gripper pointing down
        ours = ik.solve(q0, position, quat, 150, 1e-3, 1e-2)
        ref = _mink_solve(model, q0, position, quat, 150, 1e-3, 1e-2)
        assert (ours is None) == (ref is None)
        if ours is not None:
            converged += 1
            np.testing.assert_allclose(ours, ref, atol=1e-6)
            ik.set_configuration(ours)
            assert np.linalg.norm(ik.site_pose()[0] - position) < 1e-3
    assert converged >= 3  # the comparison covers converged solutions, not only failures


def test_a_model_with_a_free_joint_is_refused():
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><freejoint/><geom size="0.1"/><site name="s"/></body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="hinge and slide joints only"):
        SiteIK(model, "s")
