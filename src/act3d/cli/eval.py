"""``act3d eval CHECKPOINT``: a checkpoint in the simulation benchmark, over runs, with a report."""

from __future__ import annotations

from pathlib import Path

from act3d.cli.sim import GOAL_BACKOFF_HELP, RAY_HELP
from act3d.sim.task_names import DEFAULT_TASKS, TASKS_HELP


def _run(args) -> int:
    from act3d.sim.task_names import parse_tasks
    from act3d.workflows.evaluation import evaluate_checkpoint, failure_table, markdown_table

    report = evaluate_checkpoint(
        args.checkpoint, parse_tasks(args.tasks), args.out, episodes=args.episodes, runs=args.runs, seed=args.seed,
        workers=args.workers, num_ghost_points=args.ghost_points, camera_noise=args.camera_noise, videos=args.videos,
        image_size=args.image_size, max_keyposes=args.max_keyposes, stop_on_repeat=not args.no_early_stop,
        device=args.device, ray_address=args.ray, goal_backoff=args.goal_backoff, resume=args.resume,
        refine_passes=args.refine_passes, camera_swing=args.camera_swing, camera_lift=args.camera_lift,
    )
    print(markdown_table(report["summary"]))
    print(failure_table(report["summary"]))
    print(f"report: {Path(args.out) / 'report.md'}  results: {Path(args.out) / 'results.json'}  "
          f"chart: {Path(args.out) / 'success.png'}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("eval", help="evaluate a checkpoint in the simulation benchmark")
    p.add_argument("checkpoint", help="pretrained_model folder, checkpoints/<step> folder, or training output folder")
    p.add_argument("--tasks", default=DEFAULT_TASKS, help=TASKS_HELP)
    p.add_argument("--episodes", type=int, default=25, help="episodes per task per run")
    p.add_argument("--runs", type=int, default=1, help="repeated runs (mean and std are reported)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (episode seeds are disjoint from training)")
    p.add_argument("--workers", type=int, default=1, help="worker processes")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help=RAY_HELP)
    p.add_argument("--device", default="cpu",
                   help="where the policy runs in the workers: cpu (default), cuda, or auto (cuda where a worker "
                        "process has it, else cpu)")
    p.add_argument("--ghost-points", type=int, default=None, help="inference ghost points (default: the config's)")
    p.add_argument("--refine-passes", type=int, default=None, metavar="N",
                   help="inference refinement passes: the fine stages run again N times, anchored at the previous "
                        "final position (default: the checkpoint config's refine_passes)")
    p.add_argument("--camera-noise", type=float, default=0.0,
                   help="random camera displacement std, metres (it also changes the episodes' object placement)")
    p.add_argument("--camera-swing", type=float, default=0.0, metavar="DEG",
                   help="new viewpoints, same episodes: turn each fixed camera about the vertical axis through the "
                        "workspace centre by +DEG or -DEG (sign drawn per camera and episode), still looking at it")
    p.add_argument("--camera-lift", type=float, default=0.0, metavar="METRES",
                   help="with --camera-swing (or alone): raise each fixed camera by this much")
    p.add_argument("--image-size", type=int, default=None, help="render size (default: the checkpoint's)")
    p.add_argument("--max-keyposes", type=int, default=25, help="keypose predictions per episode at most")
    p.add_argument("--no-early-stop", action="store_true",
                   help="do not end an episode when the policy repeats a keypose that changed nothing")
    p.add_argument("--goal-backoff", type=float, default=0.0, metavar="METRES", help=GOAL_BACKOFF_HELP)
    p.add_argument("--videos", action="store_true", help="write a GIF per episode")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted evaluation in --out: reuse the episodes saved in OUT/episodes.jsonl "
                        "(refused when the checkpoint or a setting differs; tasks, episodes and runs may grow)")
    p.add_argument("--out", default="outputs/eval", help="output folder")
    p.set_defaults(func=_run)
