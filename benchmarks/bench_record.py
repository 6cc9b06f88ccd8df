"""Seconds per recorded expert demo, per task, as JSON: the time to record 100 demos per task is planned
from it. Each episode runs :func:`act3d.sim.record.record_episode` in this one process, with the keypose
frames rendered as ``act3d sim demos`` records them, and once more without images (``render=False``), so the
share of rendering shows. The renderer's one-time setup (per worker and task when recording) is timed
apart (``setup_seconds``). Failed expert episodes count in the time, as they do when recording.

    python benchmarks/bench_record.py --tasks peract18 --episodes 3          # the README's table
    python benchmarks/bench_record.py --tasks reach_target --episodes 1      # smoke
"""

from __future__ import annotations

import argparse
import json
import time

from act3d.sim.env import EnvConfig, SimEnv
from act3d.sim.record import record_episode
from act3d.sim.task_names import TASKS_HELP, parse_tasks


def time_task(task: str, episodes: int, seed: int, image_size: int) -> dict:
    """Mean seconds per demo with and without rendering, and the expert's successes, for ``task``."""
    start = time.perf_counter()
    env = SimEnv(task, EnvConfig(image_size=image_size))
    env.reset(seed, cameras=True)  # builds the model and the renderer
    out: dict = {"episodes": episodes, "setup_seconds": round(time.perf_counter() - start, 2)}
    for render in (True, False):
        start, successes = time.perf_counter(), 0
        for i in range(episodes):
            successes += record_episode(env, seed + i, render=render).success
        key = "rendered" if render else "no_images"
        out[f"seconds_per_demo_{key}"] = round((time.perf_counter() - start) / episodes, 2)
        out[f"successes_{key}"] = successes
    env.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="peract18", help=TASKS_HELP.replace("default act3d8", "default peract18"))
    p.add_argument("--episodes", type=int, default=3, help="episodes per task (default 3)")
    p.add_argument("--seed", type=int, default=100, help="first seed (default 100)")
    p.add_argument("--image-size", type=int, default=128, help="camera resolution in pixels (default 128)")
    args = p.parse_args()
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    tasks = parse_tasks(args.tasks)
    result = {}
    for task in tasks:
        result[task] = time_task(task, args.episodes, args.seed, args.image_size)
        print(f"{task}: {result[task]}", flush=True)
    rendered = sum(r["seconds_per_demo_rendered"] for r in result.values())
    print(json.dumps({"tasks": result, "seconds_one_demo_each": round(rendered, 1),
                      "minutes_100_demos_each_2_workers": round(rendered * 100 / 2 / 60, 1)}))


if __name__ == "__main__":
    main()
