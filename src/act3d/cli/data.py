"""``act3d data`` subcommands: inspect, validate, score, import-rlbench, viz."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    parser = subparsers.add_parser("data", help="inspect, validate and import demonstration files")
    sub = parser.add_subparsers(dest="data_command", metavar="SUBCOMMAND", required=True)

    p = sub.add_parser("inspect", help="print tasks, variations, demos, keyposes and workspace bounds")
    p.add_argument("file", help="demo file (.hdf5)")
    p.add_argument(
        "--margin", type=float, default=0.04, help="workspace-bounds margin in metres (default 0.04)"
    )
    p.add_argument(
        "--max-yaw", type=float, default=0.0,
        help="also print, per task, the share of keypose targets that a yaw rotation in [-MAX_YAW, MAX_YAW] "
        "radians about the workspace centre (training's data.max_yaw) moves out of the workspace box",
    )
    p.set_defaults(func=_inspect)

    p = sub.add_parser("validate", help="check a demo file; one line per problem, exit code 1 if any")
    p.add_argument("file", help="demo file (.hdf5)")
    p.set_defaults(func=_validate)

    p = sub.add_parser("import-rlbench", help="convert RLBench episode folders into a demo file (appends)")
    p.add_argument("src", help="RLBench folder: a task, variation, episodes or single-episode folder")
    p.add_argument("dst", help="demo file to create or append to")
    p.add_argument("--cameras", nargs="+", help="cameras to import (default: every camera found)")
    p.add_argument("--task", help="task name (default: inferred from <task>/variation<N>/episodes/...)")
    p.add_argument(
        "--all-frames", action="store_true", help="store every step's images (default: step 0 and keyposes)"
    )
    p.add_argument(
        "--velocity-threshold", type=float, default=0.1, help="keypose joint-speed threshold, rad/s"
    )
    p.add_argument("--cooldown", type=int, default=4, help="steps between velocity keyposes")
    p.add_argument(
        "--default-ignore-collisions",
        type=int,
        choices=(0, 1),
        default=0,
        help="ignore_collisions stored for episodes that record none (upstream RLBench; PerAct's fork "
        "records it): 0 = plan with collision checking (default), 1 = ignore collisions",
    )
    p.set_defaults(func=_import_rlbench)

    p = sub.add_parser("score", help="a checkpoint's keypose errors on recorded demos, per task and keypose (offline)")
    p.add_argument("checkpoint", help="pretrained_model folder, checkpoints/<step> folder, or training output folder")
    p.add_argument("files", nargs="+", help="demo files (.hdf5) with the checkpoint's cameras and image size")
    p.add_argument("--batch-size", type=int, default=8, help="samples per forward pass (default 8)")
    p.add_argument("--seed", type=int, default=0, help="ghost-point sampling seed (default 0)")
    p.add_argument("--refine-passes", type=int, default=None, metavar="N",
                   help="inference refinement passes (default: the checkpoint config's refine_passes)")
    p.add_argument("--ghost-points", type=int, default=None, metavar="N",
                   help="inference ghost points over all stages (default: the checkpoint config's)")
    p.add_argument("--out", help="also write scores.json into this folder")
    p.set_defaults(func=_score)

    p = sub.add_parser("viz", help="a demo's keyposes as a 3D path over its point cloud, its images at the keyposes")
    p.add_argument("file", help="demo file (.hdf5)")
    p.add_argument("--demo", type=int, default=0, help="demo index in the file (default 0)")
    p.add_argument("--out", help="output folder (default: <file without .hdf5>_viz beside the file)")
    p.set_defaults(func=_viz)


def _inspect(args: argparse.Namespace) -> int:
    from collections import defaultdict

    from act3d.data.bounds import compute_bounds
    from act3d.data.schema import DataError
    from act3d.data.store import DemoReader

    if not args.max_yaw >= 0:  # NaN too
        raise DataError(f"--max-yaw: must be >= 0 radians, got {args.max_yaw}")
    with DemoReader(args.file) as reader:
        print(f"{args.file}: {len(reader)} demos, tasks: {', '.join(reader.tasks()) or '-'}")
        variations: dict[str, set[int]] = defaultdict(set)
        for name, view in zip(reader.names, reader, strict=True):
            variations[view.task].add(view.variation)
            cams = ", ".join(f"{c} {view.image_size(c)[1]}x{view.image_size(c)[0]}" for c in view.cameras)
            print(
                f"  {name}: task {view.task} variation {view.variation}, {view.num_steps} steps, "
                f"{view.num_frames} frames [{cams}], keyposes {view.keypose_indices.tolist()}, "
                f"instruction {view.instructions[0]!r}"
            )
        for task, vs in sorted(variations.items()):
            print(f"  task {task}: variations {sorted(vs)}")
        if len(reader):
            bounds = compute_bounds(reader, margin=args.margin)
            lo, hi = _fmt(bounds.lower), _fmt(bounds.upper)
            print(f"workspace bounds (margin {args.margin} m): lower {lo} upper {hi}")
            for task, b in bounds.tasks.items():
                print(f"  {task}: lower {_fmt(b.lower)} upper {_fmt(b.upper)}")
            if args.max_yaw > 0:
                _print_yaw_outside(reader, bounds, args.max_yaw)
    return 0


def _print_yaw_outside(reader, bounds, max_yaw: float) -> None:
    import numpy as np

    from act3d.data.augment import yaw_outside_fraction

    targets: dict[str, list] = {}
    for view in reader:
        targets.setdefault(view.task, []).append(np.asarray(view.step("ee_position"))[view.keypose_indices])
    print(f"keypose targets outside the workspace box under a yaw in +-{max_yaw} rad about its centre:")
    for task, points in sorted(targets.items()):
        points = np.concatenate(points)
        share = yaw_outside_fraction(points, bounds, max_yaw)  # every demo has >= 1 keypose (the schema)
        print(f"  {task}: {100 * share:.1f}% of {len(points)} keyposes")


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"


def _validate(args: argparse.Namespace) -> int:
    from act3d.data.file_check import validate_file

    problems = validate_file(args.file)
    for p in problems:
        print(p)
    if not problems:
        print(f"{args.file}: ok")
    return 1 if problems else 0


def _score(args: argparse.Namespace) -> int:
    from act3d.workflows.demo_scores import score_demos, score_table, write_scores

    scores = score_demos(args.checkpoint, args.files, batch_size=args.batch_size, seed=args.seed,
                         refine_passes=args.refine_passes, num_ghost_points=args.ghost_points)
    print(f"{scores['checkpoint']}: {scores['samples']} keyposes from {len(args.files)} file(s), "
          f"{scores['refine_passes']} refinement pass(es), {scores['num_ghost_points']} ghost points")
    print(score_table(scores))
    if args.out:
        print(f"scores: {write_scores(scores, args.out)}")
    return 0


def _import_rlbench(args: argparse.Namespace) -> int:
    from act3d.data.keyposes import KeyposeConfig
    from act3d.data.rlbench import import_rlbench

    summary = import_rlbench(
        args.src,
        args.dst,
        cameras=args.cameras,
        task=args.task,
        all_frames=args.all_frames,
        keypose_config=KeyposeConfig(args.velocity_threshold, args.cooldown),
        default_ignore_collisions=bool(args.default_ignore_collisions),
    )
    print(f"{args.dst}: wrote {len(summary.written)} demos, skipped {len(summary.skipped)} already imported")
    if summary.ignore_collisions_defaulted:
        print(
            f"{args.dst}: {len(summary.ignore_collisions_defaulted)} of them record no ignore_collisions "
            f"(upstream RLBench): stored {args.default_ignore_collisions} at every step "
            "(set with --default-ignore-collisions)"
        )
    return 0


def _viz(args: argparse.Namespace) -> int:
    from pathlib import Path

    from act3d.viz.demo_viz import write_demo_viz  # no model import: act3d.viz.demo_viz is model-free

    out = Path(args.out) if args.out else Path(args.file).with_name(Path(args.file).stem + "_viz")
    result = write_demo_viz(args.file, args.demo, out)
    print(f"wrote {result.html}\nwrote {result.strip}")
    return 0
