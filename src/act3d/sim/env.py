"""One task's simulated episode: reset from a seed, observe (four RGB-D views + proprioception),
execute keyposes, latch success (checked after every control step).

:class:`SimEnv` is the one door to the simulator for everything above it (the benchmark runner, the
policy-server robot, the viewer): it also reports whether a keypose changed the scene
(:attr:`~act3d.sim.motion.executor.ExecutionResult.scene_changed`), what the scripted expert would do in the
episode (:meth:`SimEnv.expert_plans`) and where named objects are (:meth:`SimEnv.object_centres`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from act3d.errors import ConfigError
from act3d.sim.motion.controller import ControlConfig
from act3d.sim.motion.executor import ExecutionResult, KeyposeExecutor
from act3d.sim.motion.planner import PlannerConfig
from act3d.sim.tasks import get_task
from act3d.sim.world.cameras import (
    DEFAULT_CAMERAS,
    CameraRenderer,
    CameraSpec,
    perturb_cameras,
    set_camera_pose,
    swing_cameras,
)
from act3d.sim.world.render_quality import DEFAULT_RENDER_QUALITY
from act3d.sim.world.scene import Scene, build_model
from act3d.types import Keypose, Observation

#: Evaluation seeds start here, so they never meet training seeds (0 .. EVAL_SEED_OFFSET - 1).
EVAL_SEED_OFFSET = 1_000_000
#: the random stream of the camera swing's signs: np.random.default_rng([seed, CAMERA_SWING_STREAM])
CAMERA_SWING_STREAM = 1
#: the largest change of any simulator joint or object coordinate (qpos) that counts as no change
UNCHANGED_QPOS_TOL = 1e-5


@dataclass
class ExpertPlans:
    """The scripted expert's keyposes for the current episode (``expert``), those of its other orders that solve
    it as well (``equivalents``, e.g. another block first) and of the wrong objects (``distractors``)."""

    expert: list[Keypose]
    distractors: list[list[Keypose]]
    equivalents: list[list[Keypose]]


@dataclass
class EnvConfig:
    """image_size: square render resolution in pixels (128 on CPU, 256 as in the paper).
    camera_noise: std (metres) of a random per-episode offset of the fixed cameras' positions
    (0 = calibrated default viewpoints); their look-at targets move by half of it. It draws from the episode's
    own random stream, so the objects are placed differently than without it.
    camera_swing (degrees) and camera_lift (metres): new viewpoints for the same episodes: each fixed camera
    turned about the vertical axis through the workspace centre by +/- camera_swing (signs drawn per camera
    and episode from a stream of their own, so the objects are placed exactly as without the move) and raised
    by camera_lift, still looking at the workspace (:func:`act3d.sim.world.cameras.swing_cameras`).
    render_quality: a :mod:`act3d.sim.world.render_quality` preset (``full`` or ``fast``)."""

    image_size: int = 128
    render_quality: str = DEFAULT_RENDER_QUALITY
    cameras: tuple[CameraSpec, ...] = DEFAULT_CAMERAS
    camera_noise: float = 0.0
    camera_swing: float = 0.0
    camera_lift: float = 0.0
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    control: ControlConfig = field(default_factory=ControlConfig)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.camera_noise) and self.camera_noise >= 0):
            raise ConfigError(f"camera_noise={self.camera_noise}: must be >= 0 metres")
        if not (np.isfinite(self.camera_swing) and 0 <= self.camera_swing <= 180):
            raise ConfigError(f"camera_swing={self.camera_swing}: must be 0 to 180 degrees")
        if not (np.isfinite(self.camera_lift) and abs(self.camera_lift) <= 1.0):
            raise ConfigError(f"camera_lift={self.camera_lift}: must be finite and at most 1 metre either way")


class SimEnv:
    """``reset(seed, variation)`` -> :class:`Observation`; ``step(keypose)`` -> :class:`ExecutionResult`.

    ``gripper_open`` (observations and demos) is the commanded gripper state; ``success`` latches
    the first control step at which the task's condition holds.
    """

    def __init__(self, task: str, config: EnvConfig | None = None):
        self.config = config or EnvConfig()
        self.task = get_task(task)()
        self.task_name = task
        self.scene = Scene(build_model(self.task.objects_xml(), self.config.cameras,
                                       quality=self.config.render_quality))
        self.executor = KeyposeExecutor(self.scene, self.config.planner, self.config.control)
        self.executor.on_step = self._on_step
        self.step_listeners: list[Callable[[SimEnv], None]] = []
        self._renderer: CameraRenderer | None = None
        self.instructions: list[str] = []
        self.variation = 0
        self.seed = 0
        self.success = False

    @property
    def instruction(self) -> str:
        return self.instructions[0]

    @property
    def num_variations(self) -> int:
        return len(self.task.variations)

    def reset(self, seed: int, variation: int | None = None, cameras: bool = True) -> Observation:
        """New episode: objects placed from ``seed``; ``variation`` None = drawn from the seed.
        ``cameras=False`` returns the observation without rendering (proprioception only)."""
        rng = np.random.default_rng(seed)
        if variation is None:
            variation = int(rng.integers(self.num_variations))
        if not 0 <= variation < self.num_variations:
            raise ConfigError(f"variation must be in [0, {self.num_variations}) for {self.task_name}, got {variation}")
        self.seed, self.variation = seed, variation
        if self.config.camera_noise > 0:
            specs = perturb_cameras(self.config.cameras, rng, self.config.camera_noise, self.config.camera_noise / 2)
        else:
            specs = self.config.cameras
        if self.config.camera_swing or self.config.camera_lift:
            swing_rng = np.random.default_rng([seed, CAMERA_SWING_STREAM])
            specs = swing_cameras(specs, swing_rng, self.config.camera_swing, self.config.camera_lift)
        for spec in specs:
            set_camera_pose(self.scene.model, spec)
        self.scene.reset_robot()
        args = self.task.reset(self.scene, rng, variation)
        self.scene.forward()
        self.instructions = self.task.instructions(args)
        self.executor.reset(seed)
        # let objects settle on the table before the episode starts
        for _ in range(10):
            self.executor.controller.hold_step()
        self.success = bool(self.task.success(self.scene))
        return self.observe(cameras)

    def _on_step(self, _executor: KeyposeExecutor) -> None:
        if not self.success and self.task.success(self.scene):
            self.success = True
        for listener in self.step_listeners:
            listener(self)

    def step(self, keypose: Keypose) -> ExecutionResult:
        """Execute ``keypose``; the result's ``scene_changed`` says whether any simulator coordinate moved by more
        than :data:`UNCHANGED_QPOS_TOL` or the gripper command changed."""
        before, grip = self.scene.data.qpos.copy(), self.executor.gripper_open
        result = self.executor.execute(keypose)
        result.scene_changed = not (grip == self.executor.gripper_open and
                                    float(np.max(np.abs(self.scene.data.qpos - before))) <= UNCHANGED_QPOS_TOL)
        return result

    def expert_plans(self) -> ExpertPlans:
        """What the task's scripted expert would do from the current state (call right after :meth:`reset`)."""
        scene = self.scene
        return ExpertPlans(self.task.expert(scene), self.task.distractor_experts(scene),
                           self.task.equivalent_experts(scene))

    def object_centres(self, bodies) -> dict[str, np.ndarray]:
        """Body name -> (n, 3) world positions (metres) of the centres of the geoms of it and its sub-bodies, now."""
        return {name: self.scene.data.geom_xpos[self.scene.subtree_geoms(name)].reshape(-1, 3).copy()
                for name in bodies}

    def render(self) -> dict:
        """Camera name -> :class:`act3d.types.CameraObservation` of the current state."""
        if self._renderer is None:
            s = self.config.image_size
            self._renderer = CameraRenderer(self.scene.model, [c.name for c in self.config.cameras], s, s)
        return self._renderer.render(self.scene.data)

    def observe(self, cameras: bool = True) -> Observation:
        pos, quat = self.scene.ee_pose()
        return Observation(
            cameras=self.render() if cameras else {}, instruction=self.instruction, ee_position=pos,
            ee_quat=quat, gripper_open=float(self.executor.gripper_open),
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
