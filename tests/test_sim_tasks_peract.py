"""The RLBench tasks of the ``peract18`` suite: each resets deterministically from its seed in every
variation, its instruction names what the variation changes, and its success check is false at
reset and after a scripted wrong action (the expert's motion aimed at the wrong object). The
experts themselves are checked with every other task in ``test_sim_tasks.py``."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("robosuite")

from act3d.geometry import quat_to_matrix  # noqa: E402
from act3d.sim.env import SimEnv  # noqa: E402
from act3d.sim.suites import SUITES  # noqa: E402
from act3d.sim.tasks import TASKS  # noqa: E402
from act3d.sim.tasks.base import z_quat  # noqa: E402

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


def _swap_free(scene, a: str, b: str) -> None:
    (pa, qa), (pb, qb) = scene.body_pose(a), scene.body_pose(b)
    scene.set_free_body(a, pb, qb)
    scene.set_free_body(b, pa, qa)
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
    if env.task_name == "stack_blocks":  # the distractors' blocks stacked instead of the named colour's
        swaps = [(f"block{i}", f"block{i + 4}") for i in range(4)]
        for a, b in swaps:
            _swap_free(scene, a, b)
        plan = task.expert(scene)
        for a, b in swaps:
            _swap_free(scene, a, b)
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
    if env.task_name == "place_cups":  # the holder taken for one 15 cm farther back: the cups go down behind it
        b = scene.body_id("holder")
        real = scene.model.body_pos[b].copy()
        scene.model.body_pos[b] = real + [0.15, 0, 0]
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
        "put_item_in_drawer": ("drawer", lambda d: (d + 1) % 3),  # open the next drawer up, put the block in it
        "place_shape_in_shape_sorter": ("shape", lambda s: "star" if s == "cube" else "cube"),
        "light_bulb_in": ("bulb", lambda b: 1 - b),
        "sweep_to_dustpan_of_size": ("size", lambda s: "short" if s == "tall" else "tall"),
        "stack_cups": ("base", lambda b: (b + 1) % 3),
        "put_groceries_in_cupboard": ("item", lambda _: task.on_table[1]),  # another item on the table
        "place_wine_at_rack_location": ("slot", lambda s: "right" if s == "left" else "left"),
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


def test_put_item_in_drawer_succeeds_only_with_the_block_in_the_named_drawer(envs):
    from act3d.sim.tasks.open_drawer import FLOOR_T, FLOOR_Z
    from act3d.sim.tasks.put_item_in_drawer import DROP_X, ITEM_HALF, PULL

    env = envs["put_item_in_drawer"]
    env.reset(0, 1, cameras=False)  # the middle drawer
    scene = env.scene
    for i in range(3):
        scene.data.joint(f"drawer{i}_joint").qpos[0] = PULL
    scene.forward()
    cabinet_quat = scene.body_pose("cabinet")[1]
    R = quat_to_matrix(cabinet_quat)
    for drawer, named in ((0, False), (2, False), (1, True)):
        resting = scene.body_pose(f"drawer{drawer}")[0] + R @ [DROP_X, 0.0, FLOOR_Z + FLOOR_T + ITEM_HALF]
        scene.set_free_body("item", resting, cabinet_quat)
        scene.forward()
        assert env.task.success(scene) is named, drawer
    scene.set_free_body("item", resting + [0.0, 0.0, 0.1], cabinet_quat)  # above the named drawer, not in it
    scene.forward()
    assert not env.task.success(scene)
def test_place_wine_success_needs_the_bottle_resting_in_the_named_slot():
    """The bottle laid in each slot in turn (gripper open), then held 3 cm above the named one: only
    the named slot counts, and only with the bottle resting in it."""
    from act3d.sim.tasks.base import z_quat
    from act3d.sim.tasks.place_wine_at_rack_location import SLOTS

    env = SimEnv("place_wine_at_rack_location")
    env.reset(5, SLOTS.index("left"), cameras=False)
    task, scene = env.task, env.scene

    def lay(slot: str, lift: float = 0.0) -> None:
        named, task.slot = task.slot, slot
        centre, rack_yaw = task._slot(scene)
        task.slot = named
        scene.set_free_body("wine_bottle", centre + [0, 0, lift], z_quat(rack_yaw))
        scene.forward()

    for slot in SLOTS:
        lay(slot)
        assert task.success(scene) == (slot == "left"), slot
    lay("left", lift=0.03)
    assert not task.success(scene)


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


def _settle(env: SimEnv, steps: int = 20) -> None:
    """Let the objects move under gravity for ``steps`` control steps, the arm held still."""
def _settle(env: SimEnv, steps: int = 500) -> None:
    for _ in range(steps):
        env.executor.controller.hold_step()


def test_each_shape_falls_through_its_own_hole_and_not_through_the_round_one():
    from act3d.sim.tasks.place_shape_in_shape_sorter import SHAPE_H, SHAPES, SORTER_H, TABLE_TOP_Z, _name

    env = SimEnv("place_shape_in_shape_sorter")
    for v, shape in enumerate(SHAPES):
        env.reset(0, v, cameras=False)
        hole, yaw = env.task._hole(env.scene)
        env.scene.set_free_body(_name(shape), [*hole, TABLE_TOP_Z + SORTER_H + SHAPE_H + 0.005], z_quat(yaw))
        env.scene.forward()
        _settle(env)
        assert env.task.success(env.scene), shape
    # the cube (5.7 cm across its corners) over the cylinder's 4.8 cm hole stays on the plate
    env.reset(0, 0, cameras=False)
    env.task.shape = "cylinder"
    hole, yaw = env.task._hole(env.scene)
    env.task.shape = "cube"
    env.scene.set_free_body("cube", [*hole, TABLE_TOP_Z + SORTER_H + SHAPE_H + 0.005], z_quat(yaw))
    env.scene.forward()
    _settle(env)
    assert not env.task.success(env.scene)
    assert env.scene.body_pose("cube")[0][2] > TABLE_TOP_Z + SORTER_H


def test_a_bulb_let_go_in_the_socket_stays_seated_and_only_the_named_one_counts():
    from act3d.geometry import quat_to_matrix
    from act3d.sim.tasks.light_bulb_in import SOCKET_FLOOR

    env = SimEnv("light_bulb_in")
    env.reset(0, 0, cameras=False)
    lamp = env.scene.body_pose("lamp")[0]
    named, other = env.task.bulb, 1 - env.task.bulb
    env.scene.set_free_body(f"bulb{other}", lamp + [0, 0, SOCKET_FLOOR + 0.003], [0, 0, 0, 1])
    env.scene.forward()
    _settle(env)
    assert not env.task.success(env.scene)  # a bulb is in the lamp, but not the named one
    tilt = np.arccos(quat_to_matrix(env.scene.body_pose(f"bulb{other}")[1])[2, 2])
    assert tilt < np.deg2rad(5), tilt
    env.reset(0, 0, cameras=False)
    env.scene.set_free_body(f"bulb{named}", lamp + [0, 0, SOCKET_FLOOR + 0.003], [0, 0, 0, 1])
    env.scene.forward()
    _settle(env)
    assert env.task.success(env.scene)
def test_sweep_to_dustpan_of_size_needs_all_the_dirt_in_the_named_dustpan(envs):
    """Success: every particle over the named dustpan's floor; one left on the ramp, or all of them
    in the other dustpan, is not."""
    from act3d.geometry import quat_to_matrix
    from act3d.sim.tasks.sweep_to_dustpan_of_size import DEPTH, DIRT_HALF, LIP, N_DIRT, RAMP, SIZES

    env = envs["sweep_to_dustpan_of_size"]
    scene = env.scene

    def put_dirt(size: str, ramp_too: bool = False) -> bool:
        pan, quat = scene.body_pose(f"dustpan_{size}")
        R = quat_to_matrix(quat)
        for i in range(N_DIRT):
            local = [RAMP + DEPTH / 2 + (i - 2) * 0.018, 0.0, LIP + DIRT_HALF]
            if ramp_too and i == 0:
                local[0] = RAMP / 2
            scene.set_free_body(f"dirt{i}", pan + R @ local, quat)
        scene.forward()
        return env.task.success(scene)

    for v, size in enumerate(SIZES):
        env.reset(2, v, cameras=False)
        assert not env.task.success(scene)
        assert put_dirt(size), size
        assert not put_dirt(size, ramp_too=True), size
        assert not put_dirt(SIZES[1 - v]), size
def test_stack_cups_nest_one_nest_height_apart_and_success_needs_both(envs):
    """Cups dropped into one another settle NEST apart; success needs both others nested in the named cup."""
    from act3d.sim.tasks.stack_cups import NEST

    env = envs["stack_cups"]
    env.reset(0, 0, cameras=False)
    scene, task = env.scene, env.task
    base = scene.body_pose(f"cup{task.base}")[0]
    others = [i for i in range(3) if i != task.base]
    for level, i in enumerate(others, start=1):
        scene.set_free_body(f"cup{i}", base + [0.002, 0, level * NEST + 0.005], [0, 0, 0, 1])
    scene.forward()
    _settle(env)
    for level, i in enumerate(others, start=1):
        p = scene.body_pose(f"cup{i}")[0]
        assert abs(p[2] - base[2] - level * NEST) < 0.2 * NEST and np.linalg.norm((p - base)[:2]) < 0.003
    assert task.success(scene)
    scene.set_free_body(f"cup{others[1]}", base + [0, 0.15, 0], [0, 0, 0, 1])
    scene.forward()
    _settle(env, 100)
    assert not task.success(scene)


def test_place_cups_counts_cups_seated_in_the_sockets(envs):
    """A cup dropped into a socket settles NEST above its base and counts; one on the table does not."""
    from act3d.sim.tasks.stack_cups import NEST

    env = envs["place_cups"]
    env.reset(0, 1, cameras=False)  # 2 cups
    scene, task = env.scene, env.task
    sockets = task._sockets(scene)
    scene.set_free_body("cup0", sockets[2] + [0.002, 0, NEST + 0.005], [0, 0, 0, 1])
    scene.forward()
    _settle(env)
    p = scene.body_pose("cup0")[0]
    assert abs(p[2] - sockets[2][2] - NEST) < 0.2 * NEST and np.linalg.norm((p - sockets[2])[:2]) < 0.003
    assert not task.success(scene)  # one of two
    scene.set_free_body("cup1", sockets[0] + [0, -0.002, NEST + 0.005], [0, 0, 0, 1])
    scene.forward()
    _settle(env)
    assert task.success(scene)
def test_put_groceries_in_cupboard_items_match_their_models_and_the_others_are_stowed(envs):
    """Each item's coded bottom and top are those of its compiled model (robosuite's meshes as scaled
    here, or the box); a reset puts the named item and two others on the table, apart, and stows the
    rest out of view behind the room's wall."""
    import mujoco

    from act3d.sim.tasks import put_groceries_in_cupboard as groceries
    from act3d.sim.world.scene import TABLE_TOP_Z

    env = envs["put_groceries_in_cupboard"]
    m = env.scene.model
    for i, g in enumerate(groceries.GROCERIES):
        geom = m.geom(f"item{i}_geom").id
        if m.geom_type[geom] == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = m.geom_dataid[geom]
            verts = m.mesh_vert[m.mesh_vertadr[mesh]:m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
            R = np.empty(9)
            mujoco.mju_quat2Mat(R, m.geom_quat[geom])
            z = (verts @ R.reshape(3, 3).T + m.geom_pos[geom])[:, 2]
        else:
            z = np.array([-1.0, 1.0]) * m.geom_size[geom][2]
        assert abs(z.min() - g.bottom) < 1e-3 and abs(z.max() - g.top) < 1e-3, g.name
    for seed in range(3):
        env.reset(seed, 4, cameras=False)
        task = env.task
        assert task.on_table[0] == 4 and len(set(task.on_table)) == groceries.N_ON_TABLE
        spots = []
        for i, g in enumerate(groceries.GROCERIES):
            pos = env.scene.body_pose(f"item{i}")[0]
            if i in task.on_table:
                assert abs(pos[2] + g.bottom - TABLE_TOP_Z) < 5e-3, g.name  # resting (meshes sink up to 4 mm)
                spots.append(pos[:2])
            else:
                assert pos[1] > groceries.STOWED_Y - 0.1, g.name
        gaps = [np.linalg.norm(a - b) for k, a in enumerate(spots) for b in spots[k + 1:]]
        assert min(gaps) >= groceries.SPACING - 0.01


def test_a_crowded_layout_is_started_again_instead_of_failing_and_a_complete_one_is_unchanged():
    from act3d.sim.tasks.base import sample_positions

    region, n, gap = ((0.0, 0.2), (0.0, 0.4)), 3, 0.15  # stack_cups' 20 x 40 cm region, 3 cups 15 cm apart
    stuck = []
    for seed in range(200):
        try:
            first = sample_positions(np.random.default_rng(seed), n, gap, region, restarts=0)
        except RuntimeError:
            stuck.append(seed)
            continue
        # a layout complete in its first attempt: the same positions and the same draws with restarts
        rng = np.random.default_rng(seed)
        again = sample_positions(rng, n, gap, region)
        assert np.array_equal(np.stack(first), np.stack(again))
        rng0 = np.random.default_rng(seed)
        sample_positions(rng0, n, gap, region, restarts=0)
        assert rng.uniform() == rng0.uniform()
    assert stuck, "the greedy placement should get stuck for some seed in this tight region"
    for seed in stuck:
        points = np.stack(sample_positions(np.random.default_rng(seed), n, gap, region))
        assert np.all((points >= [0.0, 0.0]) & (points <= [0.2, 0.4]))
        dists = np.linalg.norm(points[:, None] - points[None], axis=-1)[np.triu_indices(n, 1)]
        assert np.all(dists >= gap)


def test_stack_cups_resets_on_the_evaluation_seed_whose_layout_once_got_stuck(envs):
    env = envs["stack_cups"]
    env.reset(1_000_032, 7, cameras=False)  # raised "could not place 3 objects 0.15 m apart" before restarts
    a = _snapshot(env)
    env.reset(1_000_032, 7, cameras=False)
    assert np.array_equal(a, _snapshot(env))
