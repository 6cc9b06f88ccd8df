"""Evaluating a policy in simulation: N episodes per task on evaluation seeds (disjoint from
training seeds), at most ``max_keyposes`` decisions per episode, success = the task's condition at
any control step. Planner failures (IK, collision, no path) are counted apart from policy failures,
and every failed episode gets one category (:mod:`act3d.sim.runner.failures`).

Early stop (``stop_on_repeat``): an episode ends (stop reason ``repeated_keypose``) when the policy
asks again for the keypose it just asked for (position within 1 mm, rotation within 1 degree, same
gripper and collision flag) and executing that keypose changed nothing (:attr:`ExecutionResult.scene_changed`
false: every joint and object coordinate of the simulator within 1e-5 of its value before, the same gripper
command), so the policy would see the same scene.

A keypose that ran no control step (a planner failure, or one asking for where the arm already is) left
the simulator as it was, so the next observation is the previous one, not rendered again.

The policy is anything with ``predict(observation) -> Keypose`` (optionally ``reset()``), or a
factory ``callable(env) -> policy`` (needed for privileged policies and for worker processes).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from act3d.errors import ConfigError, WorkerDiedError
from act3d.geometry import quat_angle
from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig
from act3d.sim.runner.failures import CATEGORIES, categorise, object_points
from act3d.sim.runner.workers import Worker, run_jobs
from act3d.sim.tasks import get_task

PLANNER_FAILURES = ("ik_failed", "goal_in_collision", "no_path")
#: Early-stop tolerances: metres, radians.
REPEAT_POSITION_TOL = 1e-3
REPEAT_ROTATION_TOL = np.deg2rad(1.0)


@dataclass
class EpisodeSettings:
    """How every episode of one :func:`evaluate` call runs (sent once to each worker process): the policy (an
    object with ``predict``, or a factory ``callable(env)``), at most ``max_keyposes`` decisions, rendering
    (``cameras``), the early stop (``stop_on_repeat``), and GIFs into ``video_dir`` drawn by ``annotate``."""

    policy: Any
    max_keyposes: int = 25
    cameras: bool = True
    stop_on_repeat: bool = True
    video_dir: str | None = None
    annotate: Callable | None = None


def episode_key(record: dict) -> tuple[str, int, int]:
    """The job an episode record belongs to: (task, simulator seed, variation)."""
    return record["task"], record["seed"], record["variation"]


def same_keypose(a, b) -> bool:
    """True when keyposes ``a`` and ``b`` ask for the same thing (within the early-stop tolerances)."""
    pa, pb = np.asarray(a.position, float), np.asarray(b.position, float)
    if not (np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))):
        return False
    return (float(np.linalg.norm(pa - pb)) <= REPEAT_POSITION_TOL
            and float(quat_angle(a.quat, b.quat)) <= REPEAT_ROTATION_TOL
            and bool(a.gripper_open) == bool(b.gripper_open) and bool(a.ignore_collisions) == bool(b.ignore_collisions))


def _policy_for(worker: Worker, env):
    """The settings' policy, or the one its factory built for this task's environment in this process (kept
    with the environment: a worker that closes the environment drops the policy too)."""
    p = worker.settings.policy
    if hasattr(p, "predict"):
        return p
    cache = worker.task_cache(env.task_name)  # emptied when the environment is closed
    if "policy" not in cache:
        cache["policy"] = p(env)
    return cache["policy"]


def _episode(job: tuple[str, int, int], worker: Worker) -> dict:
    task, seed, variation = job
    settings = worker.settings
    env = worker.env(task)
    policy = _policy_for(worker, env)
    with_cameras = settings.cameras
    start = time.perf_counter()
    obs = env.reset(seed, variation, cameras=with_cameras)
    plans, objects = env.expert_plans(), object_points(task, env)  # at reset, for the failure category
    if hasattr(policy, "reset"):
        policy.reset()
    frames, keyposes, results = [], [], []
    seconds = {"policy": 0.0, "execute": 0.0, "observe": time.perf_counter() - start}
    stop, unchanged = "max_keyposes", False
    for _ in range(settings.max_keyposes):
        t0 = time.perf_counter()
        keypose = policy.predict(obs)
        seconds["policy"] += time.perf_counter() - t0
        if settings.stop_on_repeat and unchanged and same_keypose(keypose, keyposes[-1]):
            stop = "repeated_keypose"
            break
        if settings.video_dir is not None:
            view, annotate = obs.cameras["front"], settings.annotate
            frames.append(view.rgb if annotate is None else annotate(view, keypose, len(keyposes)))
        t0 = time.perf_counter()
        result = env.step(keypose)
        unchanged = not result.scene_changed
        seconds["execute"] += time.perf_counter() - t0
        keyposes.append(keypose)
        results.append(result)
        if env.success:
            stop = "success"
            break
        if result.control_steps > 0:  # else nothing stepped the simulator: the observation is the same
            t0 = time.perf_counter()
            obs = env.observe(with_cameras)
            seconds["observe"] += time.perf_counter() - t0
    reasons = [r.reason for r in results if not r.success]
    record = {
        "task": task, "seed": seed, "variation": variation, "instruction": env.instruction, "success": env.success,
        "keyposes": len(keyposes), "planner_failures": sum(r in PLANNER_FAILURES for r in reasons),
        "failure_reasons": reasons, "backed_off": sum(r.backoff > 0 for r in results), "stop": stop,
        "failure": None if env.success else categorise(
            task, plans.expert, objects, keyposes, [None if r.success else r.reason for r in results],
            plans.distractors, plans.equivalents),
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
    }
    if settings.video_dir is not None and frames:
        record["video"] = _write_gif(frames + [env.render()["front"].rgb], Path(settings.video_dir), record)
    return record


def _write_gif(frames: list[np.ndarray], folder: Path, record: dict) -> str:
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    outcome = "ok" if record["success"] else "fail"
    path = folder / f"{record['task']}_v{record['variation']}_s{record['seed']}_{outcome}.gif"
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=500, loop=0)
    return str(path)


def evaluate(
    policy, tasks: list[str], episodes: int = 25, seed: int = 0, workers: int = 1, max_keyposes: int = 25,
    config: EnvConfig | None = None, video_dir: str | None = None, cameras: bool = True, stop_on_repeat: bool = True,
    annotate: Callable | None = None, ray_address: str | None = None, completed: Sequence[dict] = (),
    on_record: Callable[[dict], None] | None = None,
) -> dict:
    """Run ``policy`` (object or factory ``callable(env)``) for ``episodes`` per task.

    Episode i of a task uses simulator seed ``EVAL_SEED_OFFSET + seed + i`` and variation
    ``i % num_variations``. ``cameras=False`` skips rendering (for privileged policies).
    ``stop_on_repeat``: the early stop of the module docstring. ``video_dir``: one GIF per episode of the
    front camera, a frame per keypose; ``annotate(view, keypose, step) -> (H, W, 3) uint8`` draws the keypose
    about to be executed on each frame (e.g. :func:`act3d.viz.project.keypose_video_frame`; None: the plain
    image; a module-level function, as it is sent to worker processes). ``workers`` local processes run
    the episodes, or Ray tasks on the cluster at ``ray_address`` (:func:`act3d.sim.runner.workers.run_jobs`).
    ``completed``: episode records of an earlier, interrupted evaluation of the same policy and settings;
    an episode whose (task, seed, variation) is among them is not run again, its record is used as it is.
    ``on_record(record)`` is called in this process as each episode run here finishes (e.g. to save it); when a
    local worker process died too often (:class:`act3d.errors.WorkerDiedError`), also for the episodes after the
    lost one that had finished, before the error is raised.

    Returns ``{"tasks": {task: {"episodes", "successes", "success_rate", "planner_failures",
    "policy_failures", "planner_failed_keyposes", "failure_categories": {category: count}, "backed_off_keyposes",
    "stopped_early", "seconds_per_episode", "variations": {v: {"episodes", "successes", "success_rate"}}}},
    "mean_success_rate", "episodes": [per-episode records], "seed", "stop_on_repeat", "reused_episodes"}``
    (how many records came from ``completed``).
    A failed episode counts as a planner failure when any of its keyposes failed in the planner.
    An episode record has ``backed_off`` (keyposes executed moved back by ``PlannerConfig.goal_backoff``),
    ``stop`` (``success``, ``max_keyposes`` or ``repeated_keypose``), ``failure``
    (:func:`act3d.sim.runner.failures.categorise`'s result, None on success) and ``seconds`` (wall time of the
    policy, of executing keyposes, and of reset + observations).
    """
    if not (hasattr(policy, "predict") or isinstance(policy, Callable)):
        raise ConfigError("policy must have predict(observation) or be a factory callable(env) -> policy")
    if episodes < 1 or max_keyposes < 1:
        raise ConfigError(f"episodes and max_keyposes must be >= 1, got {episodes} and {max_keyposes}")
    if video_dir is not None and not cameras:
        raise ConfigError("video_dir needs cameras=True")
    jobs = []
    for t in tasks:
        n_var = len(get_task(t).variations)
        jobs += [(t, EVAL_SEED_OFFSET + seed + i, i % n_var) for i in range(episodes)]
    done = {episode_key(r): r for r in completed}
    todo = [j for j in jobs if j not in done]
    if todo:
        settings = EpisodeSettings(policy, max_keyposes, cameras, stop_on_repeat, video_dir, annotate)
        try:
            for record in run_jobs(todo, _episode, config or EnvConfig(), workers, "evaluating", ray_address,
                                   settings):
                done[episode_key(record)] = record
                if on_record is not None:
                    on_record(record)
        except WorkerDiedError as err:  # keep the episodes after the lost one that had finished too
            if on_record is not None:
                for _, record in err.finished:
                    on_record(record)
            raise
    records = [done[j] for j in jobs]
    out: dict = {"tasks": {}, "episodes": records, "seed": seed, "stop_on_repeat": stop_on_repeat,
                 "reused_episodes": len(jobs) - len(todo)}
    for t in tasks:
        rs = [r for r in records if r["task"] == t]
        fails = [r for r in rs if not r["success"]]
        variations = {}
        for v in sorted({r["variation"] for r in rs}):
            vr = [r for r in rs if r["variation"] == v]
            ok = sum(r["success"] for r in vr)
            variations[v] = {"episodes": len(vr), "successes": ok, "success_rate": ok / len(vr)}
        ok = sum(r["success"] for r in rs)
        planner_failed = sum(r["planner_failures"] > 0 for r in fails)
        categories = dict.fromkeys(CATEGORIES, 0)
        for r in fails:
            categories[r["failure"]["category"]] += 1
        out["tasks"][t] = {
            "episodes": len(rs), "successes": ok, "success_rate": ok / len(rs),
            "planner_failures": planner_failed, "policy_failures": len(fails) - planner_failed,
            "planner_failed_keyposes": sum(r["planner_failures"] for r in rs), "failure_categories": categories,
            "backed_off_keyposes": sum(r["backed_off"] for r in rs),
            "stopped_early": sum(r["stop"] == "repeated_keypose" for r in rs),
            "seconds_per_episode": float(np.mean([sum(r["seconds"].values()) for r in rs])),
            "variations": variations,
        }
    out["mean_success_rate"] = float(np.mean([v["success_rate"] for v in out["tasks"].values()]))
    return out
