"""Training-loop throughput on recorded demos: samples/s per variant and a per-phase breakdown, as JSON.

    git worktree add /tmp/act3d-before <older commit>          # optional: the code to compare against
    python benchmarks/bench_train.py --data demos.hdf5 --before /tmp/act3d-before [--rounds 2] [--steps 60]

Samples/s are measured on the real command, ``act3d train --config cpu-quickstart`` (batch 8) with each
variant's overrides, for ``--steps`` steps in a fresh process: the rate ``act3d train`` logs every 10
steps, the first 10 (warm-up) left out, median over the rest. ``before`` runs the same command from the
``--before`` checkout (its ``src/``), so the old and the new loop are timed in the same run; variants
alternate round by round so machine drift hits them alike. Validation is off and the feature cache is
built once, before any timing, in ``--cache-dir`` (both checkouts share its format).

``--set KEY=VALUE ...`` adds config overrides to every run (after each variant's), the profile included.

``--profile-steps N`` adds a phase breakdown of the current code (``build_training`` + ``train_step``
under ``torch.profiler``, in seconds per step): data (waiting for the loader), to_model, forward, loss,
backward, optimizer, and inside forward: fpn, lifting, language, stage0..2. Profiled times include the
profiler's own overhead; the samples/s above do not.

``--compile-steps N`` adds seconds per step of the current code with every attention layer eager and
under ``torch.compile(dynamic=True)``, on the same N batches from the same weights (``--variants ''``
skips the timed variants).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile

# name -> (checkout: "before" | "current", --set overrides over cpu-quickstart, processes)
VARIANTS: dict[str, tuple[str, list[str], int]] = {
    "before": ("before", [], 1),
    "current_from_disk": ("current", ["data.in_memory=false"], 1),
    "current": ("current", [], 1),
    "current_2procs": ("current", ["optim.batch_size=4"], 2),  # 2 x 4 = the same global batch of 8
    "current_batch16": ("current", ["optim.batch_size=16"], 1),
    "current_bf16": ("current", ["optim.bf16=on"], 1),
    "current_2procs_bf16": ("current", ["optim.batch_size=4", "optim.bf16=on"], 2),
    # training anchors (cpu-benchmark's recipe): one shared anchor and fine context, or one per fine stage
    "current_2procs_anchor_shared": ("current", ["optim.batch_size=4", "model.anchor_noise=0.01"], 2),
    "current_2procs_anchor_per_stage": ("current", ["optim.batch_size=4", "model.anchor_noise=0.06,0.015"], 2),
}
PHASES = ("data", "to_model", "forward", "loss", "backward", "optimizer",
          "fpn", "lifting", "language", "stage0", "stage1", "stage2")
RATE = re.compile(r"^step (\d+)/\d+: loss [-\d.e+naif]+, ([\d.]+) samples/s")


def _train_args(args, overrides: list[str], steps: int, out: str) -> list[str]:
    sets = [f"data.paths={args.data}", f"data.cache_dir={args.cache_dir}", f"optim.steps={steps}",
            "data.val_fraction=0", "log.every=10", f"log.val_every={steps}", f"checkpoint.every={steps}", *overrides,
            *args.set]
    return ["-m", "act3d.cli", "train", "--config", "cpu-quickstart", "--out", out, "--set", *sets]


def time_variant(name: str, args, steps: int) -> dict:
    """Run ``act3d train`` for ``steps`` steps as the variant says; samples/s from its log lines."""
    checkout, overrides, procs = VARIANTS[name]
    env = dict(os.environ)
    if checkout == "before":
        if not args.before:
            raise SystemExit(f"variant {name}: needs --before PATH (a checkout of the code to compare against)")
        env["PYTHONPATH"] = os.path.join(os.path.abspath(args.before), "src")
    with tempfile.TemporaryDirectory(prefix="bench_train_") as out:
        cmd = [sys.executable, *_train_args(args, overrides, steps, os.path.join(out, "run"))]
        if procs > 1:
            cmd += ["--procs", str(procs)]
        run = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=args.cwd)
    if run.returncode != 0:
        raise RuntimeError(f"variant {name} failed:\n{run.stderr[-3000:]}")
    rates = [(int(m[1]), float(m[2])) for m in map(RATE.match, run.stdout.splitlines()) if m]
    timed = [r for s, r in rates if s > 10]
    if not timed:
        raise RuntimeError(f"variant {name}: no samples/s line after step 10 in\n{run.stdout[-2000:]}")
    return {"samples_per_s": statistics.median(timed), "rates": timed}


def _training(args, steps: int):
    """(config, training, dist context) of ``cpu-quickstart`` on ``--data``, built in this process."""
    from act3d.train.config import load_train_config
    from act3d.train.distributed import setup_distributed
    from act3d.train.loop import build_training
    from act3d.train.training_data import prepare_data

    config = load_train_config("cpu-quickstart", [
        f"data.paths={args.data}", f"data.cache_dir={args.cache_dir}", f"optim.steps={steps}", *args.set])
    config.output_dir = tempfile.mkdtemp(prefix="bench_train_inproc_")
    data = prepare_data(config)
    d = setup_distributed(config)
    return config, build_training(config, data, None, d), d


def profile_phases(args) -> dict:
    """Seconds per step of each labelled phase of the current code (in this process)."""
    import torch
    from torch.profiler import ProfilerActivity, profile, record_function

    from act3d.train.loop import train_step

    warmup, n = 5, args.profile_steps
    config, t, d = _training(args, warmup + n)
    t.model.train()
    generator, batches = torch.Generator(), iter(t.loader)

    def steps(first: int, count: int) -> None:
        for step in range(first, first + count):
            with record_function("data"):
                batch = next(batches)
            train_step(t.model, t.ddp, t.optimizer, batch, step, config, generator, d, t.bf16)

    steps(0, warmup)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        steps(warmup, n)
    by_name = {e.key: e.cpu_time_total for e in prof.key_averages()}
    phases = {p: round(by_name.get(p, 0.0) / 1e6 / n, 4) for p in PHASES}
    top = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:15]
    return {"steps": n, "threads": torch.get_num_threads(), "phases_s_per_step": phases,
            "top_ops_self_s_per_step": {e.key: round(e.self_cpu_time_total / 1e6 / n, 4) for e in top}}


def compare_compile(args) -> dict:
    """Seconds per training step, eager against ``torch.compile(dynamic=True)`` on every attention layer,
    on the same ``--compile-steps`` batches from the same weights, in this process: eager, compiled (its
    first pass compiles and is not timed), then both again; the median step of each timed pass."""
    import copy
    import time

    import torch

    from act3d.model.attention import RelativeCrossAttentionLayer
    from act3d.train.loop import train_step

    n = args.compile_steps
    config, t, d = _training(args, n)
    batches = list(t.loader)  # steps 0 .. n - 1
    weights, optimizer = copy.deepcopy(t.model.state_dict()), copy.deepcopy(t.optimizer.state_dict())
    layers = [m for m in t.model.modules() if isinstance(m, RelativeCrossAttentionLayer)]
    eager = [m.forward for m in layers]
    compiled = [torch.compile(f, dynamic=True) for f in eager]

    def one_pass(forwards) -> tuple[float, list[float]]:
        for m, f in zip(layers, forwards, strict=True):
            m.forward = f
        t.model.load_state_dict(weights)
        t.optimizer.load_state_dict(optimizer)
        t.model.train()
        generator, times, losses = torch.Generator(), [], []
        for step, batch in enumerate(batches):
            start = time.perf_counter()
            terms, _, _ = train_step(t.model, t.ddp, t.optimizer, batch, step, config, generator, d, t.bf16)
            times.append(time.perf_counter() - start)
            losses.append(round(float(terms["total"]), 4))
        return statistics.median(times), losses

    start = time.perf_counter()
    one_pass(compiled)  # compiles
    compile_s = time.perf_counter() - start
    passes = {"eager": [], "compiled": []}
    losses = {}
    for _ in range(2):
        for name, forwards in (("eager", eager), ("compiled", compiled)):
            median, losses[name] = one_pass(forwards)
            passes[name].append(round(median, 4))
    return {"steps": n, "first_compiled_pass_s": round(compile_s, 1), "median_step_s": passes,
            "ratio_compiled_to_eager": round(statistics.median(passes["compiled"]) /
                                             statistics.median(passes["eager"]), 3),
            "losses_equal_to_4_digits": losses["eager"] == losses["compiled"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="demo file(s), comma-separated")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--before", help="checkout of the code to compare against (for the 'before' variant)")
    p.add_argument("--steps", type=int, default=60, help="training steps per timed run (the first 10 are warm-up)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--profile-steps", type=int, default=0, help="add a profiled phase breakdown over N steps")
    p.add_argument("--compile-steps", type=int, default=0,
                   help="add eager vs torch.compile'd attention layers over N steps (in this process)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides for every run, after each variant's (e.g. model.anchor_noise=0.06,0.015)")
    p.add_argument("--cache-dir", default=os.path.join(tempfile.gettempdir(), "act3d_bench_train_cache"))
    args = p.parse_args()
    args.cwd = os.getcwd()
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        p.error(f"--variants: unknown {unknown} (known: {', '.join(VARIANTS)})")
    if args.steps < 20:
        p.error("--steps: at least 20 (10 warm-up steps, then at least one logged rate)")
    # build the feature cache once (a 2-step run), so no timed run pays for it
    subprocess.run([sys.executable, *_train_args(args, [], 2, tempfile.mkdtemp(prefix="bench_train_cache_"))],
                   check=True, capture_output=True, cwd=args.cwd)
    runs: dict[str, list[dict]] = {v: [] for v in names}
    for r in range(args.rounds):
        for v in names:
            runs[v].append(time_variant(v, args, args.steps))
            print(f"round {r + 1} {v}: {runs[v][-1]['samples_per_s']:.1f} samples/s", file=sys.stderr, flush=True)
    report: dict = {"data": args.data, "config": "cpu-quickstart", "batch_size": 8, "set": args.set,
                    "steps": args.steps,
                    "rounds": args.rounds, "cpu_count": os.cpu_count(), "variants": {}}
    for v in names:
        checkout, overrides, procs = VARIANTS[v]
        rates = [r["samples_per_s"] for r in runs[v]]
        report["variants"][v] = {"checkout": checkout, "overrides": overrides, "processes": procs,
                                 "samples_per_s": round(statistics.median(rates), 2),
                                 "samples_per_s_rounds": [round(x, 2) for x in rates]}
    for v in names:  # ratios to the first variant
        report["variants"][v][f"ratio_to_{names[0]}"] = round(
            report["variants"][v]["samples_per_s"] / report["variants"][names[0]]["samples_per_s"], 2)
    if args.profile_steps:
        report["profile_current"] = profile_phases(args)
    if args.compile_steps:
        report["compile"] = compare_compile(args)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
