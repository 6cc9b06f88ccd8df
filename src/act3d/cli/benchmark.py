"""``act3d benchmark``: demos -> train -> evaluate -> report (see :mod:`act3d.workflows.demos_train_eval`)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from act3d.cli.sim import GOAL_BACKOFF_HELP, RAY_HELP
from act3d.sim.task_names import DEFAULT_TASKS, TASKS_HELP
from act3d.sim.world.render_quality import RENDER_QUALITIES


def _run(args) -> int:
    from act3d.sim.task_names import parse_tasks
    from act3d.workflows.demos_train_eval import benchmark, format_duration

    tasks = parse_tasks(args.tasks)  # each task once, in the order given
    command = "act3d " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["benchmark"] else None
    result = benchmark(args.out, tasks, args.demos, args.config, args.set, args.episodes, args.runs, args.workers,
                       args.seed, args.max_keyposes, command=command, procs=args.procs, ray_address=args.ray,
                       render_quality=args.render_quality, goal_backoff=args.goal_backoff,
                       camera_swing=args.camera_swing, camera_lift=args.camera_lift)
    print((Path(args.out) / "report.md").read_text())
    print(f"total {format_duration(result['seconds']['total'])}; report: {Path(args.out) / 'report.md'}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("benchmark", help="demos -> train -> evaluate -> report, repeatable (reuses demos, "
                                                "resumes training)")
    p.add_argument("--tasks", default=DEFAULT_TASKS, help=TASKS_HELP)
    p.add_argument("--demos", type=int, default=100, help="expert demos per task (default 100)")
    p.add_argument("--out", default="outputs/benchmark", help="output folder (default outputs/benchmark)")
    p.add_argument("--config", default="cpu-quickstart", help="named training config or file (default cpu-quickstart)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="training config overrides")
    p.add_argument("--episodes", type=int, default=25, help="evaluation episodes per task per run (default 25)")
    p.add_argument("--runs", type=int, default=3, help="evaluation runs (default 3)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    p.add_argument("--max-keyposes", type=int, default=25, help="keypose predictions per episode at most (default 25)")
    p.add_argument("--workers", type=int, default=2, help="worker processes for demos and evaluation (default 2)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help=RAY_HELP + "; training is unchanged")
    p.add_argument("--procs", type=int, default=1, help="training processes (act3d train --procs; optim.batch_size "
                                                        "is per process; default 1)")
    p.add_argument("--render-quality", default="full", choices=tuple(RENDER_QUALITIES),
                   help="renderer preset of the demos and the evaluation (act3d sim demos --render-quality; "
                        "default full)")
    p.add_argument("--goal-backoff", type=float, default=0.0, metavar="METRES", help=GOAL_BACKOFF_HELP)
    p.add_argument("--camera-swing", type=float, default=0.0, metavar="DEG",
                   help="also evaluate the same episodes with each fixed camera swung +/-DEG about the workspace "
                        "centre (act3d eval --camera-swing) and report both")
    p.add_argument("--camera-lift", type=float, default=0.0, metavar="METRES",
                   help="with --camera-swing: also raise each fixed camera by this much")
    p.set_defaults(func=_run)
