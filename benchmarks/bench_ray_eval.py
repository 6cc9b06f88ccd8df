"""Evaluation wall time: the local process pool vs Ray tasks on a local Ray instance of as many CPUs, same
episodes and seeds, as JSON (and whether the per-episode results are identical).

The policy is an untrained tiny Act3D (no image backbone, MiniLM instructions, 300 ghost points, 2 cameras at
``--image-size``) saved as a checkpoint and evaluated as ``act3d eval`` does (:class:`CheckpointPolicy`).
``ray_seconds`` counts from submitting the episodes (Ray's own start, ``ray_init_seconds``, is apart: a cluster
is started once) and includes starting the worker processes, as ``local_seconds`` includes starting the pool;
``ray_warm_seconds`` is a second evaluation on the same Ray workers.

    python benchmarks/bench_ray_eval.py                                   # 4 reach_target episodes, 2 workers
    python benchmarks/bench_ray_eval.py --tasks reach_target,push_button --episodes 8 --max-keyposes 10
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
import time


def tiny_checkpoint(folder: str, image_size: int) -> str:
    from act3d.model import Act3D, Act3DConfig

    cfg = Act3DConfig(backbone="none", language="minilm", embedding_dim=24, num_heads=2, num_ghost_points_eval=300,
                      workspace_lower=(-0.3, -0.5, -0.2), workspace_upper=(0.9, 0.5, 0.6),
                      extra={"cameras": ["front", "wrist"], "image_size": [image_size, image_size]})
    Act3D(cfg).save_pretrained(folder)
    return folder


def untimed(result: dict) -> list[dict]:
    return [{k: v for k, v in e.items() if k != "seconds"} for e in result["episodes"]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="reach_target")
    parser.add_argument("--episodes", type=int, default=4, help="episodes per task")
    parser.add_argument("--workers", type=int, default=2, help="pool processes = Ray CPUs")
    parser.add_argument("--max-keyposes", type=int, default=5)
    parser.add_argument("--image-size", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import ray

    from act3d.sim.env import EnvConfig
    from act3d.sim.runner.evaluate import evaluate
    from act3d.workflows.evaluation import CheckpointPolicy

    tasks = args.tasks.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        policy = CheckpointPolicy(tiny_checkpoint(os.path.join(tmp, "ckpt"), args.image_size), seed=args.seed)
        run = dict(policy=policy, tasks=tasks, episodes=args.episodes, seed=args.seed, max_keyposes=args.max_keyposes,
                   config=EnvConfig(image_size=args.image_size))
        start = time.perf_counter()
        local = evaluate(**run, workers=args.workers)
        local_s = time.perf_counter() - start

        start = time.perf_counter()
        ray.init(num_cpus=args.workers, include_dashboard=False, logging_level=logging.WARNING)
        init_s = time.perf_counter() - start
        try:
            start = time.perf_counter()
            on_ray = evaluate(**run, ray_address="auto")
            ray_s = time.perf_counter() - start
            start = time.perf_counter()
            warm = evaluate(**run, ray_address="auto")
            warm_s = time.perf_counter() - start
        finally:
            ray.shutdown()
    print(json.dumps({
        "tasks": tasks, "episodes_per_task": args.episodes, "workers": args.workers,
        "max_keyposes": args.max_keyposes, "image_size": args.image_size, "cpu_count": os.cpu_count(),
        "pool_torch_threads_per_worker": max(1, (os.cpu_count() or 1) // min(args.workers, len(tasks) * args.episodes)),
        "ray_torch_threads_per_worker": 1,
        "local_seconds": round(local_s, 2), "ray_init_seconds": round(init_s, 2), "ray_seconds": round(ray_s, 2),
        "ray_warm_seconds": round(warm_s, 2), "ratio_ray_over_local": round(ray_s / local_s, 3),
        "ratio_ray_warm_over_local": round(warm_s / local_s, 3),
        "identical": untimed(local) == untimed(on_ray) == untimed(warm),
        "keyposes": sum(e["keyposes"] for e in local["episodes"]),
    }, indent=1))


if __name__ == "__main__":
    main()
