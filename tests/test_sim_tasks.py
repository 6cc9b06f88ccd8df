"""Tasks: every scripted expert solves its task, keyposes are where the expert meant them, episodes
are reproducible from their seed, and the registry explains itself."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("robosuite")

from act3d.sim.env import SimEnv  # noqa: E402
from act3d.sim.runner.expert_demos import record_episode  # noqa: E402
from act3d.sim.tasks import TASKS, get_task  # noqa: E402
from act3d.sim.tasks.base import top_down_quat  # noqa: E402

ALL = sorted(TASKS)


def test_registry_covers_the_benchmark():
    assert len(TASKS) >= 8
    for name, task in TASKS.items():
        assert task.name == name
        assert len(task.variations) >= 2
        assert len(task.templates) >= 1
        assert task.example_instruction(len(task.variations) - 1)


def test_colour_tasks_name_one_variation_per_colour():
    from act3d.sim.tasks.base import ColourTask

    colour_tasks = [t for t in TASKS.values() if issubclass(t, ColourTask)]
    assert len(colour_tasks) >= 4
    for task in colour_tasks:
        assert len(set(task.palette)) == len(task.palette) >= 4
        assert task.variations == tuple(f"{c} {task.colour_of}" for c in task.palette)
        assert task.palette[2] in task.example_instruction(2)
    with pytest.raises(TypeError, match="colour_of"):
        type("Unnamed", (ColourTask,), {"name": "unnamed"})


def test_choice_tasks_fill_their_template_argument_with_the_variations_word():
    from act3d.sim.tasks.base import ChoiceTask, ColourTask

    choice_tasks = [t for t in TASKS.values() if issubclass(t, ChoiceTask) and not issubclass(t, ColourTask)]
    assert len(choice_tasks) >= 10
    for task in choice_tasks:
        assert len(set(task.choices)) == len(task.choices) == len(task.variations) >= 2
        for v, word in enumerate(task.choices):
            assert task.variation_args(v) == {task.argument: word}
            assert task.variations[v].split()[: len(word.split())] == word.split()
            assert word in task.example_instruction(v), (task.name, v)
    with pytest.raises(TypeError, match="argument .* and choices"):
        type("NoChoices", (ChoiceTask,), {"name": "no_choices", "argument": "side"})


def test_unknown_task_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid tasks: .*pick_and_lift"):
        get_task("pick_up_cup")


@pytest.mark.slow
@pytest.mark.parametrize("task", ALL)
def test_expert_solves_task_and_keyposes_match(task):
    """Two seeds (two variations) per task: success, and the keypose rule recovers the expert's
    keyposes (same count, positions within 1 cm)."""
    env = SimEnv(task)
    n_var = len(env.task.variations)
    for seed, variation in ((0, 0), (1, n_var - 1)):
        env.reset(seed, variation, cameras=False)
        plan = env.task.expert(env.scene)
        r = record_episode(env, seed, variation, render=False)
        assert r.success, (task, seed, r.reason)
        demo = r.demo
        assert len(demo.keypose_indices) == len(plan), (task, seed)
        err = np.linalg.norm(demo.ee_position[demo.keypose_indices] - [k.position for k in plan], axis=1)
        assert np.all(err < 0.01), (task, seed, err)
        grip = demo.gripper_open[demo.keypose_indices]
        assert np.array_equal(grip, [float(k.gripper_open) for k in plan])


def test_episode_is_reproducible_from_its_seed():
    env = SimEnv("pick_and_lift")
    runs = []
    for _ in range(2):
        r = record_episode(env, 5, render=False)
        runs.append(r.demo)
    assert runs[0].instructions == runs[1].instructions
    assert np.array_equal(runs[0].joint_positions, runs[1].joint_positions)
    placements = []
    for seed in (5, 5, 6):
        env.reset(seed, cameras=False)
        placements.append(env.scene.body_pose("block0")[0])
    assert np.allclose(placements[0], placements[1]) and not np.allclose(placements[0], placements[2])


def test_objects_are_placed_at_random_yaw_per_episode():
    env = SimEnv("stack_blocks_on_block")
    quats = []
    for seed in range(3):
        env.reset(seed, cameras=False)
        quats.append(env.scene.body_pose("block1")[1])
    assert not np.allclose(quats[0], quats[1]) and not np.allclose(quats[1], quats[2])


def test_variation_out_of_range_is_an_error():
    env = SimEnv("reach_target")
    with pytest.raises(ValueError, match="variation must be in"):
        env.reset(0, variation=99)


def test_camera_noise_moves_the_viewpoints_per_episode():
    from act3d.sim.env import EnvConfig

    env = SimEnv("reach_target", EnvConfig(image_size=32, camera_noise=0.05))
    poses = [env.reset(seed).cameras["front"].extrinsics for seed in (0, 0, 1)]
    assert np.allclose(poses[0], poses[1]) and not np.allclose(poses[0], poses[2])
    assert np.allclose(env.observe().cameras["wrist"].extrinsics[:3, 3], env.scene.ee_pose()[0], atol=0.15)


def test_stack_blocks_on_block_expert_moves_the_blocks_nearest_the_base_first():
    """The expert's pick order is one a policy can see: nearest the named base block first."""
    env = SimEnv("stack_blocks_on_block")
    for seed in range(6):
        env.reset(seed, variation=1, cameras=False)  # stack of 3: two blocks moved
        base = env.scene.body_pose("block0")[0]
        others = [env.scene.body_pose(f"block{i}")[0] for i in range(1, 4)]
        by_distance = sorted(others, key=lambda p: np.linalg.norm((p - base)[:2]))
        plan = env.task.expert(env.scene)
        picks = [plan[1].position, plan[9].position]  # the grasp keypose of each pick (4 pick + 4 place)
        for pick, block in zip(picks, by_distance[:2], strict=True):
            assert np.linalg.norm((pick - block)[:2]) < 1e-6, (seed, pick, block)


def test_stack_blocks_on_block_expert_rises_one_block_height_per_stacked_block():
    """Expert version 2: block k (1, 2) is lifted 0.12 m + k block heights above its grasp, placed one block
    height per stacked block above the base (plus 4 mm of clearance), approached and left 6 cm above that."""
    from act3d.sim.tasks.stack_blocks_on_block import HALF

    env = SimEnv("stack_blocks_on_block")
    for seed in range(4):
        env.reset(seed, variation=1, cameras=False)  # stack of 3: two blocks moved
        base = env.scene.body_pose("block0")[0]
        plan = env.task.expert(env.scene)
        for k in (1, 2):  # keyposes of block k: 8k-8 .. 8k-1 (4 pick, then 4 place)
            grasp, lift, above, down, retreat = (plan[8 * k - 8 + j].position for j in (1, 3, 4, 5, 7))
            assert lift[2] - grasp[2] == pytest.approx(0.12 + 2 * HALF * k), (seed, k)
            assert down[2] - base[2] == pytest.approx(2 * HALF * k + 0.004), (seed, k)
            assert above[2] - down[2] == pytest.approx(0.06) and retreat[2] - down[2] == pytest.approx(0.06)


def test_slide_block_to_target_expert_first_goes_above_the_named_target_in_the_home_orientation():
    """Expert version 3: keypose 1 lies above the named target with the home orientation (only the colour
    decides it); the push yaw (fingers across the push) starts at keypose 2, above the point behind the block."""
    env = SimEnv("slide_block_to_target")
    for seed in range(4):
        env.reset(seed, variation=seed % 2, cameras=False)
        _, home_quat = env.scene.ee_pose()
        target = env.scene.body_pose("target0")[0]
        block = env.scene.body_pose("block")[0]
        plan = env.task.expert(env.scene)
        assert len(plan) == 5
        assert np.allclose(plan[1].position[:2], target[:2]) and plan[1].position[2] > target[2] + 0.05
        assert abs(np.dot(plan[1].quat, home_quat)) == pytest.approx(1.0)  # the same rotation as at home
        d = (target - block)[:2] / np.linalg.norm((target - block)[:2])
        behind = np.asarray(plan[3].position[:2]) - block[:2]
        assert np.dot(behind, d) < -0.03 and abs(d[0] * behind[1] - d[1] * behind[0]) < 1e-6  # on the line
        yaw = (np.arctan2(d[1], d[0]) + np.pi / 2) % np.pi - np.pi / 2
        for k in (2, 3, 4):
            assert abs(np.dot(plan[k].quat, top_down_quat(yaw))) == pytest.approx(1.0), (seed, k)


def test_slide_block_to_color_target_keeps_the_version_1_push():
    """peract18's slide shares the push but not version 3's first keypose: its demos, expert rates and
    checkpoint were measured with the four-keypose push (straight above the point behind the block)."""
    assert get_task("slide_block_to_color_target").expert_version == 1
    env = SimEnv("slide_block_to_color_target")
    env.reset(0, variation=0, cameras=False)
    block = env.scene.body_pose("block")[0]
    plan = env.task.expert(env.scene)
    assert len(plan) == 4
    assert np.allclose(plan[1].position[:2], plan[2].position[:2])  # above the point behind, then down to it
    assert 0.03 < np.linalg.norm(np.asarray(plan[2].position[:2]) - block[:2]) < 0.1


def test_put_nut_on_peg_expert_places_with_one_orientation_at_a_fixed_offset():
    """The nut is turned while carried, so every episode's placing keyposes share one gripper
    orientation and one offset from the peg (the handle along -x), whatever the nut's random yaw."""
    from act3d.geometry import quat_angle
    from act3d.sim.tasks.put_nut_on_peg import HANDLE, OUTER

    env = SimEnv("put_nut_on_peg")
    grasp_quats, place_quats = [], []
    for seed in range(8):
        env.reset(seed, variation=seed % 2, cameras=False)
        peg = env.scene.body_pose(f"peg{seed % 2}")[0]
        plan = env.task.expert(env.scene)
        grasp_quats.append(plan[1].quat)
        place_quats += [k.quat for k in plan[4:]]
        for k in plan[4:]:
            assert np.allclose(k.position[:2] - peg[:2], [-(OUTER + HANDLE), 0.0], atol=1e-6), seed
    assert all(quat_angle(q, place_quats[0]) < 1e-6 for q in place_quats)
    assert max(quat_angle(q, grasp_quats[0]) for q in grasp_quats) > 0.5  # the grasps differ
