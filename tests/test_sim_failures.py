"""Failure categories: scripted keypose sequences on real task scenes get exact categories."""

import numpy as np
import pytest

pytest.importorskip("mujoco")

from act3d.geometry import quat_from_axis_angle, quat_multiply  # noqa: E402
from act3d.sim.env import EVAL_SEED_OFFSET, SimEnv  # noqa: E402
from act3d.sim.runner.failures import RULES, categorise, object_points  # noqa: E402
from act3d.sim.tasks import TASKS  # noqa: E402
from act3d.types import Keypose  # noqa: E402

SEED = EVAL_SEED_OFFSET + 3


@pytest.fixture(scope="module")
def episode():
    """task -> (expert keyposes, object points) right after reset, as evaluation takes them."""
    cache = {}

    def get(task):
        if task not in cache:
            env = SimEnv(task)
            env.reset(SEED, 0, cameras=False)
            cache[task] = (env.task.expert(env.scene), object_points(task, env))
            env.close()
        return cache[task]

    return get


def moved(k: Keypose, offset=(0.0, 0.0, 0.0), gripper=None, yaw=0.0, position=None) -> Keypose:
    quat = quat_multiply(k.quat, quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw))
    pos = np.asarray(k.position) + offset if position is None else np.asarray(position, float)
    return Keypose(pos, quat, k.gripper_open if gripper is None else gripper, k.ignore_collisions)


def category(task, episode, keyposes, reasons=None):
    expert, objects = episode(task)
    return categorise(task, expert, objects, keyposes, reasons or [None] * len(keyposes))


def test_every_task_has_rules_naming_real_objects(episode):
    assert set(RULES) == set(TASKS)
    for task in TASKS:
        points = episode(task)[1]
        assert set(points) == set(RULES[task].objects)
        assert all(p.shape[0] >= 1 and p.shape[1] == 3 for p in points.values())


def test_reach_target_wrong_object_position_planner_and_expert(episode):
    expert, objects = episode("reach_target")
    target = expert[0]
    assert category("reach_target", episode, [target])["category"] == "out_of_keyposes"
    other = moved(target, position=objects["target1"][0])
    assert category("reach_target", episode, [other])["category"] == "wrong_object"
    # the right ball, 5 cm off, away from the other two
    away = objects["target0"][0] - (objects["target1"][0] + objects["target2"][0]) / 2
    off = moved(target, offset=0.05 * away / np.linalg.norm(away))
    got = category("reach_target", episode, [off])
    assert got["category"] == "position" and got["position_error"] == pytest.approx(0.05)
    assert got["keypose"] == 0 and got["expert_keypose"] == 0
    # any orientation is fine for reach_target: the planner's reason counts
    tilted = moved(target, yaw=1.0)
    assert category("reach_target", episode, [tilted], ["ik_failed"])["category"] == "ik_failed"
    assert category("reach_target", episode, [target], ["no_path"])["category"] == "no_path"
    nan = Keypose(np.full(3, np.nan), target.quat, True)
    assert category("reach_target", episode, [nan], ["invalid_keypose"])["category"] == "invalid_keypose"


def test_push_button_gripper_timing_and_home_deviation(episode):
    expert, _ = episode("push_button")
    open_instead = moved(expert[1], gripper=True)
    got = category("push_button", episode, [expert[0], open_instead])
    assert got["category"] == "gripper_timing" and got["keypose"] == 1 and got["expert_keypose"] == 1
    # a deviating keypose is judged by its deviation even when the planner then failed on it;
    # the expert's first keypose (home) targets no object, so it is a position error
    far = moved(expert[0], position=[2.0, 0.0, 0.3])
    assert category("push_button", episode, [far], ["ik_failed"])["category"] == "position"
    # matched keyposes whose press was blocked
    got = category("push_button", episode, expert[:2] + [expert[2]], [None, None, "tracking_error"])
    assert got["category"] == "tracking_error" and got["expert_keypose"] == 2


def test_pick_and_lift_repeats_skips_symmetry_and_rotation(episode):
    expert, objects = episode("pick_and_lift")
    # repeating "down, open" instead of closing: the gripper, not the repeat's position
    got = category("pick_and_lift", episode, [expert[0], expert[1], expert[1], expert[1]])
    assert got["category"] == "gripper_timing" and got["keypose"] == 2 and got["expert_keypose"] == 2
    # a repeat followed by a real deviation: the deviation is decisive
    wrong = moved(expert[2], position=objects["block1"][0])
    got = category("pick_and_lift", episode, [expert[0], expert[1], expert[1], wrong])
    assert got["category"] == "wrong_object" and got["keypose"] == 3
    # a square block: a quarter turn of the grasp is the same grasp; 30 degrees is not
    quarter = [moved(k, yaw=np.pi / 2) for k in expert]
    assert category("pick_and_lift", episode, quarter)["category"] == "out_of_keyposes"
    got = category("pick_and_lift", episode, [expert[0], expert[1], moved(expert[2], yaw=np.deg2rad(30))])
    assert got["category"] == "rotation" and got["rotation_error"] == pytest.approx(30.0, abs=0.1)
    # the pre-grasp may be skipped; the close 3 cm off is then decisive
    got = category("pick_and_lift", episode, [expert[1], moved(expert[2], offset=(0.03, 0.0, 0.0))])
    assert got["category"] == "position" and got["keypose"] == 1 and got["expert_keypose"] == 2
    # a failed execution does not count as reaching the expert's keypose
    got = category("pick_and_lift", episode, [expert[0], expert[1]], [None, "goal_in_collision"])
    assert got["category"] == "goal_in_collision" and got["expert_keypose"] == 1


def test_slide_pushing_toward_the_other_target_is_wrong_object():
    env = SimEnv("slide_block_to_target")
    env.reset(SEED, 0, cameras=False)
    expert, objects = env.task.expert(env.scene), object_points("slide_block_to_target", env)
    distractors = env.task.distractor_experts(env.scene)
    env.close()
    assert len(distractors) == 1 and len(distractors[0]) == len(expert)
    other = distractors[0]
    # the same block, the other target: the start is the same, the target and the point behind are not
    assert np.allclose(other[0].position, expert[0].position)
    assert np.linalg.norm(np.asarray(other[1].position) - expert[1].position) > 0.08
    assert np.linalg.norm(np.asarray(other[2].position) - expert[2].position) > 0.08

    def judged(keyposes, alternatives):
        return categorise("slide_block_to_target", expert, objects, keyposes, [None] * len(keyposes), alternatives)

    # above the other target: another object, with or without the distractor's keyposes
    assert judged([expert[0], other[1]], ())["category"] == "wrong_object"
    # above the named target, then behind the block on the other target's side
    wrong_side = [expert[0], expert[1], other[2]]
    assert judged(wrong_side, distractors)["category"] == "wrong_object"
    assert judged(wrong_side, ())["category"] == "position"  # the point behind lies at no object
    # as far off, but not toward the other target's push: a position error
    miss = np.asarray(other[2].position) - expert[2].position
    away = moved(expert[2], offset=-miss)
    got = judged([expert[0], expert[1], away], distractors)
    assert got["category"] == "position" and got["position_error"] == pytest.approx(np.linalg.norm(miss))
    assert judged(expert, distractors)["category"] == "out_of_keyposes"


def test_stacking_another_block_than_the_experts_is_judged_on_the_plan_it_follows():
    """Any non-base block stacks: a policy taking another block first follows an equivalent plan and is judged
    where it leaves that plan, not as a wrong object at its first keypose; going for the base block still is."""
    env = SimEnv("stack_blocks_on_block")
    env.reset(SEED, 1, cameras=False)  # stack of 3: two of the three other blocks, in either order
    task = "stack_blocks_on_block"
    expert, objects = env.task.expert(env.scene), object_points(task, env)
    equivalents = env.task.equivalent_experts(env.scene)
    base = env.scene.body_pose("block0")[0]
    env.close()
    assert len(equivalents) == 5 and all(len(p) == len(expert) for p in equivalents)
    firsts = {tuple(np.round(p[1].position[:2], 6)) for p in [expert, *equivalents]}
    assert len(firsts) == 3 and all(np.linalg.norm(np.array(f) - base[:2]) > 0.05 for f in firsts)

    # the expert's two blocks in the other order
    other = next(p for p in equivalents if np.allclose(p[1].position, expert[9].position)
                 and np.allclose(p[9].position, expert[1].position))
    plan = 1 + next(i for i, p in enumerate(equivalents) if p is other)
    # the other block's whole pick and place, then the next grasp 3 cm off: a position error at keypose 10
    keyposes = list(other[:10]) + [moved(other[10], offset=(0.03, 0.0, 0.0))]

    def judged(keyposes, equivalents):
        return categorise(task, expert, objects, keyposes, [None] * len(keyposes), (), equivalents)

    got = judged(keyposes, equivalents)
    assert (got["category"], got["keypose"], got["expert_keypose"], got["plan"]) == ("position", 10, 10, plan)
    # without the equivalent plans the expert's keyposes are walked alone: the pick of its second block (taken
    # first) skips ahead to that block's keyposes, and the first block's lift is judged against the second block's
    # lift (keypose 11), which lies one block height (4 cm) higher
    got = judged(keyposes, ())
    assert (got["category"], got["keypose"], got["expert_keypose"], got["plan"]) == ("position", 3, 11, 0)
    assert got["position_error"] == pytest.approx(0.04)
    # down onto the base block instead of a block to pick: no plan goes there
    onto_base = [expert[0], moved(expert[1], position=base)]
    assert judged(onto_base, equivalents)["category"] == "wrong_object"
    assert judged(other, equivalents)["category"] == "out_of_keyposes"
    with pytest.raises(ValueError, match="equivalent_experts"):
        judged(keyposes, [[]])


def test_rlbench_stack_blocks_lists_every_other_order_of_the_named_blocks():
    env = SimEnv("stack_blocks")
    for variation in (0, 1):  # stacks of 2 and 3 of the four named blocks
        env.reset(SEED, variation, cameras=False)
        expert, equivalents = env.task.expert(env.scene), env.task.equivalent_experts(env.scene)
        n = 2 + variation
        assert len(equivalents) == {2: 12, 3: 24}[n] - 1
        orders = {tuple(tuple(np.round(p[6 * j].position[:2], 6)) for j in range(n)) for p in [expert, *equivalents]}
        assert len(orders) == len(equivalents) + 1  # all distinct
    env.close()


def test_episode_ending_right_after_a_match_is_out_of_keyposes(episode):
    expert, _ = episode("pick_and_lift")
    got = category("pick_and_lift", episode, expert[:2])
    assert got["category"] == "out_of_keyposes" and got["keypose"] is None and got["expert_keypose"] == 2


def test_bad_arguments_name_themselves(episode):
    expert, objects = episode("reach_target")
    with pytest.raises(ValueError, match="reasons"):
        categorise("reach_target", expert, objects, expert, [])
    with pytest.raises(ValueError, match="no failure rules"):
        categorise("nope", expert, objects, expert, [None])
