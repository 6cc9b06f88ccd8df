"""Recording expert demonstrations into the project's HDF5 format.

Every control step's low-dimensional state is kept (and the full simulator state, in memory);
keyposes are detected from that trajectory with the project's rule, and RGB-D is rendered only for
frame 0 and the keypose frames, by restoring the saved simulator states. Trailing rest steps after
the final motion are trimmed (the episode ends when the robot arrives), so the last keypose is the
arrival. Failed expert episodes are discarded and counted.

Seeds: episode i of a run with ``seed`` uses simulator seed ``seed + i``; training seeds must stay
below :data:`act3d.sim.env.EVAL_SEED_OFFSET` (evaluation uses seeds from there on).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from act3d.data.keyposes import detect_keyposes, motion_span
from act3d.data.schema import SIM_SOURCE, CameraFrames, Demo, sim_render_quality
from act3d.errors import ConfigError
from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig, SimEnv
from act3d.sim.runner.workers import Worker, run_jobs
from act3d.sim.tasks import get_task


@dataclass
class Trajectory:
    """Per control step: ee_position (T, 3), ee_quat (T, 4) xyzw, gripper_open (T,), joint
    positions / velocities (T, 7), ignore_collisions (T,), simulator states (T, S)."""

    ee_position: list = field(default_factory=list)
    ee_quat: list = field(default_factory=list)
    gripper_open: list = field(default_factory=list)
    joint_positions: list = field(default_factory=list)
    joint_velocities: list = field(default_factory=list)
    ignore_collisions: list = field(default_factory=list)
    states: list = field(default_factory=list)

    def __call__(self, env: SimEnv) -> None:
        """Append the current step (usable as a :attr:`SimEnv.step_listeners` entry)."""
        pos, quat = env.scene.ee_pose()
        self.ee_position.append(pos)
        self.ee_quat.append(quat)
        self.gripper_open.append(float(env.executor.gripper_open))
        self.joint_positions.append(env.scene.arm_q())
        self.joint_velocities.append(env.scene.arm_qd())
        self.ignore_collisions.append(float(env.executor.ignore_collisions))
        self.states.append(env.scene.get_state())

    def __len__(self) -> int:
        return len(self.gripper_open)

    def trim_final_rest(self) -> None:
        """Keep the trailing rest steps only up to the first still step and the one after it."""
        keep = motion_span(self.gripper_open, self.joint_velocities, trim_start=False).stop
        for name in self.__dataclass_fields__:
            del getattr(self, name)[keep:]


@dataclass
class EpisodeResult:
    """One expert episode: outcome, failure reason, keypose counts (scripted vs detected by the
    keypose rule), control steps, and the demo (None when the expert failed)."""

    task: str
    seed: int
    variation: int
    success: bool
    reason: str | None
    expert_keyposes: int
    detected_keyposes: int
    control_steps: int
    demo: Demo | None = None


def record_episode(env: SimEnv, seed: int, variation: int | None = None, render: bool = True) -> EpisodeResult:
    """Run the task's expert for one episode; the demo is set only when the expert succeeded.
    ``render=False`` skips the images (a quick check of the expert; such a demo has no cameras)."""
    env.reset(seed, variation, cameras=False)
    traj = Trajectory()
    env.step_listeners = [traj]
    traj(env)
    plan = env.task.expert(env.scene)
    reason = None
    for kp in plan:
        res = env.step(kp)
        if not res.success:
            reason = res.reason
            break
    env.step_listeners = []
    base = dict(task=env.task_name, seed=seed, variation=env.variation, expert_keyposes=len(plan),
                control_steps=len(traj))
    if reason is not None or not env.success:
        return EpisodeResult(success=False, reason=reason or "task_not_solved", detected_keyposes=0, **base)
    traj.trim_final_rest()
    grip = np.array(traj.gripper_open, dtype=np.float32)
    vel = np.array(traj.joint_velocities)
    keyposes = detect_keyposes(grip, vel)
    frames = np.unique(np.concatenate([[0], keyposes])).astype(np.int64)
    cameras: dict[str, CameraFrames] = {}
    if render:
        views = []
        for f in frames:
            env.scene.set_state(traj.states[f])
            views.append(env.render())
        for name in views[0]:
            cameras[name] = CameraFrames(
                rgb=np.stack([v[name].rgb for v in views]),
                depth=np.stack([v[name].depth for v in views]),
                intrinsics=np.stack([v[name].intrinsics for v in views]),
                extrinsics=np.stack([v[name].extrinsics for v in views]),
            )
    demo = Demo(
        task=env.task_name, variation=int(env.variation), instructions=list(env.instructions),
        ee_position=np.array(traj.ee_position), ee_quat=np.array(traj.ee_quat), gripper_open=grip,
        joint_positions=np.array(traj.joint_positions), joint_velocities=vel,
        ignore_collisions=np.array(traj.ignore_collisions, dtype=np.float32), frame_indices=frames,
        cameras=cameras, keypose_indices=keyposes,
        metadata={
            "source": SIM_SOURCE, "seed": int(seed), "expert_keyposes": len(plan),
            "expert_version": env.task.expert_version,
            "control_dt": env.config.control.control_dt, "image_size": env.config.image_size,
            "render_quality": env.config.render_quality,
            "note": "one gripper actuation is recorded as one control step",
        },
    )
    base["control_steps"] = len(traj)
    return EpisodeResult(success=True, reason=None, detected_keyposes=len(keyposes), demo=demo, **base)


# -- many episodes, several processes -------------------------------------------------------------
def _record_job(job: tuple[str, int, int | None, bool], worker: Worker) -> EpisodeResult:
    task, seed, variation, render = job
    return record_episode(worker.env(task), seed, variation, render)


def episode_jobs(tasks: list[str], episodes: int, seed: int, render: bool = True) -> list[tuple]:
    """(task, seed, variation, render) per episode; variations cycle so each one appears."""
    for t in tasks:
        get_task(t)
    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    return [(t, seed + i, i % len(get_task(t).variations), render) for t in tasks for i in range(episodes)]


def check_render_quality_matches(out: str, quality: str) -> None:
    """Refuse (ConfigError) to append demos rendered with ``quality`` to the demo file ``out`` when its
    simulator demos were rendered with another preset: a model trains on one render quality. The file
    is only read."""
    from pathlib import Path

    from act3d.data.store import DemoReader

    if not Path(out).exists():
        return
    with DemoReader(out) as reader:
        for view in reader:
            held = sim_render_quality(view.metadata)
            if held is None:
                continue  # not a simulator demo
            if held != quality:
                raise ConfigError(f"render_quality={quality!r}: {out} holds demos rendered with {held!r} "
                                  f"({view.where}); record them into another file")
            return  # one file holds one preset, so its first simulator demo tells


def record_demos(
    tasks: list[str], episodes: int, out: str, seed: int = 0, workers: int = 1, config: EnvConfig | None = None,
    ray_address: str | None = None,
) -> dict[str, dict]:
    """Record ``episodes`` expert episodes per task into HDF5 file ``out`` (appending), in ``workers``
    local processes or as Ray tasks on the cluster at ``ray_address`` (:func:`act3d.sim.runner.workers.run_jobs`).

    Returns per task: ``attempted``, ``succeeded``, ``success_rate``, ``failures`` (reason -> count),
    ``keypose_mismatches`` (episodes whose detected keypose count differs from the expert's).
    """
    from act3d.data.store import DemoWriter

    if seed < 0 or seed + episodes > EVAL_SEED_OFFSET:
        raise ConfigError(f"training seeds must lie in [0, {EVAL_SEED_OFFSET}); got seed={seed}, episodes={episodes}")
    config = config or EnvConfig()
    check_render_quality_matches(out, config.render_quality)
    stats = {t: {"attempted": 0, "succeeded": 0, "failures": {}, "keypose_mismatches": 0} for t in tasks}
    with DemoWriter(out) as writer:
        jobs = episode_jobs(tasks, episodes, seed)
        for r in run_jobs(jobs, _record_job, config, workers, "recording demos", ray_address=ray_address):
            s = stats[r.task]
            s["attempted"] += 1
            if r.success:
                s["succeeded"] += 1
                s["keypose_mismatches"] += int(r.detected_keyposes != r.expert_keyposes)
                writer.append(r.demo)
            else:
                s["failures"][r.reason] = s["failures"].get(r.reason, 0) + 1
    for s in stats.values():
        s["success_rate"] = s["succeeded"] / max(1, s["attempted"])
    return stats
