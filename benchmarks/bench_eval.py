"""Wall time of ``act3d eval`` on one checkpoint, as JSON, optionally against another checkout of act3d on
the same episodes: the way to show that an evaluation speed-up leaves every outcome as it was.

Each (implementation, round) is one ``act3d eval`` subprocess (this checkout's ``src``, or the reference
checkout's, first on ``PYTHONPATH``), the order alternating by round. Printed: per implementation and round
the evaluation's wall seconds and its per-phase sums over episodes (``policy``, ``execute``, ``observe``:
seconds in the worker processes), successes, and whether every episode record (success, keyposes, failure
reasons and category, stop reason: everything but the times) equals that of this checkout's first run; then the
median ratio reference / this.

    python benchmarks/bench_eval.py CHECKPOINT --tasks peract18 --episodes 2 --workers 2
    python benchmarks/bench_eval.py CHECKPOINT --tasks peract18 --episodes 2 --reference /tmp/act3d-old
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from checkouts import env_with_src, implementations


def run_eval(src: Path, checkpoint: str, tasks: str, episodes: int, seed: int, workers: int, out: Path) -> dict:
    """One ``act3d eval`` with ``src`` first on PYTHONPATH; its results.json."""
    env = env_with_src(src)
    cmd = [sys.executable, "-m", "act3d.cli", "eval", checkpoint, "--tasks", tasks, "--episodes", str(episodes),
           "--runs", "1", "--seed", str(seed), "--workers", str(workers), "--out", str(out)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"act3d eval from {src} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads((out / "results.json").read_text())


def episodes_of(results: dict) -> list[dict]:
    return [e for run in results["results"] for e in run["episodes"]]


def outcome(episode: dict) -> dict:
    """An episode record without its times."""
    return {k: v for k, v in episode.items() if k != "seconds"}


def summary(results: dict, first: list[dict] | None) -> dict:
    eps = episodes_of(results)
    out = {"wall_seconds": results["seconds"], "episodes": len(eps), "successes": sum(e["success"] for e in eps),
           "phase_seconds": {k: round(sum(e["seconds"][k] for e in eps), 1) for k in ("policy", "execute", "observe")}}
    if first is not None:
        out["same_outcomes"] = [outcome(a) for a in eps] == [outcome(b) for b in first]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", help="a checkpoint act3d eval accepts")
    p.add_argument("--tasks", default="act3d8", help="tasks or a suite name (default act3d8)")
    p.add_argument("--episodes", type=int, default=2, help="episodes per task (default 2)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--rounds", type=int, default=1, help="rounds; with --reference the order alternates (default 1)")
    p.add_argument("--reference", default=None, metavar="PATH",
                   help="another act3d checkout (its src/ is used) to time on the same episodes")
    args = p.parse_args()
    if args.episodes < 1 or args.rounds < 1:
        p.error("--episodes and --rounds must be >= 1")
    impls = implementations(p, args.reference)
    rounds, first = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            names = list(impls) if r % 2 == 0 else list(reversed(impls))
            row = {}
            for name in names:
                res = run_eval(impls[name], args.checkpoint, args.tasks, args.episodes, args.seed, args.workers,
                               Path(tmp) / f"{name}{r}")
                if first is None:
                    first = episodes_of(res)
                row[name] = summary(res, first)
                print(f"round {r + 1}, {name}: {row[name]['wall_seconds']:.1f} s", file=sys.stderr, flush=True)
            rounds.append(row)
    out = {"checkpoint": args.checkpoint, "tasks": args.tasks, "episodes_per_task": args.episodes,
           "seed": args.seed, "workers": args.workers, "rounds": rounds}
    if "reference" in impls:
        out["median_ratio_reference_over_this"] = round(statistics.median(
            row["reference"]["wall_seconds"] / row["this"]["wall_seconds"] for row in rounds), 3)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
