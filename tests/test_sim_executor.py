"""Keypose executor: IK + straight line / RRTConnect + joint tracking + gripper; the planner rejects a goal
where the gripper itself collides at the first IK solution; the ``goal_backoff`` option moves a goal a few
millimetres inside an object back along the gripper's approach axis, and no further than it must."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("ompl")

from act3d.geometry import quat_angle  # noqa: E402
from act3d.sim.motion.executor import KeyposeExecutor  # noqa: E402
from act3d.sim.motion.planner import PlanningError  # noqa: E402
from act3d.sim.tasks.base import top_down_quat  # noqa: E402
from act3d.sim.world.scene import TABLE_TOP_Z, Scene, build_model  # noqa: E402
from act3d.types import Keypose  # noqa: E402

# a wall across the table, 15 cm tall (below the gripper's rest pose), between START and GOAL
WALL_H = 0.15
WALL = (
    f'<body name="wall" pos="0.5 0 {TABLE_TOP_Z + WALL_H / 2}"><geom name="wall_geom" type="box" '
    f'size="0.15 0.01 {WALL_H / 2}" rgba="0.5 0.5 0.5 1"/></body>'
)
START = np.array([0.5, -0.18, TABLE_TOP_Z + 0.06])
GOAL = np.array([0.5, 0.18, TABLE_TOP_Z + 0.06])


@pytest.fixture(scope="module")
def free_scene():
    return Scene(build_model(""))


@pytest.fixture(scope="module")
def wall_scene():
    return Scene(build_model(WALL))


def _executor(scene, seed=0):
    scene.reset_robot()
    ex = KeyposeExecutor(scene, seed=seed)
    ex.reset(seed)
    return ex


@pytest.mark.parametrize("pos,yaw", [((0.5, 0.15, 0.0), 0.6), ((0.62, -0.2, -0.06), -0.9), ((0.4, 0.0, 0.15), 0.0)])
def test_reaches_pose_within_5mm_and_3deg(free_scene, pos, yaw):
    ex = _executor(free_scene)
    target_q = top_down_quat(yaw)
    res = ex.execute(Keypose(np.array(pos), target_q, True))
    assert res.success, res
    p, q = free_scene.ee_pose()
    assert np.linalg.norm(p - pos) < 0.005
    assert np.rad2deg(quat_angle(q, target_q)) < 3.0
    assert np.max(np.abs(free_scene.arm_qd())) < 0.1  # at rest on arrival


def test_gripper_closes_and_opens(free_scene):
    ex = _executor(free_scene)
    p, q = free_scene.ee_pose()
    assert ex.execute(Keypose(p, q, False)).success
    assert free_scene.finger_opening() < 0.005
    assert ex.execute(Keypose(p, q, True)).success
    assert free_scene.finger_opening() > 0.075


def test_planner_avoids_an_obstacle_a_straight_line_would_hit(wall_scene):
    ex = _executor(wall_scene)
    q = top_down_quat(0.0)
    assert ex.execute(Keypose(START, q, True)).success
    planner = ex.planner
    planner.prepare(False, None)
    assert planner.straight_line(GOAL, q, wall_scene.arm_q()) is None  # the line goes through the wall
    touched = []

    def watch(_):
        d, m = wall_scene.data, wall_scene.model
        wall = m.geom("wall_geom").id
        touched.extend(c for c in d.contact[: d.ncon] if wall in (c.geom1, c.geom2))

    ex.on_step = watch
    res = ex.execute(Keypose(GOAL, q, True))
    assert res.success and res.planner == "rrt", res
    assert np.linalg.norm(wall_scene.ee_pose()[0] - GOAL) < 0.005
    assert not touched


def test_planning_is_deterministic_under_a_seed(wall_scene):
    paths = []
    for _ in range(2):
        ex = _executor(wall_scene, seed=3)
        ex.execute(Keypose(START, top_down_quat(0.0), True))
        ex.planner.prepare(False, None)
        paths.append(ex.planner.plan(GOAL, top_down_quat(0.0))[0])
    assert paths[0].shape == paths[1].shape and np.allclose(paths[0], paths[1])


def test_the_path_search_budget_is_collision_checks_so_a_slower_machine_plans_the_same(wall_scene):
    """RRTConnect stops after ``rrt_max_checks`` collision checks, not after some seconds: collision
    checks made 30 ms slower (the search then outlasts the 3 s that was once its time limit) give the
    same path, and a budget too small for the wall gives ``no_path``."""
    import time

    from act3d.sim.motion.planner import MotionPlanner, PlannerConfig

    def planned(config, delay):
        ex = _executor(wall_scene)
        assert ex.execute(Keypose(START, top_down_quat(0.0), True)).success
        planner = MotionPlanner(wall_scene, config, seed=3)
        check = planner.valid

        def slow_check(q):
            time.sleep(delay)
            return check(q)

        planner.valid = slow_check
        return planner.plan(GOAL, top_down_quat(0.0))

    fast, method = planned(PlannerConfig(), 0.0)
    slow, _ = planned(PlannerConfig(), 0.03)
    assert method == "rrt" and fast.shape == slow.shape and np.allclose(fast, slow)
    with pytest.raises(PlanningError) as err:
        planned(PlannerConfig(rrt_max_checks=5), 0.0)
    assert err.value.reason == "no_path"


def test_ignore_collisions_lets_the_gripper_touch(wall_scene):
    ex = _executor(wall_scene)
    above = np.array([0.5, 0.0, TABLE_TOP_Z + WALL_H + 0.1])
    assert ex.execute(Keypose(above, top_down_quat(np.pi / 2), False)).success
    touching = np.array([0.5, 0.0, TABLE_TOP_Z + WALL_H + 0.005])  # closed fingertips ~5 mm into the wall
    ex.planner.prepare(False, None)
    assert not ex.planner.valid(ex.planner.ik(touching, top_down_quat(np.pi / 2), wall_scene.arm_q()))
    res = ex.execute(Keypose(touching, top_down_quat(np.pi / 2), False, ignore_collisions=True))
    # it gets there (contact with the wall may push the fingertips back by a few mm: 4.1 mm measured)
    assert res.success and res.reason is None and res.planner == "line" and res.position_error < 0.01
    ex = _executor(wall_scene)
    assert ex.execute(Keypose(above, top_down_quat(np.pi / 2), False)).success
    refused = ex.execute(Keypose(touching, top_down_quat(np.pi / 2), False))  # the same target, no flag
    assert not refused.success and refused.reason == "goal_in_collision" and refused.control_steps == 0


@pytest.mark.parametrize("pos,reason", [((1.6, 0.0, 0.2), "ik_failed"), ((0.5, 0.0, TABLE_TOP_Z - 0.05), None)])
def test_unreachable_or_colliding_targets_are_reported_not_raised(free_scene, pos, reason):
    ex = _executor(free_scene)
    before = free_scene.arm_q()
    res = ex.execute(Keypose(np.array(pos), top_down_quat(0.0), True))
    assert not res.success
    assert res.reason == reason or (reason is None and res.reason in ("ik_failed", "goal_in_collision"))
    assert np.allclose(free_scene.arm_q(), before, atol=1e-3)  # the robot did not move


def test_invalid_keypose_is_reported(free_scene):
    ex = _executor(free_scene)
    res = ex.execute(Keypose(np.array([np.nan, 0, 0]), np.array([0, 0, 0, 1.0]), True))
    assert not res.success and res.reason == "invalid_keypose"
    res = ex.execute(Keypose(np.array([0.5, 0, 0]), np.array([0, 0, 0, 3.0]), True))
    assert res.reason == "invalid_keypose"


def test_a_goal_where_the_gripper_collides_is_rejected_at_the_first_ik_solution(free_scene):
    ex = _executor(free_scene)
    planner, goal, quat = ex.planner, np.array([0.5, 0.0, TABLE_TOP_Z - 0.03]), top_down_quat(0.0)
    planner.prepare(False, None)
    start = dict(planner.rng.bit_generator.state)
    with pytest.raises(PlanningError, match="goal_in_collision"):
        planner.ik_candidates(goal, quat, free_scene.arm_q())
    after_early_reject = planner.rng.bit_generator.state
    # the full search: every solution collides, and the generator ends where the early reject left it
    planner.rng.bit_generator.state = start
    planner.gripper_blocked = lambda q: False
    try:
        solutions = planner.ik_candidates(goal, quat, free_scene.arm_q())
    finally:
        del planner.gripper_blocked
    assert solutions and not any(planner.valid(q) for q in solutions)
    assert planner.rng.bit_generator.state == after_early_reject
    # with ignore_collisions the gripper may touch: no early reject
    planner.prepare(True, None)
    assert not planner.gripper_blocked(solutions[0])


def test_backoff_distances_step_up_to_the_limit():
    from act3d.sim.motion.executor import backoff_distances

    assert backoff_distances(0.0, 0.0025) == []
    assert np.allclose(backoff_distances(0.01, 0.0025), [0.0025, 0.005, 0.0075, 0.01])
    assert np.allclose(backoff_distances(0.006, 0.0025), [0.0025, 0.005, 0.006])
    assert np.allclose(backoff_distances(0.001, 0.0025), [0.001])


@pytest.mark.parametrize("field, value", [("goal_backoff", -0.01), ("goal_backoff", float("nan")),
                                          ("goal_backoff_step", 0.0)])
def test_planner_config_refuses_a_bad_goal_backoff_by_name(field, value):
    from act3d.errors import ConfigError
    from act3d.sim.motion.planner import PlannerConfig

    with pytest.raises(ConfigError, match=field):
        PlannerConfig(**{field: value})


def test_goal_backoff_executes_a_goal_a_few_mm_inside_an_object_moved_back_along_the_approach(wall_scene):
    """The fingertips 5 mm into the wall: refused by default (``goal_in_collision``); with ``goal_backoff`` the
    executor moves the goal back along the gripper's approach axis (up, for a top-down grasp) by the
    smallest step that plans, gets there without touching the wall, and reports how far it moved it."""
    from act3d.sim.motion.planner import PlannerConfig

    above = np.array([0.5, 0.0, TABLE_TOP_Z + WALL_H + 0.1])
    touching = np.array([0.5, 0.0, TABLE_TOP_Z + WALL_H + 0.005])
    quat = top_down_quat(np.pi / 2)

    def attempt(goal_backoff):
        wall_scene.reset_robot()
        ex = KeyposeExecutor(wall_scene, PlannerConfig(goal_backoff=goal_backoff), seed=0)
        ex.reset(0)
        assert ex.execute(Keypose(above, quat, False)).success
        before = wall_scene.arm_q()
        touched = []
        wall = wall_scene.model.geom("wall_geom").id

        def watch(_):
            d = wall_scene.data
            touched.extend(c for c in d.contact[: d.ncon] if wall in (c.geom1, c.geom2))

        ex.on_step = watch
        return ex.execute(Keypose(touching, quat, False)), before, touched

    refused, before, _ = attempt(0.0)
    assert not refused.success and refused.reason == "goal_in_collision" and refused.backoff == 0.0
    assert np.allclose(wall_scene.arm_q(), before)
    res, _, touched = attempt(0.01)
    assert res.success and res.reason is None and 0 < res.backoff <= 0.01, res
    assert res.backoff / 0.0025 == pytest.approx(round(res.backoff / 0.0025))  # a whole number of steps
    approach = np.array([0.0, 0.0, -1.0])  # a top-down grip's z axis
    assert np.linalg.norm(wall_scene.ee_pose()[0] - (touching - res.backoff * approach)) < 0.005
    assert not touched
    if res.backoff > 0.0025:  # one step less still collides
        smaller, _, _ = attempt(res.backoff - 0.0025)
        assert smaller.reason == "goal_in_collision"


def test_goal_backoff_does_not_rescue_a_goal_deep_inside_an_object(free_scene):
    """3 cm below the table top, 1 cm of backoff is not enough: still ``goal_in_collision``, robot unmoved."""
    from act3d.sim.motion.planner import PlannerConfig

    free_scene.reset_robot()
    ex = KeyposeExecutor(free_scene, PlannerConfig(goal_backoff=0.01), seed=0)
    ex.reset(0)
    before = free_scene.arm_q()
    res = ex.execute(Keypose(np.array([0.5, 0.0, TABLE_TOP_Z - 0.03]), top_down_quat(0.0), True))
    assert not res.success and res.reason == "goal_in_collision" and res.backoff == 0.0
    assert np.allclose(free_scene.arm_q(), before, atol=1e-3)
