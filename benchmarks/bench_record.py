"""Seconds per recorded expert demo, per task, as JSON: the time to record 100 demos per task is planned
from it. Each episode runs :func:`act3d.sim.runner.expert_demos.record_episode` in this one process, with the keypose
frames rendered as ``act3d sim demos`` records them, and once more without images (``render=False``), so the
share of rendering shows. ``--render-quality full,fast`` renders the same episodes with each preset
(:mod:`act3d.sim.world.render_quality`) one after the other in this run, so their ratio is measured, not
looked up. The renderer's one-time setup (per worker and task when recording) is timed apart
(``setup_seconds``). Failed expert episodes count in the time, as they do when recording.

    python benchmarks/bench_record.py --tasks peract18 --episodes 3          # the README's table
    python benchmarks/bench_record.py --tasks peract18 --episodes 1 --render-quality full,fast
    python benchmarks/bench_record.py --tasks reach_target --episodes 1      # smoke
"""

from __future__ import annotations

import argparse
import json
import time

from act3d.sim.env import EnvConfig, SimEnv
from act3d.sim.runner.expert_demos import record_episode
from act3d.sim.task_names import TASKS_HELP, parse_tasks
from act3d.sim.world.render_quality import RENDER_QUALITIES, render_quality


def _run(env: SimEnv, episodes: int, seed: int, render: bool) -> tuple[float, int]:
    """(mean seconds per demo, successes) of ``episodes`` expert episodes from ``seed``."""
    start, successes = time.perf_counter(), 0
    for i in range(episodes):
        successes += record_episode(env, seed + i, render=render).success
    return round((time.perf_counter() - start) / episodes, 2), successes


def time_task(task: str, episodes: int, seed: int, image_size: int, qualities: list[str]) -> dict:
    """Mean seconds per demo rendered with each of ``qualities`` and without images, and the expert's
    successes, for ``task``."""
    out: dict = {"episodes": episodes}
    for q in qualities:
        start = time.perf_counter()
        env = SimEnv(task, EnvConfig(image_size=image_size, render_quality=q))
        env.reset(seed, cameras=True)  # builds the model and the renderer
        out[f"setup_seconds_{q}"] = round(time.perf_counter() - start, 2)
        out[f"seconds_per_demo_rendered_{q}"], out[f"successes_rendered_{q}"] = _run(env, episodes, seed, True)
        env.close()
    out["seconds_per_demo_no_images"], out["successes_no_images"] = _run(env, episodes, seed, False)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="peract18", help=TASKS_HELP.replace("default act3d8", "default peract18"))
    p.add_argument("--episodes", type=int, default=3, help="episodes per task (default 3)")
    p.add_argument("--seed", type=int, default=100, help="first seed (default 100)")
    p.add_argument("--image-size", type=int, default=128, help="camera resolution in pixels (default 128)")
    p.add_argument("--render-quality", default="full",
                   help=f"comma-separated presets to time, one after the other ({', '.join(RENDER_QUALITIES)}; "
                        "default full)")
    args = p.parse_args()
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    qualities = [q.strip() for q in args.render_quality.split(",") if q.strip()]
    for q in qualities:
        render_quality(q, "--render-quality")
    tasks = parse_tasks(args.tasks)
    result = {}
    for task in tasks:
        result[task] = time_task(task, args.episodes, args.seed, args.image_size, qualities)
        print(f"{task}: {result[task]}", flush=True)
    summary = {}
    for q in qualities:
        rendered = sum(r[f"seconds_per_demo_rendered_{q}"] for r in result.values())
        summary[q] = {"seconds_one_demo_each": round(rendered, 1),
                      "minutes_100_demos_each_2_workers": round(rendered * 100 / 2 / 60, 1),
                      "setup_seconds_all_tasks": round(sum(r[f"setup_seconds_{q}"] for r in result.values()), 1)}
    no_images = sum(r["seconds_per_demo_no_images"] for r in result.values())
    ratios = {f"{a}/{b}": round(summary[a]["seconds_one_demo_each"] / summary[b]["seconds_one_demo_each"], 2)
              for a in qualities for b in qualities if a < b}
    print(json.dumps({"tasks": result, "rendered": summary, "seconds_one_demo_each_no_images": round(no_images, 1),
                      "ratios_rendered": ratios}))


if __name__ == "__main__":
    main()
