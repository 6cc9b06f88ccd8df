"""Act3D model speed and memory: training step and inference call, printed as JSON.

Configs: ``paper`` = the paper's multi-task setting (4 cameras 256x256, C=120, CLIP-RN50-shaped backbone
and CLIP text tower with random frozen weights, 1000 training / 10,000 inference ghost points, batch 2);
``cpu`` = the CPU default (EfficientNet-Lite0 + MiniLM, C=60, 4 cameras 128x128, same ghost points).
Variants: ``fp32`` and ``bf16`` (CPU autocast) of our model, and ``fp32-full-fpn``: the same model
computing the whole stride-2 FPN output map before picking the fine tokens, as the public code does.
Each (config, variant) runs in its own process so its peak memory (max RSS) is its own. ``--device cuda``
runs on the GPU (``bf16`` = CUDA autocast; times synchronised; peak GPU memory reported).

``--reference PATH`` also times the public Act3D code (a checkout of the 3D Diffuser Actor repository
that you fetched; it is never part of this repository) at the ``paper`` size in the same run, fp32, through
``bench_model_reference.py`` under the reference's own interpreter (``--reference-python``). Our variants
and the reference alternate over ``--rounds`` rounds (each (implementation, round) in its own process,
the order reversed every other round); the JSON then has the per-round times, the paired per-round
speedups (public seconds / our seconds) and their median. Times of the public code move by +-25% between
days on the same machine kind, so only ratios from one run are comparable.

    python benchmarks/bench_model.py                    # everything
    python benchmarks/bench_model.py --configs cpu --repeats 2
    python benchmarks/bench_model.py --configs paper --variants fp32 --reference /tmp/ref3dda --rounds 5
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

CONFIGS = {
    "paper": dict(backbone="clip_rn50", language="clip", embedding_dim=120, image_size=256, n_cam=4),
    "cpu": dict(backbone="efficientnet_lite0", language="minilm", embedding_dim=60, image_size=128, n_cam=4),
}
VARIANTS = ("fp32", "bf16", "fp32-full-fpn")


def median_time(fn, repeats: int, sync=lambda: None) -> float:
    """Seconds: median of ``repeats`` calls of ``fn`` after one warm-up call (``sync`` waits for the device)."""
    fn()
    sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run_one(config_name: str, variant: str, repeats: int, batch: int, device: str = "cpu") -> dict:
    import torch

    from act3d.model import Act3D, Act3DConfig, Act3DInputs, Targets, act3d_loss
    from act3d.model import fpn as fpn_module

    spec = CONFIGS[config_name]
    torch.manual_seed(0)
    cfg = Act3DConfig(backbone=spec["backbone"], language=spec["language"], backbone_pretrained=False,
                      embedding_dim=spec["embedding_dim"], num_ghost_points_train=1000, num_ghost_points_eval=10000)
    if variant == "fp32-full-fpn":
        def gather_from_full_map(self, image_index, flat_index):
            full = self.full()  # (N, C, Hf, Wf): every fine token, then pick
            return full.flatten(2).permute(0, 2, 1)[image_index, flat_index]

        fpn_module.FineFeatures.gather = gather_from_full_map
    model = Act3D(cfg).to(device)
    S, n = spec["image_size"], spec["n_cam"]
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(batch, n, 3, S, S, generator=g) - 0.5
    xyz[:, :, 2] += 0.5
    tokens, mask = model.encode_instructions(["put the red block in the blue bowl"] * batch)
    inputs = Act3DInputs(
        rgb=torch.rand(batch, n, 3, S, S, generator=g), xyz=xyz, valid=torch.ones(batch, n, S, S, dtype=torch.bool),
        ee_position=torch.zeros(batch, 3), ee_quat=torch.tensor([[0.0, 0.0, 0.0, 1.0]] * batch),
        gripper_open=torch.ones(batch), instruction_tokens=tokens, instruction_mask=mask,
    )
    targets = Targets(torch.rand(batch, 3, generator=g) - 0.5, torch.tensor([[0.0, 0.0, 0.0, 1.0]] * batch),
                      torch.ones(batch), torch.zeros(batch))
    inputs, targets = inputs.to(device), Targets(**{k: v.to(device) for k, v in vars(targets).items()})
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4, weight_decay=5e-4)
    autocast = torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=variant == "bf16")
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else lambda: None

    def train_step():
        model.train()
        with autocast:
            out = model(inputs, target_position=targets.position)
            loss = act3d_loss(out, targets, cfg)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def inference():
        model.eval()
        with torch.no_grad(), autocast:
            model(inputs)

    result = {
        "config": config_name,
        "variant": variant,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "trainable_parameters": model.num_trainable_parameters(),
        "device": device,
        "train_step_s": round(median_time(train_step, repeats, sync), 3),
        "inference_s": round(median_time(inference, repeats, sync), 3),
    }
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    if torch.device(device).type == "cuda":
        result["peak_gpu_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return result


REFERENCE_WORKER = Path(__file__).with_name("bench_model_reference.py")
KEYS = ("train_step_s", "inference_s")


def run_worker(cmd: list[str]) -> dict:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def median_ratio(numerators: list[float], denominators: list[float]) -> dict:
    ratios = [round(a / b, 3) for a, b in zip(numerators, denominators, strict=True)]
    return {"per_round": ratios, "median": round(statistics.median(ratios), 3),
            "min": min(ratios), "max": max(ratios)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per process (median); one warm-up before")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--device", default="cpu", help="cpu or cuda (bf16 = autocast on that device)")
    parser.add_argument("--rounds", type=int, default=None,
                        help="rounds of every (config, variant) [+ reference]; default 5 with --reference, else 1")
    parser.add_argument("--reference", type=Path, metavar="PATH",
                        help="checkout of the public 3d_diffuser_actor repository: time its Act3D in the same run")
    parser.add_argument("--reference-python", default="/tmp/refvenv/bin/python",
                        help="interpreter with torch, torchvision, clip-anytorch, einops for the reference")
    parser.add_argument("--one", nargs=2, metavar=("CONFIG", "VARIANT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(run_one(args.one[0], args.one[1], args.repeats, args.batch, args.device)))
        return
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    rounds = args.rounds if args.rounds is not None else (5 if args.reference else 1)
    if rounds < 1:
        parser.error("--rounds must be at least 1")
    if args.reference is not None:
        if "paper" not in args.configs:
            parser.error("--reference is timed at the paper size: include 'paper' in --configs")
        if not (args.reference / "diffuser_actor" / "keypose_optimization" / "act3d.py").is_file():
            parser.error(f"--reference {args.reference}: no diffuser_actor/keypose_optimization/act3d.py there")
        if not Path(args.reference_python).exists():
            parser.error(f"--reference-python {args.reference_python} does not exist")
    common = ["--repeats", str(args.repeats), "--batch", str(args.batch)]
    jobs = [[sys.executable, __file__, "--one", c, v, *common, "--device", args.device]
            for c in args.configs for v in args.variants]
    if args.reference is not None:
        jobs.append([args.reference_python, str(REFERENCE_WORKER), "--path", str(args.reference.resolve()), *common])
    results = []
    for round_index in range(rounds):
        for cmd in jobs if round_index % 2 == 0 else reversed(jobs):  # neither side always goes first
            row = run_worker(cmd)
            row["round"] = round_index
            results.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)

    def series(config_name: str, variant: str, key: str) -> list[float]:
        rows = sorted((r for r in results if r["config"] == config_name and r["variant"] == variant),
                      key=lambda r: r["round"])
        return [r[key] for r in rows]

    summary = {"rounds": rounds, "repeats": args.repeats, "batch": args.batch, "device": args.device,
               "results": results,
               "medians": {}, "ratios": {}}
    for config_name in args.configs:
        summary["medians"][config_name] = {
            v: {k: round(statistics.median(series(config_name, v, k)), 3) for k in KEYS} for v in args.variants
        }
        ratios = {}  # other variant / fp32 in the same round, median over rounds
        if "fp32" in args.variants:
            for v in args.variants:
                if v != "fp32":
                    ratios[f"{v}_vs_fp32"] = {
                        k: median_ratio(series(config_name, v, k), series(config_name, "fp32", k))["median"]
                        for k in KEYS
                    }
        summary["ratios"][config_name] = ratios
    if args.reference is not None:
        public = {k: series("paper", "public-code", k) for k in KEYS}
        first = next(r for r in results if r["variant"] == "public-code")
        comparison = {
            "reference_path": first["reference_path"], "reference_commit": first["reference_commit"],
            "reference_python": args.reference_python,
            "ratio": "public-code seconds / our seconds, paired by round (higher = ours faster)",
            "public_code_s": {**public, "trainable_parameters": first["trainable_parameters"]},
        }
        for v in args.variants:
            ours = {k: series("paper", v, k) for k in KEYS}
            comparison[v] = {
                "ours_s": ours,
                "speedup_train_step": median_ratio(public["train_step_s"], ours["train_step_s"]),
                "speedup_inference": median_ratio(public["inference_s"], ours["inference_s"]),
            }
        summary["vs_public_code"] = comparison
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
