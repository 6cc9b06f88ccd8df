"""Act3D model speed and memory: training step and inference call, printed as JSON.

Configs: ``paper`` = the paper's multi-task setting (4 cameras 256x256, C=120, CLIP-RN50-shaped backbone
and CLIP text tower with random frozen weights, 1000 training / 10,000 inference ghost points, batch 2);
``cpu`` = the CPU default (EfficientNet-Lite0 + MiniLM, C=60, 4 cameras 128x128, same ghost points).
Variants: ``fp32`` and ``bf16`` (CPU autocast) of our model, and ``fp32-full-fpn``: the same model
computing the whole stride-2 FPN output map before picking the fine tokens, as the public code does.
Each (config, variant) runs in its own process so its peak memory (max RSS) is its own.

    python benchmarks/bench_model.py                    # everything
    python benchmarks/bench_model.py --configs cpu --repeats 2
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

CONFIGS = {
    "paper": dict(backbone="clip_rn50", language="clip", embedding_dim=120, image_size=256, n_cam=4),
    "cpu": dict(backbone="efficientnet_lite0", language="minilm", embedding_dim=60, image_size=128, n_cam=4),
}
VARIANTS = ("fp32", "bf16", "fp32-full-fpn")
REFERENCE_SECONDS = {"paper": {"train_step": 4.2, "inference": 4.7}}  # public code, this machine kind


def run_one(config_name: str, variant: str, repeats: int, batch: int) -> dict:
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
    model = Act3D(cfg)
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
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4, weight_decay=5e-4)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=variant == "bf16")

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

    def timed(fn):
        fn()  # warm-up
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    result = {
        "config": config_name,
        "variant": variant,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "trainable_parameters": model.num_trainable_parameters(),
        "train_step_s": round(timed(train_step), 3),
        "inference_s": round(timed(inference), 3),
    }
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--one", nargs=2, metavar=("CONFIG", "VARIANT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(run_one(args.one[0], args.one[1], args.repeats, args.batch)))
        return
    results = []
    for config_name in args.configs:
        for variant in args.variants:
            cmd = [sys.executable, __file__, "--one", config_name, variant,
                   "--repeats", str(args.repeats), "--batch", str(args.batch)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            results.append(json.loads(out.strip().splitlines()[-1]))
            print(json.dumps(results[-1]), file=sys.stderr, flush=True)
    summary = {"results": results, "ratios": {}}
    for config_name in args.configs:
        rows = {r["variant"]: r for r in results if r["config"] == config_name}
        ratios = {}
        if "fp32" in rows:
            for v, r in rows.items():
                if v != "fp32":
                    ratios[f"{v}_vs_fp32"] = {k: round(r[k] / rows["fp32"][k], 3)
                                              for k in ("train_step_s", "inference_s")}
            if config_name in REFERENCE_SECONDS:
                ref = REFERENCE_SECONDS[config_name]
                for v in ("fp32", "bf16"):
                    if v in rows:
                        ratios[f"speedup_{v}_vs_public_code"] = {
                            "train_step": round(ref["train_step"] / rows[v]["train_step_s"], 2),
                            "inference": round(ref["inference"] / rows[v]["inference_s"], 2),
                        }
        summary["ratios"][config_name] = ratios
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
