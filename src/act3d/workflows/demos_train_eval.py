"""``act3d benchmark``: the whole benchmark as one repeatable command, everything under ``--out``.

1. demos: ``episodes`` expert episodes per task (training seeds 0 .. demos - 1) into ``demos.hdf5``;
   reused when ``demos.json`` (written after a finished recording) asks for the same tasks, demo
   count, image size and expert versions (``Task.expert_version``) and the file still holds the
   demos it counted; a demo file that does not match is an error (never overwritten). An interrupted recording
   (``demos.partial.hdf5``) is resumed (:func:`act3d.sim.runner.expert_demos.record_demos`' ``resume``), or
   recorded again when its settings differ.
2. train: the named config (``--config``, ``--set`` overrides, as ``act3d train``) into ``train/``,
   resuming when it already holds checkpoints (the config must then be the same, as for ``--resume``).
3. evaluate: ``runs`` x ``episodes`` per task with
   :func:`act3d.workflows.evaluation.evaluate_checkpoint` into ``eval/``, reusing the episodes an
   interrupted evaluation of the same checkpoint and settings saved there (``eval/episodes.jsonl``; a log
   of other settings, e.g. another ``goal_backoff``, is replaced by a new evaluation).
4. report: ``report.md`` (settings, wall time per phase, success table, failure categories) and
   ``benchmark.json`` (the same, machine-readable).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from act3d.atomic import write_text
from act3d.data.schema import SIM_RENDER_QUALITY_BEFORE_PRESETS
from act3d.errors import ConfigError
from act3d.sim.world.render_quality import DEFAULT_RENDER_QUALITY
from act3d.sim.world.render_quality import render_quality as check_render_quality

DEMO_FILE, DEMO_RECORD = "demos.hdf5", "demos.json"


def format_duration(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h} h {m} min {s} s" if h else f"{m} min {s} s" if m else f"{s} s"


def _phase(n: int, text: str) -> float:
    print(f"[{n}/4] {text} ({time.strftime('%H:%M:%S')})", flush=True)
    return time.time()


def _done(n: int, start: float) -> float:
    seconds = time.time() - start
    print(f"[{n}/4] done in {format_duration(seconds)}", flush=True)
    return round(seconds, 1)


def demo_counts(path: Path) -> dict[str, int]:
    """Demos per task in a demo file."""
    from act3d.data.store import DemoReader

    counts: dict[str, int] = {}
    with DemoReader(path) as reader:
        for view in reader:
            counts[view.task] = counts.get(view.task, 0) + 1
    return counts


def prepare_demos(
    folder: Path, tasks: list[str], demos: int, image_size: int, workers: int, ray_address: str | None = None,
    render_quality: str = DEFAULT_RENDER_QUALITY,
) -> dict:
    """Record the demos into ``folder/demos.hdf5`` (in ``workers`` processes, or as Ray tasks on the
    cluster at ``ray_address``) or reuse them (see the module docstring).
    Returns ``{"path", "reused", "counts": {task: demos}, "record": recording stats or None}``."""
    from act3d.sim.env import EnvConfig
    from act3d.sim.runner.expert_demos import record_demos
    from act3d.sim.tasks import get_task

    path, record_path = folder / DEMO_FILE, folder / DEMO_RECORD
    wanted = {"tasks": sorted(tasks), "demos": demos, "seed": 0, "image_size": image_size,
              "render_quality": render_quality,
              "expert_versions": {t: get_task(t).expert_version for t in sorted(tasks)}}
    if path.exists():
        record = json.loads(record_path.read_text()) if record_path.exists() else None
        if record is None:
            raise ConfigError(f"--out: {path} was not recorded by a finished `act3d benchmark` (no {DEMO_RECORD}); "
                             "remove it or choose another --out")
        # a record written before presets existed holds demos rendered with the then only renderer
        asked = {k: record.get(k, SIM_RENDER_QUALITY_BEFORE_PRESETS if k == "render_quality" else None)
                 for k in wanted}
        if asked != wanted:
            diff = ", ".join(f"{k} {asked[k]} (asked {wanted[k]})" for k in wanted if asked[k] != wanted[k])
            raise ConfigError(f"--out: {path} holds other demos: {diff}; remove it or choose another --out "
                             "(--tasks, --demos, --render-quality, the config's image size and the tasks' expert "
                             "versions must match)")
        counts = demo_counts(path)
        if counts != record["counts"]:
            raise ConfigError(f"--out: {path} holds {counts}, but {DEMO_RECORD} recorded {record['counts']}; "
                             "remove both to record again")
        return {"path": str(path), "reused": True, "counts": counts, "record": None}
    partial = folder / "demos.partial.hdf5"
    config = EnvConfig(image_size=image_size, render_quality=render_quality)
    interrupted = partial.exists()
    try:  # an interrupted recording of ours goes on where it stopped
        stats = record_demos(tasks, demos, str(partial), seed=0, workers=workers, config=config,
                             ray_address=ray_address, resume=True)
    except ConfigError as err:  # ... unless it was recorded with other settings: then it is recorded again
        if not interrupted:
            raise
        print(f"{err}: recording {partial} again", flush=True)
        partial.unlink()
        stats = record_demos(tasks, demos, str(partial), seed=0, workers=workers, config=config,
                             ray_address=ray_address)
    counts = demo_counts(partial)
    missing = [t for t in tasks if counts.get(t, 0) == 0]
    if missing:
        raise RuntimeError(f"the expert solved no episode of {', '.join(missing)}; see {partial}")
    write_text(record_path, json.dumps({**wanted, "counts": counts, "stats": stats}, indent=2) + "\n")
    partial.rename(path)
    return {"path": str(path), "reused": False, "counts": counts, "record": stats}


def _check(name: str, value: int, low: int = 1) -> None:
    if value < low:
        raise ConfigError(f"{name}: must be >= {low}, got {value}")


def benchmark(
    out: str | Path, tasks: list[str], demos: int = 100, config: str = "cpu-quickstart",
    overrides: list[str] | None = None, episodes: int = 25, runs: int = 3, workers: int = 2, seed: int = 0,
    max_keyposes: int = 25, command: str | None = None, procs: int = 1, ray_address: str | None = None,
    render_quality: str = DEFAULT_RENDER_QUALITY, goal_backoff: float = 0.0, camera_swing: float = 0.0,
    camera_lift: float = 0.0,
) -> dict:
    """Demos -> training -> evaluation -> report (see the module docstring). Returns what
    ``benchmark.json`` holds: ``settings``, ``seconds`` per phase, ``demos``, ``checkpoint``, ``summary``.
    ``ray_address``: record and evaluate the episodes as Ray tasks there (:func:`act3d.sim.runner.workers.run_jobs`)
    instead of in ``workers`` local processes; training is unchanged. ``render_quality``: the demos' renderer
    preset (:mod:`act3d.sim.world.render_quality`); the evaluation renders with the checkpoint's, which is the same.
    ``goal_backoff``: the evaluation's executor option (metres, 0 = off; :func:`evaluate_checkpoint`); the
    experts record the demos without it. ``camera_swing`` (degrees) / ``camera_lift`` (metres), when not 0: the
    final checkpoint is also evaluated on the same episodes with the fixed cameras moved
    (:class:`act3d.sim.env.EnvConfig`) into ``eval_moved/``; the report shows both, and their ratio."""
    from act3d.sim.motion.planner import PlannerConfig
    from act3d.train.checkpoint import latest_checkpoint
    from act3d.train.config import load_train_config
    from act3d.train.local_processes import train_in_processes
    from act3d.train.resume import keep_decided_steps
    from act3d.workflows.evaluation import evaluate_checkpoint

    for name, value in (("--demos", demos), ("--episodes", episodes), ("--runs", runs), ("--workers", workers),
                        ("--max-keyposes", max_keyposes), ("--procs", procs)):
        _check(name, value)
    _check("--seed", seed, 0)
    check_render_quality(render_quality, "--render-quality")
    PlannerConfig(goal_backoff=goal_backoff)  # refuses a negative goal_backoff before any work
    from act3d.sim.env import EnvConfig

    EnvConfig(camera_swing=camera_swing, camera_lift=camera_lift)  # refuses bad camera moves, naming them
    if not tasks:
        raise ConfigError("--tasks: no task given")
    out = Path(out)
    overrides = list(overrides or [])
    # every argument is checked before any work
    train_config = load_train_config(config, [f"output_dir={out / 'train'}",
                                              f'data.paths=["{out / DEMO_FILE}"]', *overrides])
    if train_config.data.image_size[0] != train_config.data.image_size[1]:
        raise ConfigError(f"--set data.image_size: the simulator renders square images, "
                         f"got {train_config.data.image_size}")
    if ray_address is not None:  # a wrong address fails now, not after hours of training
        from act3d.sim.runner.workers import connect_ray

        connect_ray(ray_address)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"command": command, "tasks": tasks, "demos": demos, "config": config, "overrides": overrides,
                "episodes": episodes, "runs": runs, "workers": workers, "seed": seed, "max_keyposes": max_keyposes,
                "procs": procs, "ray": ray_address, "render_quality": render_quality, "goal_backoff": goal_backoff,
                "camera_swing": camera_swing, "camera_lift": camera_lift,
                "optim.steps": train_config.optim.steps, "image_size": train_config.data.image_size[0]}
    seconds: dict[str, float] = {}
    begin = time.time()

    start = _phase(1, f"demos: {demos} expert episodes per task for {len(tasks)} task(s) -> {out / DEMO_FILE}")
    demo_info = prepare_demos(out, tasks, demos, train_config.data.image_size[0], workers, ray_address, render_quality)
    print(f"      {'reused' if demo_info['reused'] else 'recorded'}: {demo_info['counts']}", flush=True)
    seconds["demos"] = _done(1, start)

    resume = latest_checkpoint(train_config.output_dir) is not None
    if resume:  # a budgeted run (optim.minutes) continues with the step count its budget decided
        train_config = keep_decided_steps(train_config)
    o = train_config.optim
    length = f"{o.steps} steps" if o.minutes is None else f"at most {o.steps} steps within {o.minutes:g} min"
    start = _phase(2, f"training {config} for {length} -> {train_config.output_dir}{' (resuming)' if resume else ''}")
    result = train_in_processes(train_config, procs, resume=resume)
    seconds["train"] = _done(2, start)

    start = _phase(3, f"evaluating {result.checkpoint}: {runs} run(s) x {episodes} episodes x {len(tasks)} task(s)")
    report = evaluate_checkpoint(result.checkpoint, tasks, out / "eval", episodes=episodes, runs=runs, seed=seed,
                                 workers=workers, max_keyposes=max_keyposes, ray_address=ray_address,
                                 goal_backoff=goal_backoff, resume=True, replace_other=True)
    seconds["eval"] = _done(3, start)
    moved = None
    if camera_swing or camera_lift:
        start = _phase(3, f"evaluating {result.checkpoint} again, the same episodes with the fixed cameras swung "
                          f"+/-{camera_swing:g} degrees and raised {camera_lift:g} m")
        moved = evaluate_checkpoint(result.checkpoint, tasks, out / "eval_moved", episodes=episodes, runs=runs,
                                    seed=seed, workers=workers, max_keyposes=max_keyposes, ray_address=ray_address,
                                    goal_backoff=goal_backoff, resume=True, replace_other=True,
                                    camera_swing=camera_swing, camera_lift=camera_lift)["summary"]
        seconds["eval_moved"] = _done(3, start)

    start = _phase(4, f"report -> {out / 'report.md'}")
    seconds["total"] = round(time.time() - begin, 1)
    summary = {"settings": settings, "seconds": seconds, "demos": demo_info, "checkpoint": str(result.checkpoint),
               "train_step": result.step, "stop_on_repeat": report["stop_on_repeat"], "summary": report["summary"],
               "summary_cameras_moved": moved}
    write_text(out / "benchmark.json", json.dumps(summary, indent=2, default=str) + "\n")
    write_text(out / "report.md", markdown_report(summary))
    _done(4, start)
    return summary


def markdown_report(result: dict) -> str:
    """report.md: settings, wall time per phase, the success table, failure categories and their definitions."""
    from act3d.workflows.evaluation import category_definitions, failure_table, markdown_table

    s, t = result["settings"], result["seconds"]
    demos = result["demos"]
    overrides = " with " + " ".join(f"`{o}`" for o in s["overrides"]) if s["overrides"] else ""
    early = "on" if result["stop_on_repeat"] else "off"
    runner = f"Ray tasks (--ray {s['ray']})" if s.get("ray") else f"{s['workers']} worker(s)"
    backoff = s.get("goal_backoff", 0.0)
    backoff = f"goal backoff {1000 * backoff:g} mm" if backoff > 0 else "goal backoff off"
    lines = [
        "# act3d benchmark", "",
        f"Command: `{s['command']}`" if s["command"] else "", "",
        "| setting | value |", "|---|---|",
        f"| tasks | {', '.join(s['tasks'])} |",
        f"| demos per task (expert episodes, training seeds 0-{s['demos'] - 1}) | {s['demos']} "
        f"({'reused' if demos['reused'] else 'recorded'}; kept: "
        f"{', '.join(f'{k} {v}' for k, v in sorted(demos['counts'].items()))}) |",
        f"| training config | {s['config']}{overrides} |",
        f"| training steps | {result['train_step']} (checkpoint `{result['checkpoint']}`) |",
        f"| image size, render quality | {s['image_size']} px, {s.get('render_quality', 'full')} |",
        f"| evaluation | {s['runs']} run(s) x {s['episodes']} episodes per task, seed {s['seed']}, "
        f"at most {s['max_keyposes']} keyposes, early stop on repeated keyposes {early}, {backoff}, "
        f"{runner} |", "",
        "| phase | wall time |", "|---|---|",
        f"| demos | {format_duration(t['demos'])} |", f"| training | {format_duration(t['train'])} |",
        f"| evaluation | {format_duration(t['eval'])} |",
        *([f"| evaluation, cameras moved | {format_duration(t['eval_moved'])} |"] if "eval_moved" in t else []),
        f"| **total** | **{format_duration(t['total'])}** |", "",
        "## Success", "", markdown_table(result["summary"]),
        "## Failure categories (failed episodes, all runs)", "", failure_table(result["summary"]),
        category_definitions(),
    ]
    moved = result.get("summary_cameras_moved")
    if moved is not None:
        ratio = moved["mean_success"] / max(result["summary"]["mean_success"], 1e-9)
        lines += ["", f"## Success with the cameras moved (+/-{s['camera_swing']:g} degrees, raised "
                      f"{s['camera_lift']:g} m; the same episodes)", "", markdown_table(moved),
                  f"Moved / unmoved mean success: {ratio:.0%}.", ""]
    return "\n".join(lines) + "\n"
