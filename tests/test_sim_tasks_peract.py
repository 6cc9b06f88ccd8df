"""The RLBench tasks of the ``peract18`` suite: each resets deterministically from its seed in every
variation, its instruction names what the variation changes, and its success check is false at
reset and after a scripted wrong action (the expert's motion aimed at the wrong object). The
experts themselves are checked with every other task in ``test_sim_tasks.py``."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("robosuite")

from act3d.sim.env import SimEnv  # noqa: E402
from act3d.sim.suites import SUITES  # noqa: E402
from act3d.sim.tasks import TASKS  # noqa: E402

BUILT = [t for t in SUITES["peract18"] if t in TASKS]
NEW = [t for t in BUILT if t not in SUITES["act3d8"]]


def _snapshot(env: SimEnv) -> np.ndarray:
    """Everything a reset may change: object poses, fixed bodies' placement, colours, joint angles."""
    m, d = env.scene.model, env.scene.data
    return np.concatenate([d.qpos, m.body_pos.ravel(), m.body_quat.ravel(), m.geom_rgba.ravel()])


@pytest.fixture(scope="module")
def envs():
    return {t: SimEnv(t) for t in NEW}


@pytest.mark.parametrize("task", NEW)
def test_reset_is_deterministic_in_every_variation(task, envs):
    env = envs[task]
    seen = []
    for v in range(env.num_variations):
        env.reset(3, v, cameras=False)
        first = _snapshot(env)
        env.reset(4, v, cameras=False)
        other = _snapshot(env)
        env.reset(3, v, cameras=False)
        assert np.array_equal(first, _snapshot(env)), (task, v)
        assert not np.array_equal(first, other), (task, v)
        assert not env.success, (task, v)
        seen.append(env.instruction)
    # every variation says something different (RLBench's push_buttons repeats a pushed sequence in
    # variations that differ only in a button not to push: one instruction per distinct description)
    assert len(set(seen)) == len(set(env.task.variations))


@pytest.mark.parametrize("task", NEW)
def test_instruction_names_what_the_variation_changes(task, envs):
    """Every instruction of a variation holds the words of its description (a colour, a side, a piece
    of meat, the colours to push in order), less the noun a colour task names ("jar" of "blue jar")."""
    env = envs[task]
    for v in range(env.num_variations):
        env.reset(0, v, cameras=False)
        words = [w for w in env.task.variations[v].split() if w not in ("then", getattr(env.task, "colour_of", None))]
        assert words, (task, v)
        for instruction in env.instructions:
            assert all(w in instruction for w in words), (task, v, instruction)


def _swap_fixed(scene, a: str, b: str) -> None:
    pa, pb = scene.model.body_pos[scene.body_id(a)].copy(), scene.model.body_pos[scene.body_id(b)].copy()
    scene.model.body_pos[scene.body_id(a)], scene.model.body_pos[scene.body_id(b)] = pb, pa
    scene.forward()


def _wrong_plan(env: SimEnv):
    """The expert's keyposes for the wrong object of the episode (the scene is left as it was)."""
    task, scene = env.task, env.scene
    if env.task_name == "slide_block_to_color_target":
        _swap_fixed(scene, "target0", "target1")
        plan = task.expert(scene)
        _swap_fixed(scene, "target0", "target1")
        return plan
    if env.task_name == "push_buttons":
        _swap_fixed(scene, "button0", "button2")
        plan = task.expert(scene)
        _swap_fixed(scene, "button0", "button2")
        return plan
    if env.task_name == "reach_and_drag":  # the only target mirrored through the cube: dragged away from it
        b = scene.body_id("target")
        real = scene.model.body_pos[b].copy()
        cube = scene.body_pose("cube")[0]
        scene.model.body_pos[b] = [2 * cube[0] - real[0], 2 * cube[1] - real[1], real[2]]
        scene.forward()
        plan = task.expert(scene)
        scene.model.body_pos[b] = real
        scene.forward()
        return plan
    attribute, other = {
        "meat_off_grill": ("meat", lambda m: "steak" if m == "chicken" else "chicken"),
        "turn_tap": ("side", lambda s: "right" if s == "left" else "left"),
        "close_jar": ("jar", lambda j: 1 - j),
        "insert_onto_square_peg": ("spoke", lambda s: (s + 1) % 3),
        "put_money_in_safe": ("shelf", lambda s: (s + 1) % 3),
    }[env.task_name]
    right = getattr(task, attribute)
    setattr(task, attribute, other(right))
    plan = task.expert(scene)
    setattr(task, attribute, right)
    return plan


@pytest.mark.slow
@pytest.mark.parametrize("task", NEW)
def test_success_is_false_after_a_scripted_wrong_action(task, envs):
    env = envs[task]
    env.reset(7, 0, cameras=False)
    right = env.task.expert(env.scene)
    wrong = _wrong_plan(env)
    assert not np.allclose([k.position for k in right], [k.position for k in wrong])
    for k in wrong:
        env.step(k)
    assert not env.success, task


def test_suites_name_known_tasks_and_incomplete_suites_are_refused():
    from act3d.errors import ConfigError
    from act3d.sim.suites import missing_tasks
    from act3d.sim.task_names import parse_tasks

    assert parse_tasks("act3d8") == sorted(SUITES["act3d8"])
    assert parse_tasks("push_buttons,act3d8,push_buttons")[0] == "push_buttons"
    assert len(parse_tasks("push_buttons,act3d8,push_buttons")) == 9
    assert set(parse_tasks("all")) == set(TASKS)
    missing = missing_tasks("peract18")
    assert set(missing) >= {t for t in SUITES["peract18"] if t not in TASKS}
    if len(TASKS["stack_blocks"].variations) != 60:  # ours, not yet RLBench's 60 colour x count variations
        assert "stack_blocks" in missing
    assert "open_drawer" not in missing and missing_tasks("act3d8") == []
    if missing:
        with pytest.raises(ConfigError, match=f"--tasks: suite 'peract18' is not complete.*{missing[0]}"):
            parse_tasks("peract18")
    else:
        assert parse_tasks("peract18") == list(SUITES["peract18"])
    with pytest.raises(ConfigError, match="--tasks: unknown task 'peract19'.*suites: act3d8, peract18"):
        parse_tasks("peract19")
    with pytest.raises(ConfigError, match="--tasks: give task or suite names"):
        parse_tasks(" , ")


def test_sim_list_shows_a_suite_and_what_is_missing(capsys):
    from act3d.cli import main
    from act3d.sim.suites import missing_tasks

    assert main(["sim", "list", "--suite", "peract18"]) == 0
    out = capsys.readouterr().out
    for t in BUILT:
        assert t in out
    built = len(SUITES["peract18"]) - len(missing_tasks("peract18"))
    assert f"suite peract18: {built} of 18 tasks built" in out
    assert "suite act3d8" not in out
    assert main(["sim", "list", "--suite", "peract19"]) == 2
    assert "--suite: unknown suite 'peract19'; suites: act3d8, peract18" in capsys.readouterr().err
