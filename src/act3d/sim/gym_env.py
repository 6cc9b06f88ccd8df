"""Gymnasium environments for the benchmark's tasks: ``act3d/<task>-v0`` for each of the 25 tasks (the 8 of
``act3d8`` and the 18 of ``peract18``, which share ``open_drawer``), a thin adapter over :class:`SimEnv`.

Importing this module registers the ids (``gymnasium.make("act3d.sim.gym_env:act3d/open_drawer-v0")`` imports
it for you)::

    import gymnasium
    import act3d.sim.gym_env  # noqa: F401  (registers act3d/<task>-v0)

    env = gymnasium.make("act3d/open_drawer-v0", image_size=128, render_mode="rgb_array")
    obs, info = env.reset(seed=1_000_000, options={"variation": 0})

- **Action**: one keypose, executed by the project's motion planner (IK, straight line or RRTConnect, joint
  tracking, then the gripper: :class:`~act3d.sim.motion.executor.KeyposeExecutor`), a ``Dict`` of ``position``
  (3,) metres in the world (= robot base) frame inside :data:`ACTION_LOWER` .. :data:`ACTION_UPPER`, ``quat``
  (4,) xyzw unit quaternion (:class:`UnitQuaternion`: within :data:`QUAT_TOL` of norm 1, the executor's
  tolerance), ``gripper_open`` and ``ignore_collisions`` (``Discrete(2)``: 1 = open / ignore). An invalid action
  (NaN, a non-unit quaternion, a position outside the box, a missing or unknown entry) raises
  :class:`~act3d.errors.ActionError` naming the entry; ``act3d eval`` instead executes such a keypose as a
  failed one (``invalid_keypose``).
- **Observation**: a ``Dict``: ``cameras`` (per camera ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32
  metres with 0 = invalid, ``intrinsics`` (3, 3) pixels, ``extrinsics`` (4, 4) T_world_camera in OpenCV axes),
  ``ee_position`` (3,), ``ee_quat`` (4,) xyzw, ``gripper_open`` (1,) (1 = open, the commanded state) and
  ``instruction`` (a ``Text`` space). ``cameras=()`` observes no cameras (as ``act3d sim eval --no-cameras``;
  the observation then has no ``cameras`` entry).
- **Reward** 1 on the step that succeeds, else 0. ``terminated`` on success (the task's condition at any
  control step); ``truncated`` after ``max_keyposes`` (25) executed keyposes, or at ``act3d eval``'s early stop
  (``stop_on_repeat``: the action repeats the previous one, which changed nothing; it is not executed).
- **info**: ``task``, ``seed``, ``variation``, ``keyposes`` (executed so far), ``is_success``, ``stop``
  (None, ``success``, ``max_keyposes`` or ``repeated_keypose``), ``planner_failures`` (keyposes so far the
  planner could not reach: ``ik_failed``, ``goal_in_collision``, ``no_path``); after a step ``execution`` (the
  planner outcome: ``success``, ``reason``, ``planner``, ``control_steps``, ``position_error``,
  ``rotation_error``, ``backoff``, ``scene_changed``; None when the early stop ended the episode without
  executing); when an episode ends without success, ``failure`` (:func:`act3d.sim.runner.failures.categorise`'s
  result against the expert's keyposes taken at reset) and ``failure_category`` (its ``category``), else None.
- **Seeds** follow Gymnasium: ``reset(seed=s, options={"variation": v})`` starts the episode of
  ``SimEnv.reset(s, v)`` (``v`` omitted: drawn from the seed, as ``SimEnv`` does), and seeds ``np_random``;
  ``reset()`` without a seed draws the simulator seed from ``np_random``. Episode i of ``act3d eval --seed k``
  is ``reset(seed=1_000_000 + k + i, options={"variation": i % num_variations})`` (``info["num_variations"]``).

``gymnasium.make_vec("act3d/<task>-v0", num_envs=n)`` batches the spaces (the quaternion's stays a unit-quaternion
space). Every array returned is new (nothing returned is reused by a later call). The environment is deterministic
under a seed (``check_env`` checks it; the motion planner's budget is a number of collision checks, not seconds).
"""

from __future__ import annotations

import copy
import string
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.vector.utils import batch_space

from act3d.errors import ActionError, ConfigError
from act3d.geometry import intrinsics_from_fovy
from act3d.sim.env import EnvConfig, SimEnv
from act3d.sim.runner.evaluate import PLANNER_FAILURES, same_keypose
from act3d.sim.runner.failures import categorise, object_points
from act3d.sim.tasks import TASKS
from act3d.sim.world.cameras import CameraRenderer
from act3d.types import CameraObservation, Keypose, Observation

#: the id of a task's environment
ENV_ID = "act3d/{task}-v0"
#: the box (metres, world = robot base frame) an action's position must lie in, around the table (its top spans
#: x 0.16 to 0.96 and y -0.5 to 0.5 at z -0.112): from the robot's base to 4 cm past the table's far edge, 10 cm
#: past either side, from 9 cm below the table top to 0.8 m above the base. The expert keyposes of 8 episodes
#: of each of the 25 tasks (with those for distractors and equivalent orders) all lay at least 10 cm inside it.
#: The arm does not reach all of it: an unreachable keypose is a planner failure (``ik_failed``), not an error.
ACTION_LOWER = (0.0, -0.6, -0.2)
ACTION_UPPER = (1.0, 0.6, 0.8)
#: how far from 1 an action's quaternion norm may be (the executor's tolerance; it normalises the quaternion)
QUAT_TOL = 0.05
#: the keypose limit of ``act3d eval`` (``max_keyposes``)
MAX_KEYPOSES = 25
#: the instruction's ``Text`` space: at most this many characters of :data:`INSTRUCTION_CHARSET`
MAX_INSTRUCTION_CHARS = 512
INSTRUCTION_CHARSET = string.ascii_letters + string.digits + string.punctuation + " "
#: bounds of the observation entries that have no natural ones (metres): the end effector, camera poses
EE_BOUND = 2.0
EXTRINSICS_BOUND = 10.0
ACTION_KEYS = ("position", "quat", "gripper_open", "ignore_collisions")


class UnitQuaternion(spaces.Box):
    """A ``Box(-1, 1, (*batch, 4), float64)`` of unit quaternions (xyzw): it samples uniformly on the unit sphere
    and contains only quaternions within ``tol`` of norm 1. ``batch``: leading dimensions (a vector
    environment's batched action space: :func:`gymnasium.vector.utils.batch_space` keeps it a UnitQuaternion)."""

    def __init__(self, tol: float = QUAT_TOL, batch: tuple[int, ...] = (),
                 seed: int | np.random.Generator | None = None):
        super().__init__(-1.0, 1.0, (*batch, 4), np.float64, seed=seed)
        self.tol = tol

    def sample(self, mask: None = None, probability: None = None) -> np.ndarray:
        if mask is not None or probability is not None:
            raise gym.error.Error("UnitQuaternion.sample: masks are not supported")
        q = self.np_random.normal(size=self.shape)
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    def contains(self, x: Any) -> bool:
        if not super().contains(x):
            return False
        return bool(np.all(np.abs(np.linalg.norm(np.asarray(x, np.float64), axis=-1) - 1.0) <= self.tol))

    def __repr__(self) -> str:
        return f"UnitQuaternion(tol={self.tol}, shape={self.shape})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, UnitQuaternion) and self.tol == other.tol and self.shape == other.shape


@batch_space.register(UnitQuaternion)
def _batch_unit_quaternion(space: UnitQuaternion, n: int = 1) -> UnitQuaternion:
    return UnitQuaternion(space.tol, (n, *space.shape[:-1]), seed=copy.deepcopy(space.np_random))


def _vector(action: Mapping, key: str, n: int) -> np.ndarray:
    try:
        if action[key] is None or isinstance(action[key], str | bytes):
            raise TypeError
        value = np.asarray(action[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise ActionError(key, f"expected {n} numbers, got {action[key]!r}") from None
    if value.shape != (n,):
        raise ActionError(key, f"expected shape ({n},), got {list(value.shape)}")
    if not np.all(np.isfinite(value)):
        raise ActionError(key, f"expected {n} finite numbers, got {value.tolist()}")
    return value


def _flag(action: Mapping, key: str) -> bool:
    value = action[key]
    array = np.asarray(value) if isinstance(value, np.ndarray | np.generic | bool | int | float) else None
    if array is None or array.size != 1 or array.dtype.kind not in "biuf" or float(array.reshape(-1)[0]) not in (0, 1):
        raise ActionError(key, f"expected 0 or 1 (or a bool), got {value!r}")
    return bool(array.reshape(-1)[0])


def action_to_keypose(action: Mapping, lower=ACTION_LOWER, upper=ACTION_UPPER) -> Keypose:
    """A validated action (the action space's ``Dict``) -> :class:`Keypose` (position and quaternion as given,
    float64; the executor normalises the quaternion). Raises :class:`ActionError` naming the entry."""
    if not isinstance(action, Mapping):
        raise ActionError(None, f"expected a dict with {list(ACTION_KEYS)}, got {type(action).__name__}")
    unknown = [k for k in action if k not in ACTION_KEYS]
    if unknown:
        raise ActionError(str(unknown[0]), f"unknown entry (expected {list(ACTION_KEYS)})")
    missing = [k for k in ACTION_KEYS if k not in action]
    if missing:
        raise ActionError(missing[0], "missing")
    position = _vector(action, "position", 3)
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    if np.any(position < lo) or np.any(position > hi):
        raise ActionError("position", f"{position.tolist()} lies outside the workspace box {lo.tolist()} .. "
                                      f"{hi.tolist()} (metres, robot base frame)")
    quat = _vector(action, "quat", 4)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUAT_TOL:
        raise ActionError("quat", f"expected a unit quaternion (x, y, z, w), got {quat.tolist()} (norm {norm:.4f})")
    return Keypose(position, quat, _flag(action, "gripper_open"), _flag(action, "ignore_collisions"))


def keypose_to_action(keypose: Keypose) -> dict:
    """A :class:`Keypose` (e.g. a policy's prediction) -> an action of the action space."""
    return {"position": np.asarray(keypose.position, np.float64).copy(),
            "quat": np.asarray(keypose.quat, np.float64).copy(),
            "gripper_open": np.int64(bool(keypose.gripper_open)),
            "ignore_collisions": np.int64(bool(keypose.ignore_collisions))}


def to_observation(obs: Mapping) -> Observation:
    """An observation of these environments -> :class:`act3d.types.Observation` (what ``Act3DPolicy.predict``
    and the policy server take)."""
    cameras = {name: CameraObservation(v["rgb"], v["depth"], v["intrinsics"], v["extrinsics"])
               for name, v in obs.get("cameras", {}).items()}
    return Observation(cameras, obs["instruction"], np.asarray(obs["ee_position"], np.float64),
                       np.asarray(obs["ee_quat"], np.float64), float(np.asarray(obs["gripper_open"]).reshape(-1)[0]))


def _number(x: float) -> float | None:
    """A float for ``info``: NaN (not measured) as None, so that infos compare equal."""
    return None if x is None or not np.isfinite(x) else float(x)


class Act3DEnv(gym.Env):
    """One task of the benchmark as a Gymnasium environment (module docstring).

    task: a task name (:data:`act3d.sim.tasks.TASKS`). render_mode: None or ``rgb_array`` (the
    ``render_camera``'s image, ``image_size`` square). cameras: the cameras observed (None: every camera of the
    config, ``front``, ``left_shoulder``, ``right_shoulder``, ``wrist``; ``()``: none). image_size,
    render_quality, camera_noise: :class:`~act3d.sim.env.EnvConfig`'s (None: ``config``'s, default
    :class:`EnvConfig`'s). max_keyposes: executed keyposes before ``truncated``. stop_on_repeat: ``act3d eval``'s
    early stop. config: the whole :class:`EnvConfig` (planner and controller settings included).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, task: str, render_mode: str | None = None, image_size: int | None = None,
                 cameras: Sequence[str] | None = None, render_quality: str | None = None,
                 camera_noise: float | None = None, max_keyposes: int = MAX_KEYPOSES, stop_on_repeat: bool = True,
                 render_camera: str = "front", config: EnvConfig | None = None):
        if task not in TASKS:
            raise ConfigError(f"task: unknown {task!r}; valid tasks: {', '.join(sorted(TASKS))}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode: expected None or one of {self.metadata['render_modes']}, "
                              f"got {render_mode!r}")
        if not (isinstance(max_keyposes, int) and max_keyposes >= 1):
            raise ConfigError(f"max_keyposes: expected an integer >= 1, got {max_keyposes!r}")
        config = config or EnvConfig()
        changes = {"image_size": image_size, "render_quality": render_quality, "camera_noise": camera_noise}
        config = replace(config, **{k: v for k, v in changes.items() if v is not None})
        names = [c.name for c in config.cameras]
        cameras = tuple(names if cameras is None else cameras)
        for name in (*cameras, render_camera):
            if name not in names:
                raise ConfigError(f"cameras: unknown camera {name!r} (the scene has {names})")
        if len(set(cameras)) != len(cameras):
            raise ConfigError(f"cameras: {list(cameras)} names a camera twice")
        self.task, self.render_mode, self.cameras = task, render_mode, cameras
        self.render_camera, self.max_keyposes, self.stop_on_repeat = render_camera, max_keyposes, stop_on_repeat
        self.sim = SimEnv(task, config)
        self._renderers: dict[tuple[str, ...], CameraRenderer] = {}
        self._views: dict[str, CameraObservation] = {}
        self._obs: dict | None = None
        self._done: bool | None = None  # None: not reset yet
        self.action_space = spaces.Dict({
            "position": spaces.Box(np.array(ACTION_LOWER), np.array(ACTION_UPPER), (3,), np.float64),
            "quat": UnitQuaternion(),
            "gripper_open": spaces.Discrete(2),
            "ignore_collisions": spaces.Discrete(2),
        })
        s = config.image_size
        model = self.sim.scene.model
        far = float(model.vis.map.zfar * model.stat.extent)
        camera_spaces = {}
        for spec in config.cameras:
            if spec.name in cameras:
                k_max = 2 * float(np.max(intrinsics_from_fovy(spec.fovy, s, s)))
                camera_spaces[spec.name] = spaces.Dict({
                    "rgb": spaces.Box(0, 255, (s, s, 3), np.uint8),
                    "depth": spaces.Box(0.0, far, (s, s), np.float32),
                    "intrinsics": spaces.Box(0.0, k_max, (3, 3), np.float64),
                    "extrinsics": spaces.Box(-EXTRINSICS_BOUND, EXTRINSICS_BOUND, (4, 4), np.float64),
                })
        observation = {"cameras": spaces.Dict({name: camera_spaces[name] for name in cameras})} if cameras else {}
        self.observation_space = spaces.Dict({
            **observation,
            "ee_position": spaces.Box(-EE_BOUND, EE_BOUND, (3,), np.float64),
            "ee_quat": spaces.Box(-1.0, 1.0, (4,), np.float64),
            "gripper_open": spaces.Box(0.0, 1.0, (1,), np.float64),
            "instruction": spaces.Text(MAX_INSTRUCTION_CHARS, min_length=1, charset=INSTRUCTION_CHARSET),
        })

    @property
    def num_variations(self) -> int:
        return self.sim.num_variations

    # -- observations -------------------------------------------------------------------------------

    def _render(self, names: tuple[str, ...]) -> dict[str, CameraObservation]:
        if names not in self._renderers:
            s = self.sim.config.image_size
            self._renderers[names] = CameraRenderer(self.sim.scene.model, names, s, s)
        return self._renderers[names].render(self.sim.scene.data)

    def _observe(self) -> None:
        """The current state into ``self._obs`` (kept here; callers get copies)."""
        proprio = self.sim.observe(cameras=False)
        self._views = self._render(self.cameras) if self.cameras else {}
        views = {name: {"rgb": v.rgb, "depth": v.depth, "intrinsics": v.intrinsics, "extrinsics": v.extrinsics}
                 for name, v in self._views.items()}
        self._obs = {
            **({"cameras": views} if self.cameras else {}),
            "ee_position": np.asarray(proprio.ee_position, np.float64).copy(),
            "ee_quat": np.asarray(proprio.ee_quat, np.float64).copy(),
            "gripper_open": np.array([proprio.gripper_open], np.float64),
            "instruction": proprio.instruction,
        }

    def _info(self) -> dict:
        reasons = [r.reason for r in self._results if not r.success]
        return {"task": self.task, "seed": self.sim.seed, "variation": self.sim.variation,
                "num_variations": self.num_variations, "keyposes": len(self._keyposes),
                "is_success": bool(self.sim.success), "stop": None,
                "planner_failures": sum(r in PLANNER_FAILURES for r in reasons)}

    # -- the Gymnasium API ----------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """A new episode: ``seed`` None draws the simulator seed from ``np_random``; ``options={"variation": v}``
        picks the variation (omitted or None: drawn from the seed, as :meth:`SimEnv.reset` does)."""
        super().reset(seed=seed)
        options = dict(options or {})
        variation = options.pop("variation", None)
        if options:
            raise ConfigError(f"options: unknown {sorted(options)} (known: ['variation'])")
        if variation is not None:
            if isinstance(variation, bool) or not isinstance(variation, int | np.integer):
                raise ConfigError(f"options['variation']: expected an integer, got {variation!r}")
            variation = int(variation)
        sim_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
        self.sim.reset(sim_seed, variation, cameras=False)
        # what the failure categories compare against, taken at reset as act3d eval does
        self._plans, self._objects = self.sim.expert_plans(), object_points(self.task, self.sim)
        self._keyposes: list[Keypose] = []
        self._results: list = []
        self._unchanged, self._done = False, False
        self._observe()
        return copy.deepcopy(self._obs), self._info()

    def step(self, action: Mapping) -> tuple[dict, float, bool, bool, dict]:
        """Execute one keypose; raises :class:`~act3d.errors.ActionError` on an invalid action."""
        if self._done is None:
            raise ResetNeeded("call reset() before step()")
        if self._done:
            raise ResetNeeded("the episode is over (terminated or truncated): call reset()")
        keypose = action_to_keypose(action)
        if self.stop_on_repeat and self._unchanged and same_keypose(keypose, self._keyposes[-1]):
            return self._end(False, "repeated_keypose", None)
        result = self.sim.step(keypose)
        self._keyposes.append(keypose)
        self._results.append(result)
        self._unchanged = not result.scene_changed
        if result.control_steps > 0:  # else nothing moved: the observation is the previous one
            self._observe()
        execution = {"success": bool(result.success), "reason": result.reason, "planner": result.planner,
                     "control_steps": int(result.control_steps), "position_error": _number(result.position_error),
                     "rotation_error": _number(result.rotation_error), "backoff": float(result.backoff),
                     "scene_changed": result.scene_changed}
        if self.sim.success:
            return self._end(True, "success", execution)
        if len(self._keyposes) >= self.max_keyposes:
            return self._end(False, "max_keyposes", execution)
        info = {**self._info(), "execution": execution, "failure": None, "failure_category": None}
        return copy.deepcopy(self._obs), 0.0, False, False, info

    def _end(self, success: bool, stop: str, execution: dict | None) -> tuple[dict, float, bool, bool, dict]:
        self._done = True
        failure = None if success else categorise(
            self.task, self._plans.expert, self._objects, self._keyposes,
            [None if r.success else r.reason for r in self._results], self._plans.distractors,
            self._plans.equivalents)
        info = {**self._info(), "stop": stop, "execution": execution, "failure": failure,
                "failure_category": None if failure is None else failure["category"]}
        return copy.deepcopy(self._obs), float(success), success, not success, info

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the ``render_camera``'s (H, W, 3) uint8 image of the current state; None otherwise."""
        if self.render_mode is None:
            return None
        if self._done is None:
            raise ResetNeeded("call reset() before render()")
        if self.render_camera in self._views:
            return self._views[self.render_camera].rgb.copy()
        return self._render((self.render_camera,))[self.render_camera].rgb

    def close(self) -> None:
        """Free the renderers (safe to call more than once)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
        self.sim.close()


def register_envs() -> list[str]:
    """Register ``act3d/<task>-v0`` for every task (again: no-op) and return the ids."""
    ids = []
    for task in TASKS:
        env_id = ENV_ID.format(task=task)
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=f"{__name__}:Act3DEnv", kwargs={"task": task})
        ids.append(env_id)
    return ids


register_envs()
