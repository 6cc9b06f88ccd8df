"""How far a checkpoint's first keypose lands from the expert's, with the fixed cameras where they were trained and
moved, as JSON: a cheap offline check of viewpoint robustness (no motion is executed).

For each task and episode (evaluation seeds ``EVAL_SEED_OFFSET + seed + i``, variation ``i % variations``), the
episode is reset twice, once with the default cameras and once with them swung (``--camera-swing``,
``--camera-lift``: the same object placement, see ``act3d.sim.env.EnvConfig``); the policy predicts the first
keypose from each, and its position is compared with the scripted expert's first keypose. Printed per task and
overall: the median position error (metres) and the share within 2 cm, unmoved and moved.

    python benchmarks/bench_viewpoints.py pretrained/cpu-benchmark --tasks act3d8 --episodes 10 --camera-swing 30
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    from act3d.policy import Act3DPolicy
    from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig, SimEnv
    from act3d.sim.task_names import parse_tasks
    from act3d.sim.world.render_quality import checkpoint_render_quality
    from act3d.train.checkpoint import resolve_pretrained_model

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--tasks", default="act3d8")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=500)
    parser.add_argument("--camera-swing", type=float, default=30.0)
    parser.add_argument("--camera-lift", type=float, default=0.05)
    parser.add_argument("--refine-passes", type=int, default=None)
    args = parser.parse_args()
    policy = Act3DPolicy.from_checkpoint(resolve_pretrained_model(args.checkpoint), refine_passes=args.refine_passes)
    quality = checkpoint_render_quality(policy.model.config.extra)
    size = policy.image_size[0]
    configs = {"unmoved": EnvConfig(image_size=size, render_quality=quality),
               "moved": EnvConfig(image_size=size, render_quality=quality, camera_swing=args.camera_swing,
                                  camera_lift=args.camera_lift)}
    errors: dict[str, dict[str, list[float]]] = {}
    for task in parse_tasks(args.tasks):
        envs = {name: SimEnv(task, config) for name, config in configs.items()}
        for i in range(args.episodes):
            seed, variation = EVAL_SEED_OFFSET + args.seed + i, i % envs["unmoved"].num_variations
            for name, env in envs.items():
                obs = env.reset(seed, variation)
                target = env.expert_plans().expert[0].position
                policy.reset()
                predicted = policy.predict(obs).position
                errors.setdefault(task, {}).setdefault(name, []).append(float(np.linalg.norm(predicted - target)))
        for env in envs.values():
            env.close()

    def stats(values: list[float]) -> dict[str, float]:
        v = np.asarray(values)
        return {"median_m": round(float(np.median(v)), 4), "within_2cm": round(float((v < 0.02).mean()), 3)}

    report = {"checkpoint": args.checkpoint, "episodes": args.episodes, "seed": args.seed,
              "camera_swing": args.camera_swing, "camera_lift": args.camera_lift,
              "refine_passes": args.refine_passes,
              "tasks": {t: {n: stats(v) for n, v in e.items()} for t, e in errors.items()},
              "all": {n: stats([x for e in errors.values() for x in e[n]]) for n in configs}}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
