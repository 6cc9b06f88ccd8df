"""``act3d quickstart``: the whole pipeline on a small task set, end to end, on a CPU.

1. record expert demonstrations in the simulator (skipped when the demo file already holds them),
2. train the ``cpu-quickstart`` config on them,
3. evaluate the final checkpoint (25 episodes per task by default) and print the success table.
Everything goes under ``--out`` (default ``outputs/quickstart``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

DEFAULT_TASKS = ("reach_target", "push_button", "pick_and_lift")


def _count_demos(path: Path, tasks: list[str]) -> dict[str, int]:
    from act3d.data.store import DemoReader

    counts = dict.fromkeys(tasks, 0)
    if path.exists():
        with DemoReader(path) as reader:
            for view in reader:
                if view.task in counts:
                    counts[view.task] += 1
    return counts


def quickstart(out: str | Path = "outputs/quickstart", tasks: list[str] | None = None, demos: int = 150,
               eval_episodes: int = 25, workers: int = 2, overrides: list[str] | None = None) -> dict:
    """Demos -> training -> evaluation. Returns timings (seconds) and the evaluation summary."""
    from act3d.sim.env import EnvConfig
    from act3d.sim.runner.expert_demos import record_demos
    from act3d.train.checkpoint import latest_checkpoint
    from act3d.train.config import load_train_config
    from act3d.train.loop import train
    from act3d.workflows.evaluation import evaluate_checkpoint, markdown_table

    tasks = list(tasks or DEFAULT_TASKS)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    demo_file = out / "demos.hdf5"
    # the config is checked before any work; the demo file itself is checked when training starts
    config = load_train_config("cpu-quickstart", [f"output_dir={out / 'train'}", f'data.paths=["{demo_file}"]',
                                                  *(overrides or [])])
    timings = {}

    start = time.time()
    have = _count_demos(demo_file, tasks)
    missing = [t for t in tasks if have[t] < demos]
    if missing:
        print(f"[1/3] recording {demos} expert demos for {', '.join(tasks)} -> {demo_file}", flush=True)
        if demo_file.exists():
            demo_file.unlink()  # re-record the whole set so every task has the same seeds
        stats = record_demos(tasks, demos, str(demo_file), seed=0, workers=workers,
                             config=EnvConfig(image_size=config.data.image_size[0]))
        for t, s in stats.items():
            print(f"      {t}: {s['succeeded']}/{s['attempted']} expert episodes succeeded")
    else:
        print(f"[1/3] demos already in {demo_file}: {have}")
    timings["demos_s"] = round(time.time() - start, 1)

    start = time.time()
    resume = latest_checkpoint(config.output_dir) is not None  # a rerun continues (or reuses) its training
    print(f"[2/3] training cpu-quickstart for {config.optim.steps} steps -> {config.output_dir}"
          f"{' (resuming)' if resume else ''}", flush=True)
    result = train(config, resume=resume)
    timings["train_s"] = round(time.time() - start, 1)

    start = time.time()
    print(f"[3/3] evaluating {result.checkpoint} on {eval_episodes} episodes per task", flush=True)
    report = evaluate_checkpoint(result.checkpoint, tasks, out / "eval", episodes=eval_episodes, workers=workers)
    timings["eval_s"] = round(time.time() - start, 1)
    timings["total_s"] = round(sum(timings.values()), 1)
    print(markdown_table(report["summary"]))
    print(f"timings: {json.dumps(timings)}")
    print(f"report: {out / 'eval' / 'report.md'}")
    return {"timings": timings, "summary": report["summary"]}
