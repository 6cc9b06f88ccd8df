"""``act3d sim``: list the tasks, record expert demonstrations, evaluate a policy."""

from __future__ import annotations

import importlib
import json

from act3d.errors import ConfigError
from act3d.sim.task_names import DEFAULT_TASKS, TASKS_HELP
from act3d.sim.world.render_quality import RENDER_QUALITIES

RAY_HELP = ("episodes as Ray tasks on a cluster: 'auto' (the running one), 'local' (a new one on this machine), "
            "HOST:PORT or ray://HOST:10001; default: --workers local processes (docs/scale.md)")
GOAL_BACKOFF_HELP = ("executor option, off by default: retry a keypose where the gripper collides moved back along "
                     "the gripper's approach axis, in 2.5 mm steps up to this many metres (e.g. 0.01); the results "
                     "count the keyposes it moved")


def _env_config(args):
    from act3d.sim.env import EnvConfig
    from act3d.sim.motion.planner import PlannerConfig

    if args.image_size < 16:
        raise ConfigError(f"--image-size must be >= 16, got {args.image_size}")
    return EnvConfig(image_size=args.image_size, camera_noise=getattr(args, "camera_noise", 0.0),
                     render_quality=args.render_quality,
                     planner=PlannerConfig(goal_backoff=getattr(args, "goal_backoff", 0.0)))


def _list(args) -> int:
    from act3d.sim.suites import PERACT18_VARIATIONS, SUITES, missing_tasks
    from act3d.sim.tasks import TASKS

    if args.suite is not None and args.suite not in SUITES:
        raise ConfigError(f"--suite: unknown suite {args.suite!r}; suites: {', '.join(SUITES)}")
    names = list(TASKS) if args.suite is None else list(SUITES[args.suite])
    missing = missing_tasks(args.suite) if args.suite else []
    for name in names:
        if name not in TASKS:
            print(f"{name}  (not built yet)")
            continue
        if name in missing:
            print(f"{name}  (not built yet: this project's {name} has {len(TASKS[name].variations)} variations, "
                  f"not {args.suite}'s {PERACT18_VARIATIONS[name]})")
        task = TASKS[name]
        suites = [s for s, members in SUITES.items() if name in members]
        print(f"{name}  ({len(task.variations)} variations; suites: {', '.join(suites) or '-'})")
        print(f"  variations: {', '.join(dict.fromkeys(task.variations))}")
        print(f"  example:    {task.example_instruction(0)!r}")
    for suite, members in SUITES.items():
        if args.suite in (None, suite):
            missing = missing_tasks(suite)
            print(f"suite {suite}: {len(members) - len(missing)} of {len(members)} tasks built"
                  + (f"; not built yet: {', '.join(missing)}" if missing else ""))
    return 0


def _demos(args) -> int:
    from act3d.sim.runner.expert_demos import record_demos
    from act3d.sim.task_names import parse_tasks

    try:
        stats = record_demos(parse_tasks(args.tasks), args.episodes, args.out, args.seed, args.workers,
                             _env_config(args), ray_address=args.ray, resume=args.resume)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: record_demos said what the file keeps
        return 130
    print(f"{'task':<26}{'ok':>5}{'tried':>7}{'rate':>8}{'keypose mismatch':>18}  failures")
    for task, s in stats.items():
        print(f"{task:<26}{s['succeeded']:>5}{s['attempted']:>7}{s['success_rate']:>8.1%}"
              f"{s['keypose_mismatches']:>18}  {s['failures'] or '-'}")
    print(f"wrote {sum(s['succeeded'] for s in stats.values())} demos to {args.out}")
    return 0


def _load_policy(spec: str):
    """``expert`` or ``package.module:factory`` (a callable(env) -> policy, or a policy object)."""
    if spec == "expert":
        from act3d.sim.runner.expert_policy import expert_factory

        return expert_factory
    if ":" not in spec:
        raise ConfigError(f"--policy must be 'expert' or 'package.module:attribute', got {spec!r}")
    module, attr = spec.split(":", 1)
    return getattr(importlib.import_module(module), attr)


def _eval(args) -> int:
    from act3d.sim.runner.evaluate import evaluate
    from act3d.sim.task_names import parse_tasks
    from act3d.viz.project import keypose_video_frame

    policy = _load_policy(args.policy)
    res = evaluate(
        policy, parse_tasks(args.tasks), args.episodes, args.seed, args.workers, args.max_keyposes, _env_config(args),
        args.video_dir, cameras=not args.no_cameras, annotate=keypose_video_frame, ray_address=args.ray,
    )
    print(f"{'task':<26}{'success':>9}{'planner fail':>14}{'policy fail':>13}{'backed off':>12}  per variation")
    for task, r in res["tasks"].items():
        per_var = " ".join(f"{v}:{x['successes']}/{x['episodes']}" for v, x in r["variations"].items())
        print(f"{task:<26}{r['success_rate']:>9.1%}{r['planner_failures']:>14}{r['policy_failures']:>13}"
              f"{r['backed_off_keyposes']:>12}  {per_var}")
    print(f"mean success {res['mean_success_rate']:.1%}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("sim", help="simulated benchmark: tasks, expert demos, evaluation")
    sub = p.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    ls = sub.add_parser("list", help="print every task (or a suite's), its variations and an example instruction")
    ls.add_argument("--suite", default=None, help="only this suite's tasks (act3d8, peract18)")
    ls.set_defaults(func=_list)

    def common(q, episodes_help):
        q.add_argument("--tasks", default=DEFAULT_TASKS, help=TASKS_HELP)
        q.add_argument("--episodes", type=int, default=10, help=episodes_help)
        q.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
        q.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
        q.add_argument("--ray", default=None, metavar="ADDRESS", help=RAY_HELP)
        q.add_argument("--image-size", type=int, default=128, help="square camera resolution (default 128)")
        q.add_argument("--render-quality", default="full", choices=tuple(RENDER_QUALITIES),
                       help="renderer preset: 'full' (robosuite's scene as shipped; every earlier demo) or 'fast' "
                            "(no reflection or anti-aliasing, decimated arm meshes: rendering about 6x cheaper); "
                            "a policy must be evaluated with its training demos' preset (default full)")

    d = sub.add_parser("demos", help="record expert demonstrations into an HDF5 file")
    common(d, "episodes per task (default 10); failed expert episodes are discarded and counted")
    d.add_argument("--out", required=True, help="HDF5 file to create or append to")
    d.add_argument("--resume", action="store_true",
                   help="continue the interrupted run recorded in --out: record only its missing episodes (refused "
                        "when the tasks, episodes, seed, expert versions or simulator settings differ)")
    d.set_defaults(func=_demos)

    e = sub.add_parser("eval", help="evaluate a policy on evaluation seeds (disjoint from training seeds)")
    common(e, "episodes per task (default 10)")
    e.add_argument("--policy", default="expert", help="'expert' or 'package.module:factory' (factory(env) -> policy)")
    e.add_argument("--max-keyposes", type=int, default=25, help="decisions per episode (default 25)")
    e.add_argument("--camera-noise", type=float, default=0.0, help="std (m) of random camera displacement")
    e.add_argument("--goal-backoff", type=float, default=0.0, metavar="METRES", help=GOAL_BACKOFF_HELP)
    e.add_argument("--video-dir", default=None, help="write one GIF per episode here")
    e.add_argument("--no-cameras", action="store_true", help="do not render (privileged policies only)")
    e.add_argument("--out", default=None, help="write the full results as JSON here")
    e.set_defaults(func=_eval)
