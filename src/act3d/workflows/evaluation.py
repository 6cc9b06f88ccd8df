"""``act3d eval``: a trained checkpoint in the simulation benchmark, as a report.

Runs :func:`act3d.sim.runner.evaluate.evaluate` ``runs`` times (run r uses episode seeds
``seed + r * episodes``, so runs see different episodes; the policy's sampling seed is ``seed + r``) and
writes, into the output folder: ``results.json`` (every run, every episode, per-task mean and std of the
success rate, failure categories), ``episodes.jsonl`` (each episode saved as it ends, so ``resume``
continues an interrupted evaluation: :mod:`act3d.workflows.episode_log`), ``report.md`` (the success
table, failure categories per task and their definitions) and ``success.png`` (a bar chart of success
per task).

The policy runs on ``device`` in every worker process: ``cpu``, ``cuda`` (refused before any work when
this machine has no CUDA) or ``auto`` (CUDA where the worker process sees it, else the CPU; the choice
for a Ray cluster whose head node has no GPU). Episodes run in local processes or as Ray tasks
(``ray_address``, :func:`act3d.sim.runner.workers.run_jobs`).

``goal_backoff`` (metres, 0 = off, the default) is the executor option ``PlannerConfig.goal_backoff``: a
predicted keypose where the gripper collides is retried moved back along the gripper's approach axis, up to
that distance. The report states the setting and how many keyposes it moved; the demos are recorded with it
off, and the scripted experts pass with it on (docs/results/ablations.md, "Goal backoff").
"""

from __future__ import annotations

import hashlib
import json
import os
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import act3d
from act3d.atomic import write_text
from act3d.errors import ConfigError
from act3d.model.pretrained import WEIGHTS_NAME
from act3d.policy import Act3DPolicy
from act3d.train.checkpoint import resolve_pretrained_model
from act3d.workflows.episode_log import EpisodeLog

#: the episode log's file name in the output folder
EPISODE_LOG = "episodes.jsonl"

#: the values of ``device`` (``act3d eval --device``)
DEVICES = ("cpu", "cuda", "auto")


def check_device(device: str) -> None:
    """Refuse a ``device`` that is not one of :data:`DEVICES`, or ``cuda`` on a machine without CUDA."""
    if device not in DEVICES:
        raise ConfigError(f"--device: must be one of {', '.join(DEVICES)}, got {device!r}")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ConfigError("--device cuda: CUDA is not available on this machine (torch.cuda.is_available() "
                              "is False); use --device cpu, or --device auto to use CUDA only where a worker has it")


@dataclass
class CheckpointPolicy:
    """Picklable policy factory for evaluation workers: ``factory(env)`` -> an :class:`Act3DPolicy`,
    loaded once per process (shared by every task) on ``device`` (one of :data:`DEVICES`; ``auto`` is
    decided in that process)."""

    checkpoint: str
    num_ghost_points: int | None = None
    seed: int = 0
    device: str = "cpu"
    refine_passes: int | None = None

    def __call__(self, env=None) -> Act3DPolicy:
        key = (self.checkpoint, self.num_ghost_points, self.seed, self.device, self.refine_passes)
        if key not in _LOADED:
            import torch

            device = self.device
            if device == "auto":
                device = "cuda" if torch.cuda.is_available() else "cpu"
            _LOADED.clear()
            _LOADED[key] = Act3DPolicy.from_checkpoint(
                self.checkpoint, num_ghost_points=self.num_ghost_points, seed=self.seed, device=device,
                refine_passes=self.refine_passes,
            )
        return _LOADED[key]


_LOADED: dict = {}


def pretrained_sha256(path: Path) -> str:
    """SHA-256 of a pretrained_model folder's config.json and weights (what a policy is)."""
    h = hashlib.sha256()
    for name in ("config.json", WEIGHTS_NAME):
        with open(path / name, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def summarize_runs(runs: list[dict]) -> dict:
    """Per task: mean and std (over runs) of the success rate; planner and policy failures, failure
    categories, early stops and backed-off keyposes summed over runs; mean seconds per episode; overall mean."""
    tasks = list(runs[0]["tasks"])
    summary = {}
    for t in tasks:
        rates = [r["tasks"][t]["success_rate"] for r in runs]
        categories: dict[str, int] = {}
        for r in runs:
            for c, n in r["tasks"][t].get("failure_categories", {}).items():
                categories[c] = categories.get(c, 0) + n
        summary[t] = {
            "success_mean": statistics.fmean(rates),
            "success_std": statistics.stdev(rates) if len(rates) > 1 else 0.0,
            "episodes_per_run": runs[0]["tasks"][t]["episodes"],
            "planner_failures": sum(r["tasks"][t]["planner_failures"] for r in runs),
            "policy_failures": sum(r["tasks"][t]["policy_failures"] for r in runs),
            "failure_categories": categories,
            "stopped_early": sum(r["tasks"][t].get("stopped_early", 0) for r in runs),
            "backed_off_keyposes": sum(r["tasks"][t].get("backed_off_keyposes", 0) for r in runs),
            "seconds_per_episode": statistics.fmean(r["tasks"][t].get("seconds_per_episode", 0.0) for r in runs),
        }
    means = [r["mean_success_rate"] for r in runs]
    return {"tasks": summary, "mean_success": statistics.fmean(means),
            "mean_success_std": statistics.stdev(means) if len(means) > 1 else 0.0, "runs": len(runs)}


def markdown_table(summary: dict) -> str:
    """The per-task success table (percent, mean +/- std over runs)."""
    lines = ["| task | success % (mean ± std) | episodes x runs | planner failures | policy failures |",
             "|---|---|---|---|---|"]
    for t, s in summary["tasks"].items():
        success = f"{100 * s['success_mean']:.1f} ± {100 * s['success_std']:.1f}"
        lines.append(f"| {t} | {success} | {s['episodes_per_run']} x {summary['runs']} | "
                     f"{s['planner_failures']} | {s['policy_failures']} |")
    lines.append(f"| **mean** | **{100 * summary['mean_success']:.1f} ± {100 * summary['mean_success_std']:.1f}** "
                 "| | | |")
    return "\n".join(lines) + "\n"


def failure_table(summary: dict) -> str:
    """Failed episodes per task and category (summed over runs); a column per category that occurs."""
    from act3d.sim.runner.failures import CATEGORIES

    totals = {c: sum(s["failure_categories"].get(c, 0) for s in summary["tasks"].values()) for c in CATEGORIES}
    used = [c for c in CATEGORIES if totals[c]]
    if not used:
        return "No failed episodes.\n"
    lines = ["| task | failed | " + " | ".join(used) + " |", "|---|---|" + "---|" * len(used)]
    for t, s in summary["tasks"].items():
        counts = s["failure_categories"]
        lines.append(f"| {t} | {sum(counts.values())} | " + " | ".join(str(counts.get(c, 0)) for c in used) + " |")
    lines.append(f"| **all** | **{sum(totals.values())}** | " + " | ".join(f"**{totals[c]}**" for c in used) + " |")
    return "\n".join(lines) + "\n"


def decisive_keypose_table(runs: list[dict]) -> str:
    """Where failures happen: failed episodes of all ``runs`` per task and decisive expert keypose index
    (the ``expert_keypose`` of each failure), with their categories and the median position error (cm) of
    those off by position or object."""
    cells: dict[tuple[str, int], list[dict]] = {}
    for run in runs:
        for e in run["episodes"]:
            if not e["success"] and e.get("failure") is not None:
                cells.setdefault((e["task"], e["failure"]["expert_keypose"]), []).append(e["failure"])
    if not cells:
        return "No failed episodes.\n"
    order = {t: i for i, t in enumerate(runs[0]["tasks"])}
    lines = ["| task | expert keypose | failed | categories | median position error (cm) |", "|---|---|---|---|---|"]
    for (task, k), failures in sorted(cells.items(), key=lambda c: (order.get(c[0][0], len(order)), c[0][1])):
        counts: dict[str, int] = {}
        for f in failures:
            counts[f["category"]] = counts.get(f["category"], 0) + 1
        named = ", ".join(f"{c} {n}" for c, n in sorted(counts.items(), key=lambda c: -c[1]))
        errors = [f["position_error"] for f in failures
                  if f["category"] in ("position", "wrong_object") and f["position_error"] is not None]
        median = f"{100 * statistics.median(errors):.1f}" if errors else "-"
        lines.append(f"| {task} | {k} | {len(failures)} | {named} | {median} |")
    return "\n".join(lines) + "\n"


def category_definitions() -> str:
    """The failure categories' definitions as a Markdown list (rules: :mod:`act3d.sim.runner.failures`)."""
    from act3d.sim.runner.failures import DEFINITIONS

    return ("\nEach failed episode has one category, from its first decisive keypose compared with the scripted "
            "expert's keypose for the same episode (`act3d.sim.runner.failures`):\n\n"
            + "".join(f"- `{c}`: {d}\n" for c, d in DEFINITIONS.items()))


def bar_chart(summary: dict, path: Path) -> None:
    """A PNG bar chart of mean success per task (with std whiskers), drawn with Pillow."""
    from PIL import Image, ImageDraw

    tasks = list(summary["tasks"])
    bar, gap, left, top, height = 36, 18, 60, 30, 240
    width = left + len(tasks) * (bar + gap) + gap
    img = Image.new("RGB", (max(width, 320), top + height + 150), "white")
    d = ImageDraw.Draw(img)
    for pct in range(0, 101, 25):
        y = top + height - height * pct / 100
        d.line([(left - 4, y), (img.width - 10, y)], fill=(220, 220, 220))
        d.text((8, y - 6), f"{pct}%", fill="black")
    for i, t in enumerate(tasks):
        s = summary["tasks"][t]
        x0 = left + gap + i * (bar + gap)
        y = top + height * (1 - s["success_mean"])
        d.rectangle([x0, y, x0 + bar, top + height], fill=(70, 120, 200))
        if s["success_std"] > 0:
            lo = top + height * (1 - min(1.0, s["success_mean"] + s["success_std"]))
            hi = top + height * (1 - max(0.0, s["success_mean"] - s["success_std"]))
            d.line([(x0 + bar / 2, lo), (x0 + bar / 2, hi)], fill="black", width=2)
        d.text((x0, y - 14), f"{100 * s['success_mean']:.0f}", fill="black")
        label = Image.new("RGB", (140, 14), "white")
        ImageDraw.Draw(label).text((0, 0), t, fill="black")
        img.paste(label.rotate(90, expand=True), (int(x0 + bar / 2 - 7), top + height + 6))
    d.text((left, 8), f"success per task (mean over {summary['runs']} run(s))", fill="black")
    img.save(path)


def _camera_text(noise: float, swing: float, lift: float) -> str:
    """How the fixed cameras stood, in words, for the report."""
    moves = ([f"swung +/-{swing:g} degrees about the workspace centre"] if swing else []) + (
        [f"raised {lift:g} m"] if lift else []) + ([f"displaced with std {noise:g} m"] if noise else [])
    return ", ".join(moves) if moves else "the default viewpoints"


def evaluate_checkpoint(
    checkpoint: str | os.PathLike, tasks: list[str], out_dir: str | os.PathLike, episodes: int = 25, runs: int = 1,
    seed: int = 0, workers: int = 1, num_ghost_points: int | None = None, camera_noise: float = 0.0,
    videos: bool = False, image_size: int | None = None, max_keyposes: int = 25, stop_on_repeat: bool = True,
    device: str = "cpu", ray_address: str | None = None, goal_backoff: float = 0.0, resume: bool = False,
    replace_other: bool = False, refine_passes: int | None = None, camera_swing: float = 0.0, camera_lift: float = 0.0,
) -> dict:
    """Evaluate a checkpoint; write results.json, report.md, success.png into ``out_dir``; return the results.
    Prints each run's time and the estimated time left (from the seconds per episode so far). ``device``,
    ``ray_address`` and ``goal_backoff`` (metres): see the module docstring. ``camera_swing`` (degrees) and
    ``camera_lift`` (metres): the same episodes seen from moved fixed cameras (:class:`act3d.sim.env.EnvConfig`).
    ``refine_passes``: the model's inference refinement passes (None: the checkpoint config's ``refine_passes``).
    Every finished episode is saved to ``out_dir/episodes.jsonl`` as it ends (:mod:`act3d.workflows.episode_log`);
    ``resume=True`` reuses the episodes saved there by an interrupted evaluation of the same checkpoint and settings
    instead of starting a new log; a log of another checkpoint or settings is refused, naming the fields, or with
    ``replace_other=True`` replaced by a new one.
    """
    from act3d.model import Act3DConfig
    from act3d.sim.env import EnvConfig
    from act3d.sim.motion.planner import PlannerConfig
    from act3d.sim.runner.evaluate import evaluate
    from act3d.sim.world.render_quality import checkpoint_render_quality
    from act3d.viz.project import keypose_video_frame

    if runs < 1:
        raise ConfigError(f"runs must be >= 1, got {runs}")
    planner = PlannerConfig(goal_backoff=goal_backoff)  # refuses a negative goal_backoff, naming it
    check_device(device)
    path = resolve_pretrained_model(checkpoint)
    model_config = Act3DConfig.load(path / "config.json")
    size = image_size or int(model_config.extra.get("image_size", [128])[0])
    quality = checkpoint_render_quality(model_config.extra)
    config = EnvConfig(image_size=size, camera_noise=camera_noise, camera_swing=camera_swing, camera_lift=camera_lift,
                       render_quality=quality, planner=planner)
    ghost_points = model_config.checked_num_ghost_points(num_ghost_points, name="--ghost-points")
    passes = model_config.checked_refine_passes(refine_passes)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    identity = {"model_sha256": pretrained_sha256(path), "seed": seed, "num_ghost_points": ghost_points,
                "refine_passes": passes, "camera_noise": camera_noise, "image_size": size, "render_quality": quality,
                **({"camera_swing": camera_swing, "camera_lift": camera_lift} if camera_swing or camera_lift else {}),
                "max_keyposes": max_keyposes, "stop_on_repeat": stop_on_repeat, "goal_backoff": goal_backoff,
                "device": device, "act3d_version": act3d.__version__}
    results, start, ran = [], time.time(), 0
    with EpisodeLog(out / EPISODE_LOG, identity, resume, replace_other) as log:
        for r in range(runs):
            factory = CheckpointPolicy(str(path), num_ghost_points, seed=seed + r, device=device, refine_passes=passes)
            saved = log.completed(r)
            print(f"evaluation run {r + 1}/{runs}: {len(tasks)} task(s) x {episodes} episodes"
                  + (f" ({len(saved)} saved episode(s) of this run in {log.path})" if saved else ""), flush=True)
            results.append(evaluate(
                factory, tasks, episodes=episodes, seed=seed + r * episodes, workers=workers, config=config,
                max_keyposes=max_keyposes, video_dir=str(out / "videos" / f"run{r}") if videos else None,
                stop_on_repeat=stop_on_repeat, annotate=keypose_video_frame, ray_address=ray_address,
                completed=saved, on_record=lambda record, r=r: log.append(r, record),
            ))
            ran += episodes * len(tasks) - results[-1]["reused_episodes"]
            elapsed = time.time() - start
            per_episode = elapsed / max(ran, 1)
            left = sum(episodes * len(tasks) - len(log.completed(q)) for q in range(r + 1, runs))
            print(f"evaluation run {r + 1}/{runs} done: mean success {100 * results[-1]['mean_success_rate']:.1f}%, "
                  f"{elapsed:.0f} s so far ({per_episode:.1f} s per episode run); about "
                  f"{per_episode * max(left, 0):.0f} s left", flush=True)
    summary = summarize_runs(results)
    report = {"checkpoint": str(path), "episodes": episodes, "runs": runs, "seed": seed, "workers": workers,
              "ray": ray_address, "device": device,
              "num_ghost_points": ghost_points, "refine_passes": passes, "episode_log": str(log.path),
              "reused_episodes": sum(res["reused_episodes"] for res in results),
              "camera_noise": camera_noise, "camera_swing": camera_swing, "camera_lift": camera_lift,
              "image_size": size, "render_quality": quality, "max_keyposes": max_keyposes, "goal_backoff": goal_backoff,
              "stop_on_repeat": stop_on_repeat, "seconds": round(time.time() - start, 1),
              "summary": summary, "results": results}
    write_text(out / "results.json", json.dumps(report, indent=2, default=str))
    early = "on" if stop_on_repeat else "off"
    backed_off = sum(s["backed_off_keyposes"] for s in summary["tasks"].values())
    backoff = (f"{1000 * goal_backoff:g} mm ({backed_off} keyposes moved back)" if goal_backoff > 0 else "off")
    write_text(out / "report.md", f"# Evaluation of `{path}`\n\n" + markdown_table(summary)
               + f"\nRender quality: {quality}. Cameras: {_camera_text(camera_noise, camera_swing, camera_lift)}. "
               f"Early stop on repeated keyposes: {early}. Goal backoff: {backoff}. "
               f"Refinement passes: {passes}; wall time {report['seconds']:.0f} s"
               + (f" ({report['reused_episodes']} episodes reused from `{EPISODE_LOG}`)"
                  if report["reused_episodes"] else "")
               + ".\n\n"
               + "## Failure categories (failed episodes, all runs)\n\n" + failure_table(summary)
               + category_definitions()
               + "\n## Where failures happen (the decisive expert keypose, 0-based, of each failed episode)\n\n"
               + decisive_keypose_table(results))
    bar_chart(summary, out / "success.png")
    return report
