"""Recording expert demonstrations into the project's HDF5 format.

Every control step's low-dimensional state is kept (and the full simulator state, in memory);
keyposes are detected from that trajectory with the project's rule, and RGB-D is rendered only for
frame 0 and the keypose frames, by restoring the saved simulator states. Trailing rest steps after
the final motion are trimmed (the episode ends when the robot arrives), so the last keypose is the
arrival. Failed expert episodes are discarded and counted.

Seeds: episode i of a run with ``seed`` uses simulator seed ``seed + i``; training seeds must stay
below :data:`act3d.sim.env.EVAL_SEED_OFFSET` (evaluation uses seeds from there on).

Interrupted runs. :func:`record_demos` appends the demos in job order (task by task, seeds in order), each
with the file's ``recording`` attribute (:data:`RECORDING_ATTR`, JSON): the run's identity (tasks, episodes per
task, seed, the tasks' expert versions, the simulator settings), the index of its first demo in the file, how
many of its jobs are done and the statistics so far. Both reach the disk in one flush (a failed expert episode
updates the attribute alone), so a run stopped in any way (Ctrl-C, SIGTERM, a kill, a crash, a worker process
that died too often) leaves a valid file holding every demo finished in job order, and a record that says so.
Ctrl-C and SIGTERM wait for a demo being written to be complete. ``resume=True`` (``act3d sim demos
--resume``) continues the run the record describes: it runs only the jobs after the last one done, so the file
ends as an uninterrupted run leaves it (the same demos, bit for bit, in the same order); a file whose record
has another identity is refused, naming each difference. Without ``resume`` a run appends a new run after what
the file holds. A job that finished out of order (after a job still running) when the run stopped is run again.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import closing, contextmanager
from dataclasses import dataclass, field

import numpy as np

from act3d.data.keyposes import detect_keyposes, motion_span
from act3d.data.schema import SIM_SOURCE, CameraFrames, Demo, sim_render_quality
from act3d.errors import ConfigError, WorkerDiedError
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


#: the demo file's attribute (JSON) describing the recording run that wrote its last demos
RECORDING_ATTR = "recording"


def recording_identity(tasks: list[str], episodes: int, seed: int, config: EnvConfig) -> dict:
    """What decides a recording run's demos, as JSON values: the task list, episodes per task, the seed, each
    task's expert version and every simulator setting (:class:`EnvConfig`'s fields)."""
    import json

    return json.loads(json.dumps({
        "tasks": list(tasks), "episodes": episodes, "seed": seed,
        "expert_versions": {t: get_task(t).expert_version for t in tasks}, **dataclasses.asdict(config),
    }))


def _differences(saved: dict, identity: dict) -> list[str]:
    out = []
    for key in sorted(set(saved) | set(identity)):
        a, b = saved.get(key), identity.get(key)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}[{k!r}] {a.get(k)!r} there, {b.get(k)!r} here" for k in sorted(set(a) | set(b))
                    if a.get(k) != b.get(k)]
        else:
            out.append(f"{key} {a!r} there, {b!r} here")
    return out


def _new_stats(tasks: list[str]) -> dict[str, dict]:
    return {t: {"attempted": 0, "succeeded": 0, "failures": {}, "keypose_mismatches": 0} for t in tasks}


@contextmanager
def _held_interrupts() -> Iterator[Callable]:
    """Ctrl-C and SIGTERM raise KeyboardInterrupt, except inside ``with held():`` (the context this yields),
    where one arriving is held until the block ends: a demo and its record are written whole. Only in the main
    thread (elsewhere signals cannot be handled; the context then changes nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield contextmanager(lambda: (yield))
        return
    state = {"holding": False, "pending": None}

    def handler(signum, frame):
        name = signal.Signals(signum).name
        if state["holding"]:
            state["pending"] = name
            return
        raise KeyboardInterrupt(name)

    @contextmanager
    def held():
        state["holding"] = True
        try:
            yield
        finally:
            state["holding"] = False
        if state["pending"] is not None:
            raise KeyboardInterrupt(state["pending"])

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield held
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def record_demos(
    tasks: list[str], episodes: int, out: str, seed: int = 0, workers: int = 1, config: EnvConfig | None = None,
    ray_address: str | None = None, resume: bool = False,
) -> dict[str, dict]:
    """Record ``episodes`` expert episodes per task into HDF5 file ``out`` (appending), in ``workers``
    local processes or as Ray tasks on the cluster at ``ray_address`` (:func:`act3d.sim.runner.workers.run_jobs`).
    ``resume``: continue the interrupted run recorded in ``out`` (module docstring); a file without one, or
    with a run of another identity (:func:`recording_identity`), is refused with :class:`ConfigError`, and a file
    that does not exist is recorded from the start.

    Returns per task: ``attempted``, ``succeeded``, ``success_rate``, ``failures`` (reason -> count),
    ``keypose_mismatches`` (episodes whose detected keypose count differs from the expert's); after a resume,
    those of the whole run.
    """
    from pathlib import Path

    from act3d.data.store import DemoReader, DemoWriter

    if seed < 0 or seed + episodes > EVAL_SEED_OFFSET:
        raise ConfigError(f"training seeds must lie in [0, {EVAL_SEED_OFFSET}); got seed={seed}, episodes={episodes}")
    config = config or EnvConfig()
    jobs = episode_jobs(tasks, episodes, seed)
    identity = recording_identity(tasks, episodes, seed, config)
    saved = None
    if Path(out).exists():
        with DemoReader(out) as reader:  # refusals leave the file as it is
            saved, count = reader.info(RECORDING_ATTR), len(reader)
        if resume:
            if not isinstance(saved, dict) or not isinstance(saved.get("identity"), dict):
                raise ConfigError(f"--resume: {out} holds no record of a recording run to continue (written before "
                                  "runs were recorded, or not by act3d sim demos); record into another file")
            diff = _differences(saved["identity"], identity)
            if diff:
                raise ConfigError(f"--resume: {out} holds a recording run with other settings ({'; '.join(diff)}); "
                                  "resume it with its settings, or record into another file")
            expected = saved["first_demo"] + sum(s["succeeded"] for s in saved["stats"].values())
            if count != expected:
                raise ConfigError(f"--resume: {out} holds {count} demos, but its recording run's record accounts for "
                                  f"{expected}; record into another file")
        elif isinstance(saved, dict) and saved.get("jobs_done", 0) < saved.get("total_jobs", 0):
            print(f"{out}: its last recording run stopped after {saved['jobs_done']} of {saved['total_jobs']} "
                  "episodes; this run is appended after it (--resume would continue that run instead)",
                  file=sys.stderr, flush=True)
    check_render_quality_matches(out, config.render_quality)
    with DemoWriter(out) as writer, _held_interrupts() as held:
        if resume and saved is not None:
            record = saved
            stats = record["stats"]
        else:
            stats = _new_stats(tasks)
            record = {"identity": identity, "first_demo": len(writer), "jobs_done": 0, "total_jobs": len(jobs),
                      "stats": stats}
            with held():
                writer.set_info({RECORDING_ATTR: record})
        results = run_jobs(jobs[record["jobs_done"]:], _record_job, config, workers, "recording demos",
                           ray_address=ray_address)
        try:
            with closing(results):  # stopped by an error here: the workers are stopped at once
                for r in results:
                    with held():
                        s = stats[r.task]
                        s["attempted"] += 1
                        record["jobs_done"] += 1
                        if r.success:
                            s["succeeded"] += 1
                            s["keypose_mismatches"] += int(r.detected_keyposes != r.expert_keyposes)
                            writer.append(r.demo, info={RECORDING_ATTR: record})
                        else:
                            s["failures"][r.reason] = s["failures"].get(r.reason, 0) + 1
                            writer.set_info({RECORDING_ATTR: record})
        except (KeyboardInterrupt, WorkerDiedError) as err:
            kept = len(writer) - record["first_demo"]
            note = (f"{out} keeps this run's {kept} finished demo{'' if kept == 1 else 's'} ({record['jobs_done']} of "
                    f"{len(jobs)} episodes done); the same command with --resume records the rest")
            if isinstance(err, WorkerDiedError):
                raise WorkerDiedError(f"{err}; {note}", err.job, err.finished) from err
            print(f"interrupted ({err or 'Ctrl-C'}): {note}", file=sys.stderr, flush=True)
            raise
    stats = {t: dict(s) for t, s in stats.items()}
    for s in stats.values():
        s["success_rate"] = s["succeeded"] / max(1, s["attempted"])
    return stats
