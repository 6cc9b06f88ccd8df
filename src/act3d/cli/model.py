"""``act3d model``: inspect and smoke-test the network without any data.

    act3d model summary [--config NAME|FILE]     parameter counts and the full config
    act3d model smoke   [--config NAME|FILE]     one training step + one inference on a random scene
"""

from __future__ import annotations

import argparse
import json
import time

CONFIG_HELP = "a named config (e.g. paper-multi-task) or a model / training config file (JSON or TOML)"


def _load_config(name_or_path: str | None):
    from act3d.model import Act3DConfig
    from act3d.train.config import find_config, read_config_file

    if name_or_path is None:
        return Act3DConfig()
    cfg = read_config_file(find_config(name_or_path))
    return Act3DConfig.from_dict(cfg.get("model", cfg))  # a training config holds the model under "model"


def _summary(args: argparse.Namespace) -> int:
    from act3d.model import Act3D

    model = Act3D(_load_config(args.config))
    total = sum(p.numel() for p in model.parameters())
    print(json.dumps({"trainable_parameters": model.num_trainable_parameters(), "all_parameters": total,
                      "config": model.config.to_dict()}, indent=2))
    return 0


def _smoke(args: argparse.Namespace) -> int:
    import torch

    from act3d.model import Act3D, Act3DInputs, Targets, act3d_loss

    cfg = _load_config(args.config)
    torch.manual_seed(0)
    model = Act3D(cfg)
    B, n, S = 1, args.cameras, args.image_size
    lo, hi = torch.tensor(cfg.workspace_lower), torch.tensor(cfg.workspace_upper)
    xyz = lo.view(1, 1, 3, 1, 1) + torch.rand(B, n, 3, S, S) * (hi - lo).view(1, 1, 3, 1, 1)
    tokens, mask = model.encode_instructions(["pick up the red block"])
    inputs = Act3DInputs(torch.rand(B, n, 3, S, S), xyz, torch.ones(B, n, S, S, dtype=torch.bool),
                         (lo + hi)[None] / 2, torch.tensor([[1.0, 0.0, 0.0, 0.0]]), torch.ones(B), tokens, mask)
    target = Targets((lo + hi)[None] / 2, torch.tensor([[1.0, 0.0, 0.0, 0.0]]), torch.ones(B), torch.zeros(B))
    model.train()
    start = time.perf_counter()
    losses = act3d_loss(model(inputs, target_position=target.position), target, cfg)
    losses["total"].backward()
    train_s = time.perf_counter() - start
    model.eval()
    start = time.perf_counter()
    with torch.no_grad():
        out = model(inputs)
    infer_s = time.perf_counter() - start
    print(json.dumps({
        "trainable_parameters": model.num_trainable_parameters(),
        "loss": {k: round(float(v.detach()), 4) for k, v in losses.items()},
        "predicted_position": [round(float(v), 4) for v in out.position[0]],
        "train_step_s": round(train_s, 3), "inference_s": round(infer_s, 3),
    }, indent=2))
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("model", help="inspect or smoke-test the Act3D network")
    sub = parser.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    summary = sub.add_parser("summary", help="parameter counts and the full config")
    summary.add_argument("--config", help=CONFIG_HELP)
    summary.set_defaults(func=_summary)
    smoke = sub.add_parser("smoke", help="one training step and one inference on a random scene")
    smoke.add_argument("--config", help=CONFIG_HELP)
    smoke.add_argument("--cameras", type=int, default=4)
    smoke.add_argument("--image-size", type=int, default=128)
    smoke.set_defaults(func=_smoke)
