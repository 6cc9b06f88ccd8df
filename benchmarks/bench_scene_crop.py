"""How well stage-0 (coarse, stride-8) tokens locate the target, with and without the workspace crop.

Records expert demos of one task (or reads --demos), lifts every keypose observation to coarse tokens
as the model does (`act3d.model.lifting.crop_to_box` and `lift_tokens`), with the pixels outside the workspace box
grown by each margin dropped (None = every pixel, as the public code), and prints JSON: per margin, the
distance (metres) from the true keypose position to the nearest coarse token, mean and max.

    python benchmarks/bench_scene_crop.py                               # reach_target, 30 demos, 128 px
    python benchmarks/bench_scene_crop.py --task pick_and_lift --image-size 256
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

CAMERAS = ["front", "left_shoulder", "right_shoulder", "wrist"]


def nearest_token_distances(path: str, margins: list[float | None], bounds_margin: float) -> dict:
    import numpy as np
    import torch

    from act3d.data.bounds import compute_bounds
    from act3d.data.dataset import KeyposeDataset
    from act3d.model.fpn import COARSE_STRIDE
    from act3d.model.lifting import crop_to_box, lift_tokens

    bounds = compute_bounds([path], margin=bounds_margin)  # as training stores them in the model config
    lower = torch.tensor(bounds.lower, dtype=torch.float32)
    upper = torch.tensor(bounds.upper, dtype=torch.float32)
    dataset = KeyposeDataset([path], CAMERAS, None, None, seed=0)
    out: dict = {}
    for margin in margins:
        distances = []
        for i in range(len(dataset)):
            sample = dataset[i]
            valid = sample["valid"]
            if margin is not None:
                valid = crop_to_box(sample["xyz"], valid, lower, upper, margin)
            pos, token_valid, _ = lift_tokens(sample["xyz"], valid, COARSE_STRIDE)
            pos = pos.permute(0, 2, 3, 1)[token_valid]
            distances.append(float((pos - sample["target_position"]).norm(dim=-1).min()))
        d = np.array(distances)
        out["none" if margin is None else f"{margin:g}"] = {"mean_m": round(float(d.mean()), 4),
                                                           "max_m": round(float(d.max()), 4),
                                                           "keyposes": len(d)}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reach_target")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--demos", help="an existing demo file instead of recording")
    parser.add_argument("--bounds-margin", type=float, default=0.04, help="as data.bounds_margin in training")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.demos
        if path is None:
            from act3d.sim.env import EnvConfig
            from act3d.sim.runner.expert_demos import record_demos

            path = str(Path(tmp) / "demos.hdf5")
            record_demos([args.task], args.episodes, path, seed=0, config=EnvConfig(image_size=args.image_size))
        result = nearest_token_distances(path, [None, 0.0, 0.05, 0.1], args.bounds_margin)
    print(json.dumps({"task": args.task, "image_size": args.image_size, "demos": args.demos or args.episodes,
                      "nearest_coarse_token_by_crop_margin": result}, indent=2))


if __name__ == "__main__":
    main()
