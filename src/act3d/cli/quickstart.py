"""``act3d quickstart``: demos -> train -> evaluate on a small task set (see :mod:`act3d.workflows.quickstart`)."""

from __future__ import annotations

from act3d.workflows.quickstart import DEFAULT_TASKS


def _run(args) -> int:
    from act3d.sim.task_names import parse_tasks
    from act3d.workflows.quickstart import quickstart

    quickstart(args.out, parse_tasks(args.tasks), args.demos, args.episodes, args.workers, args.set)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("quickstart", help="demos -> train -> evaluate on a small task set (CPU, ~30 min)")
    p.add_argument("--out", default="outputs/quickstart", help="output folder")
    p.add_argument("--tasks", default=",".join(DEFAULT_TASKS), help="comma-separated task names")
    p.add_argument("--demos", type=int, default=150, help="expert demos per task")
    p.add_argument("--episodes", type=int, default=25, help="evaluation episodes per task")
    p.add_argument("--workers", type=int, default=2, help="worker processes for demos and evaluation")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="training config overrides")
    p.set_defaults(func=_run)
