"""Effect of the rotary encoding's position scale on learning speed, printed as JSON.

Trains the same small Act3D (backbone "none", MiniLM language, C=48) on the synthetic "reach the named
box" scenes of tests/synthetic_scenes.py for each ``position_scale`` and reports, every 100 steps, the
fraction of 64 held-out scenes predicted within 2 cm and the median error (metres).

    python benchmarks/bench_position_scale.py --scales 1 10 50 --steps 600
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from synthetic_scenes import WORKSPACE, held_out_errors, make_scenes, train_on_scenes  # noqa: E402

from act3d.model import Act3D, Act3DConfig  # noqa: E402


def run(scale: float, steps: int, lr: float) -> dict:
    torch.manual_seed(0)
    cfg = Act3DConfig(backbone="none", language="minilm", embedding_dim=48, num_heads=4, num_ghost_points_train=300,
                      num_ghost_points_eval=3000, workspace_lower=WORKSPACE[0], workspace_upper=WORKSPACE[1],
                      position_scale=scale, rotation_loss_weight=0.0)
    model = Act3D(cfg)
    test = make_scenes(64, seed=2)
    curve = []

    def record(step: int) -> None:
        if step % 100 == 0 or step == steps:
            err = held_out_errors(model, test)
            curve.append({"step": step, "within_2cm": round((err < 0.02).float().mean().item(), 3),
                          "median_error_m": round(err.median().item(), 4)})

    start = time.time()
    train_on_scenes(model, make_scenes(256, seed=1), steps, lr=lr, on_step=record)
    return {"position_scale": scale, "steps": steps, "lr": lr, "seconds": round(time.time() - start, 1),
            "curve": curve}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 10.0, 50.0])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--lr", type=float, default=1e-3)
    args = parser.parse_args()
    print(json.dumps([run(s, args.steps, args.lr) for s in args.scales], indent=2))


if __name__ == "__main__":
    main()
