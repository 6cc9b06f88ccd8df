"""The Gymnasium environments (act3d.sim.gym_env): every task registered and passing Gymnasium's own
``check_env``; invalid actions refused naming the field; ``reset(seed, variation)`` is the simulator's episode;
and a scripted policy gets the same episode outcomes through ``gymnasium.make`` as through ``act3d eval``'s
``evaluate`` on the same seeds (successes, early stops, keypose limits, failure categories)."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import act3d.sim.gym_env as gym_env
from act3d.errors import ActionError, ConfigError
from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig, SimEnv
from act3d.sim.motion.controller import ControlConfig
from act3d.sim.runner.evaluate import evaluate
from act3d.sim.suites import SUITES
from act3d.types import Keypose

ALL_TASKS = sorted({t for tasks in SUITES.values() for t in tasks})
#: check_env's one expected warning: the keypose's position box is in metres, not normalised to [-1, 1]
EXPECTED_WARNINGS = ("we recommend using a symmetric and normalized space",)


def checked(env: gym.Env, **options) -> None:
    """``check_env`` on ``env``, failing on any warning but the expected one (the passive checker only warns,
    e.g. when an observation is not in the observation space)."""
    env.action_space.seed(0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, **options)
    unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_WARNINGS)]
    assert not unexpected, unexpected


def test_every_task_of_both_suites_is_registered():
    assert len(ALL_TASKS) == 25
    ids = gym_env.register_envs()  # registering again is a no-op
    assert sorted(ids) == sorted(f"act3d/{t}-v0" for t in ALL_TASKS)
    assert all(gym.spec(i).entry_point == "act3d.sim.gym_env:Act3DEnv" for i in ids)
    # in a fresh interpreter, the module-qualified id imports the module itself: no import first
    code = ("import gymnasium; env = gymnasium.make('act3d.sim.gym_env:act3d/push_button-v0', cameras=()); "
            "print(env.spec.id, env.unwrapped.task)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["act3d/push_button-v0", "push_button"]


def test_the_issues_example_makes_a_rendering_environment():
    env = gym.make("act3d/open_drawer-v0", image_size=128, render_mode="rgb_array")
    try:
        obs, info = env.reset(seed=3)
        assert set(obs["cameras"]) == {"front", "left_shoulder", "right_shoulder", "wrist"}
        assert obs["cameras"]["wrist"]["rgb"].shape == (128, 128, 3) and env.render().shape == (128, 128, 3)
        assert obs in env.observation_space and info["num_variations"] == 3
    finally:
        env.close()


def test_check_env_with_the_default_config_every_camera_and_rendering():
    env = gym.make("act3d/open_drawer-v0", image_size=64, render_mode="rgb_array", render_quality="fast")
    try:
        checked(env)
    finally:
        env.close()


#: check_env's random keyposes are mostly long moves (half of them at the slow contact speed of
#: ignore_collisions), about 0.4 s of physics each with the default controller; on every task the check runs with
#: the arm's speed limits raised 4x (the same code paths, a quarter of the simulated time)
FAST_ARM = EnvConfig(control=ControlConfig(max_velocity=4.0, contact_velocity=4.0, max_acceleration=16.0))


@pytest.mark.slow
@pytest.mark.parametrize("task", ALL_TASKS)
def test_check_env_on_every_task(task):
    """Without cameras and rendering (the same for every task: checked above), and without the check of closing
    twice (it builds another environment: checked above), the rest of the check in full."""
    env = gym.make(f"act3d/{task}-v0", cameras=(), config=FAST_ARM)
    try:
        checked(env, skip_render_check=True, skip_close_check=True)
    finally:
        env.close()


@pytest.fixture(scope="module")
def reach():
    env = gym.make("act3d/reach_target-v0", cameras=("front",), image_size=32, render_quality="fast")
    yield env
    env.close()


def valid_action(env) -> dict:
    pos = env.unwrapped.sim.scene.ee_pose()[0]
    return {"position": pos + [0.0, 0.0, 0.02], "quat": np.array([1.0, 0.0, 0.0, 0.0]), "gripper_open": 1,
            "ignore_collisions": 0}


@pytest.mark.parametrize("change, field, match", [
    ({"position": [0.5, np.nan, 0.2]}, "position", "finite"),
    ({"position": [0.5, 0.0]}, "position", r"shape \(3,\)"),
    ({"position": [2.0, 0.0, 0.2]}, "position", "outside the workspace box"),
    ({"quat": [1.0, 1.0, 0.0, 0.0]}, "quat", r"unit quaternion .*norm 1.41"),
    ({"quat": [np.inf, 0.0, 0.0, 1.0]}, "quat", "finite"),
    ({"gripper_open": 2}, "gripper_open", "0 or 1"),
    ({"ignore_collisions": "yes"}, "ignore_collisions", "0 or 1"),
    ({"speed": 1.0}, "speed", "unknown entry"),
    ({"quat": None}, "quat", "expected 4 numbers"),
    ({"quat": "wxyz"}, "quat", "expected 4 numbers"),
])
def test_an_invalid_action_raises_naming_the_field(reach, change, field, match):
    reach.reset(seed=0)
    action = {**valid_action(reach), **change}
    with pytest.raises(ActionError, match=rf"action\['{field}'\]: .*{match}") as err:
        reach.step(action)
    assert err.value.field == field
    with pytest.raises(ActionError, match=r"^action: expected a dict") as err:
        reach.step([0.5, 0.0, 0.2])
    assert err.value.field is None
    missing = {k: v for k, v in valid_action(reach).items() if k != "gripper_open"}
    with pytest.raises(ActionError, match=r"action\['gripper_open'\]: missing"):
        reach.step(missing)
    _, _, _, _, info = reach.step(valid_action(reach))  # refused actions executed nothing
    assert info["keyposes"] == 1 and info["execution"]["control_steps"] > 0


def test_order_options_and_configuration_errors(reach):
    env = gym.make("act3d/push_button-v0", cameras=())
    with pytest.raises(ResetNeeded):
        env.unwrapped.step(valid_action(env))
    env.close()
    with pytest.raises(ConfigError, match="variation must be in"):
        reach.reset(seed=0, options={"variation": 99})
    with pytest.raises(ConfigError, match="options: unknown"):
        reach.reset(seed=0, options={"colour": "red"})
    for kwargs, match in [({"cameras": ("top",)}, "unknown camera 'top'"), ({"render_mode": "ansi"}, "render_mode"),
                          ({"max_keyposes": 0}, "max_keyposes"), ({"task": "fly"}, "unknown 'fly'")]:
        with pytest.raises(ConfigError, match=match):
            gym_env.Act3DEnv(**{"task": "push_button", **kwargs})


def test_reset_starts_the_simulators_episode_for_that_seed_and_variation(reach):
    sim = SimEnv("reach_target", EnvConfig(image_size=32, render_quality="fast"))
    try:
        for seed, variation in [(EVAL_SEED_OFFSET + 4, 4), (17, None)]:
            obs, info = reach.reset(seed=seed, options={"variation": variation})
            want = sim.reset(seed, variation)
            assert np.array_equal(reach.unwrapped.sim.scene.data.qpos, sim.scene.data.qpos)
            assert (info["seed"], info["variation"]) == (seed, sim.variation)
            assert obs["instruction"] == want.instruction
            assert np.array_equal(obs["ee_position"], want.ee_position) and np.array_equal(obs["ee_quat"],
                                                                                         want.ee_quat)
            front = want.cameras["front"]
            for key in ("rgb", "depth", "intrinsics", "extrinsics"):
                assert np.array_equal(obs["cameras"]["front"][key], getattr(front, key)), key
        # no seed: the simulator seed comes from np_random, so a seeded reset fixes the episodes after it
        reach.reset(seed=5)
        first = [reach.reset()[1]["seed"] for _ in range(2)]
        reach.reset(seed=5)
        assert [reach.reset()[1]["seed"] for _ in range(2)] == first and first[0] != first[1]
    finally:
        sim.close()


class ScriptedPolicy:
    """A deterministic scripted policy (``callable(env)`` for evaluate), one behaviour per episode by its
    simulator seed: seed % 3 == 0 the expert (succeeds); 1 the expert's first keypose, then the same again
    (act3d eval's early stop); 2 the expert's first keypose, then alternating it with a keypose 5 cm above it
    (runs into the keypose limit)."""

    def __init__(self, env: SimEnv):
        self.env = env
        self.plan: list[Keypose] | None = None
        self.calls = 0

    def reset(self) -> None:
        self.plan, self.calls = None, 0

    def predict(self, observation) -> Keypose:
        if self.plan is None:
            self.plan = self.env.task.expert(self.env.scene)
        i, mode = self.calls, self.env.seed % 3
        self.calls += 1
        if mode == 0:
            return self.plan[min(i, len(self.plan) - 1)]
        first = self.plan[0]
        if mode == 1 or i % 2 == 0:
            return first
        return Keypose(first.position + [0.0, 0.0, 0.05], first.quat, first.gripper_open, first.ignore_collisions)


def scripted_factory(env: SimEnv) -> ScriptedPolicy:
    """evaluate's policy factory (a class has ``predict`` itself, so evaluate would take it for a policy)."""
    return ScriptedPolicy(env)


def gym_episode(env: gym.Env, policy: ScriptedPolicy, seed: int, variation: int) -> dict:
    obs, info = env.reset(seed=seed, options={"variation": variation})
    policy.reset()
    rewards = []
    while True:
        keypose = policy.predict(obs)
        obs, reward, terminated, truncated, info = env.step(gym_env.keypose_to_action(keypose))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated == info["is_success"] == (info["stop"] == "success") and truncated == (not terminated)
    assert sum(rewards) == float(terminated) and rewards[-1] == float(terminated)
    return info


def test_the_gymnasium_path_gives_act3d_evals_episode_outcomes():
    tasks, episodes, seed, max_keyposes = ["reach_target", "push_button", "pick_and_lift", "open_drawer"], 3, 7, 6
    config = EnvConfig(image_size=32, render_quality="fast")
    want = evaluate(scripted_factory, tasks, episodes=episodes, seed=seed, cameras=False, config=config,
                    max_keyposes=max_keyposes)["episodes"]
    assert {r["stop"] for r in want} == {"success", "repeated_keypose", "max_keyposes"}  # every ending is compared
    assert len({r["failure"]["category"] for r in want if r["failure"]}) >= 2
    got = []
    for task in tasks:
        env = gym.make(f"act3d/{task}-v0", cameras=(), config=config, max_keyposes=max_keyposes)
        policy = ScriptedPolicy(env.unwrapped.sim)
        for i in range(episodes):  # act3d eval's episode i: seed EVAL_SEED_OFFSET + seed + i, variation i % n
            got.append(gym_episode(env, policy, EVAL_SEED_OFFSET + seed + i, i % env.unwrapped.num_variations))
        env.close()
    for w, g in zip(want, got, strict=True):
        assert (g["task"], g["seed"], g["variation"]) == (w["task"], w["seed"], w["variation"])
        assert (g["is_success"], g["keyposes"], g["stop"], g["planner_failures"]) == (
            w["success"], w["keyposes"], w["stop"], w["planner_failures"]), (w, g)
        assert g["failure"] == w["failure"] and g["failure_category"] == (w["failure"] or {}).get("category")


def test_truncated_episodes_refuse_further_steps(reach):
    env = gym.make("act3d/reach_target-v0", cameras=(), max_keyposes=1, stop_on_repeat=False)
    try:
        env.reset(seed=2)
        _, reward, terminated, truncated, info = env.step(valid_action(env))
        assert (reward, terminated, truncated, info["stop"]) == (0.0, False, True, "max_keyposes")
        assert info["failure_category"] is not None and info["failure"]["category"] == info["failure_category"]
        with pytest.raises(ResetNeeded, match="episode is over"):
            env.step(valid_action(env))
    finally:
        env.close()


def test_observations_convert_to_the_policys_type(reach):
    obs, _ = reach.reset(seed=1)
    o = gym_env.to_observation(obs)
    assert list(o.cameras) == ["front"] and o.instruction == obs["instruction"] and o.gripper_open == 1.0
    kp = gym_env.action_to_keypose(gym_env.keypose_to_action(Keypose(np.array([0.5, 0.0, 0.1]),
                                                                     np.array([0.0, 1.0, 0.0, 0.0]), False, True)))
    assert kp.position.tolist() == [0.5, 0.0, 0.1] and (kp.gripper_open, kp.ignore_collisions) == (False, True)


def test_a_vector_environment_batches_the_spaces():
    envs = gym.make_vec("act3d/push_button-v0", num_envs=2, vectorization_mode="sync", cameras=())
    try:
        obs, info = envs.reset(seed=[EVAL_SEED_OFFSET, EVAL_SEED_OFFSET + 1])
        assert info["seed"].tolist() == [EVAL_SEED_OFFSET, EVAL_SEED_OFFSET + 1] and len(obs["instruction"]) == 2
        envs.action_space.seed(0)
        sample = envs.action_space.sample()
        assert sample in envs.action_space and np.allclose(np.linalg.norm(sample["quat"], axis=-1), 1.0)
        up = obs["ee_position"] + [0.0, 0.0, 0.02]
        action = {"position": up, "quat": np.array([[1.0, 0.0, 0.0, 0.0]] * 2), "gripper_open": np.array([1, 1]),
                  "ignore_collisions": np.array([0, 0])}
        _, reward, terminated, truncated, info = envs.step(action)
        assert info["keyposes"].tolist() == [1, 1] and not terminated.any() and not truncated.any()
    finally:
        envs.close()
