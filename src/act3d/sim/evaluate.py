"""Evaluating a policy in simulation: N episodes per task on evaluation seeds (disjoint from
training seeds), at most ``max_keyposes`` decisions per episode, success = the task's condition at
any control step. Planner failures (IK, collision, no path) are counted apart from policy failures.

The policy is anything with ``predict(observation) -> Keypose`` (optionally ``reset()``), or a
factory ``callable(env) -> policy`` (needed for privileged policies and for worker processes).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig
from act3d.sim.tasks import get_task
from act3d.sim.workers import run_jobs, shared, worker_env

PLANNER_FAILURES = ("ik_failed", "goal_in_collision", "no_path")


def _policy_for(env):
    p = shared("policy")
    if hasattr(p, "predict"):
        return p
    cache = shared("policy_cache")
    if env.task_name not in cache:
        cache[env.task_name] = p(env)
    return cache[env.task_name]


def _episode(job: tuple[str, int, int]) -> dict:
    task, seed, variation = job
    env = worker_env(task)
    policy = _policy_for(env)
    with_cameras = shared("cameras")
    obs = env.reset(seed, variation, cameras=with_cameras)
    if hasattr(policy, "reset"):
        policy.reset()
    frames, reasons, steps = [], [], 0
    for _ in range(shared("max_keyposes")):
        keypose = policy.predict(obs)
        if shared("video_dir") is not None:
            frames.append(_annotated(obs.cameras["front"], keypose, steps))
        result = env.step(keypose)
        steps += 1
        if not result.success:
            reasons.append(result.reason)
        if env.success:
            break
        obs = env.observe(with_cameras)
    planner = sum(r in PLANNER_FAILURES for r in reasons)
    record = {
        "task": task, "seed": seed, "variation": variation, "instruction": env.instruction, "success": env.success,
        "keyposes": steps, "planner_failures": planner, "failure_reasons": reasons,
    }
    if shared("video_dir") is not None and frames:
        record["video"] = _write_gif(frames + [env.render()["front"].rgb], Path(shared("video_dir")), record)
    return record


def _annotated(view, keypose, step: int) -> np.ndarray:
    """The front camera image with the keypose about to be executed drawn on it."""
    from act3d.viz.project import annotate_frame  # model-free

    label = f"keypose {step + 1}: gripper {'open' if keypose.gripper_open else 'closed'}"
    return annotate_frame(view.rgb, view.intrinsics, view.extrinsics, keypose.position, keypose.quat,
                          keypose.gripper_open, label=label)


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
    config: EnvConfig | None = None, video_dir: str | None = None, cameras: bool = True,
) -> dict:
    """Run ``policy`` (object or factory ``callable(env)``) for ``episodes`` per task.

    Episode i of a task uses simulator seed ``EVAL_SEED_OFFSET + seed + i`` and variation
    ``i % num_variations``. ``cameras=False`` skips rendering (for privileged policies).

    Returns ``{"tasks": {task: {"episodes", "successes", "success_rate", "planner_failures",
    "policy_failures", "planner_failed_keyposes", "variations": {v: {"episodes", "successes",
    "success_rate"}}}}, "mean_success_rate", "episodes": [per-episode records], "seed"}``.
    A failed episode counts as a planner failure when any of its keyposes failed in the planner.
    """
    if not (hasattr(policy, "predict") or isinstance(policy, Callable)):
        raise ValueError("policy must have predict(observation) or be a factory callable(env) -> policy")
    if episodes < 1 or max_keyposes < 1:
        raise ValueError(f"episodes and max_keyposes must be >= 1, got {episodes} and {max_keyposes}")
    if video_dir is not None and not cameras:
        raise ValueError("video_dir needs cameras=True")
    jobs = []
    for t in tasks:
        n_var = len(get_task(t).variations)
        jobs += [(t, EVAL_SEED_OFFSET + seed + i, i % n_var) for i in range(episodes)]
    records = list(run_jobs(
        jobs, _episode, config or EnvConfig(), workers, "evaluating", policy=policy, policy_cache={},
        max_keyposes=max_keyposes, video_dir=video_dir, cameras=cameras,
    ))
    out: dict = {"tasks": {}, "episodes": records, "seed": seed}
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
        out["tasks"][t] = {
            "episodes": len(rs), "successes": ok, "success_rate": ok / len(rs),
            "planner_failures": planner_failed, "policy_failures": len(fails) - planner_failed,
            "planner_failed_keyposes": sum(r["planner_failures"] for r in rs), "variations": variations,
        }
    out["mean_success_rate"] = float(np.mean([v["success_rate"] for v in out["tasks"].values()]))
    return out
