"""``act3d viz``: what a checkpoint sees and predicts for one observation of a demo file.

    act3d viz --checkpoint DIR --data FILE --demo I --keypose K --out DIR

writes DIR/scene.html (interactive, works offline) and DIR/<camera>.png (predicted and true
positions projected). The observation is the one the policy would act on before keypose K (step 0
for K = 0, else keypose K - 1); the ground truth is keypose K.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "viz", help="interactive 3D page + per-camera PNGs of a checkpoint's prediction on one demo observation"
    )
    p.add_argument("--checkpoint", required=True,
                   help="checkpoint directory (config.json + model.safetensors, or a folder holding pretrained_model/)")
    p.add_argument("--data", required=True, help="demo file (.hdf5)")
    p.add_argument("--demo", type=int, default=0, help="demo index in the file (default 0)")
    p.add_argument("--keypose", type=int, default=0,
                   help="target keypose index K: observe at keypose K-1 (step 0 for K=0), compare with K (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--max-points", type=int, default=30000, help="scene points drawn (default 30000)")
    p.add_argument("--device", default="cpu", help="torch device for the policy (default cpu)")
    p.set_defaults(func=_viz)


def resolve_checkpoint(path: str | Path) -> Path:
    """``path`` itself when it holds config.json, else ``path/pretrained_model`` when that does."""
    path = Path(path)
    for candidate in (path, path / "pretrained_model"):
        if (candidate / "config.json").is_file():
            return candidate
    raise FileNotFoundError(f"--checkpoint {path}: no config.json there or in {path / 'pretrained_model'}")


def _viz(args: argparse.Namespace) -> int:
    from act3d.data.store import DemoReader
    from act3d.viz.checks import VizError
    from act3d.viz.demo_sample import demo_sample

    if args.max_points < 1:
        raise VizError(f"--max-points: expected >= 1, got {args.max_points}")
    checkpoint = resolve_checkpoint(args.checkpoint)
    from act3d.policy import Act3DPolicy
    from act3d.viz.prediction import visualize_prediction

    policy = Act3DPolicy.from_checkpoint(checkpoint, device=args.device)
    with DemoReader(args.data) as reader:
        if not 0 <= args.demo < len(reader):
            raise VizError(f"--demo: {args.demo} out of range, {args.data} holds {len(reader)} demos")
        sample = demo_sample(reader[args.demo], args.keypose, cameras=policy.cameras)
    notes = [f"checkpoint {checkpoint}; data {args.data} demo {args.demo}: observation at step {sample.obs_step}, "
             f"true keypose {args.keypose} at step {sample.target_step}"]
    result = visualize_prediction(policy, sample.observation, args.out, truth=sample.truth,
                                  max_points=args.max_points, notes=notes)
    print(f"wrote {result.html}")
    for path in result.images.values():
        print(f"wrote {path}")
    return 0
