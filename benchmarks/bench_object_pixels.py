"""How much of each camera image, and of each visual token, the tasks' objects of interest cover, as JSON.

    python benchmarks/bench_object_pixels.py [--tasks act3d8] [--episodes 8] [--image-size 128]

For each episode (evaluation seeds) and each object of interest (:data:`act3d.sim.runner.failures.RULES`), the scene
is rendered with and without the object (its geoms made transparent); the pixels that change are the
object's. Per camera, medians over episodes and objects: the object's pixels, the best coverage of one
coarse token (8 x 8 pixels: what stage 0 attends to) and of one 4 x 4 pixel cell (a quarter of a coarse
token), and how many coarse tokens it covers more than half. A small object
covering a fraction of its best token shares that token's mean colour with the table around it.
"""

from __future__ import annotations

import argparse
import json
import statistics

import numpy as np

CHANGED = 30  # summed |RGB| difference (0-765) above which a pixel counts as the object's


def _coverage(mask: np.ndarray, cell: int) -> np.ndarray:
    """(H, W) bool -> (H/cell, W/cell) fraction of each cell's pixels that are set."""
    H, W = mask.shape
    return mask.reshape(H // cell, cell, W // cell, cell).mean(axis=(1, 3))


def measure(task: str, episodes: int, image_size: int) -> dict:
    from act3d.sim.env import EVAL_SEED_OFFSET, EnvConfig, SimEnv
    from act3d.sim.runner.failures import rules_for

    env = SimEnv(task, EnvConfig(image_size=image_size))
    rows: dict[str, list[tuple[int, float, float, int]]] = {}
    for e in range(episodes):
        seed = EVAL_SEED_OFFSET + e
        shown = env.reset(seed, e % env.num_variations, cameras=True)
        for body in rules_for(task).objects:
            geoms = env.scene.subtree_geoms(body)
            alpha = env.scene.model.geom_rgba[geoms, 3].copy()
            env.scene.model.geom_rgba[geoms, 3] = 0.0
            hidden = env.observe(True)
            env.scene.model.geom_rgba[geoms, 3] = alpha
            for cam, view in shown.cameras.items():
                diff = np.abs(view.rgb.astype(int) - hidden.cameras[cam].rgb.astype(int)).sum(-1)
                mask = diff > CHANGED
                coarse = _coverage(mask, 8)
                rows.setdefault(cam, []).append(
                    (int(mask.sum()), float(coarse.max()), float(_coverage(mask, 4).max()), int((coarse > 0.5).sum())))
    env.close()
    return {cam: {"object_pixels": statistics.median(r[0] for r in rs),
                  "best_coarse_token_coverage": round(statistics.median(r[1] for r in rs), 2),
                  "best_4px_cell_coverage": round(statistics.median(r[2] for r in rs), 2),
                  "coarse_tokens_over_half_covered": statistics.median(r[3] for r in rs)}
            for cam, rs in rows.items()}


def main() -> None:
    from act3d.sim.task_names import parse_tasks

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="act3d8", help="comma-separated task or suite names")
    p.add_argument("--episodes", type=int, default=8, help="episodes per task (evaluation seeds)")
    p.add_argument("--image-size", type=int, default=128, help="square camera images, pixels (a multiple of 8)")
    args = p.parse_args()
    if args.episodes < 1:
        p.error("--episodes: at least 1")
    if args.image_size < 8 or args.image_size % 8:
        p.error("--image-size: a positive multiple of 8 (the coarse token stride)")
    tasks = parse_tasks(args.tasks)
    report = {"image_size": args.image_size, "episodes_per_task": args.episodes, "changed_rgb_threshold": CHANGED,
              "tasks": {t: measure(t, args.episodes, args.image_size) for t in tasks}}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
