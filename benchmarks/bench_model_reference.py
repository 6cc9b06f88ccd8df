"""Time the public Act3D code (3D Diffuser Actor repository) at the paper multi-task size; prints one JSON line.

Run by ``bench_model.py --reference PATH`` with the reference's own interpreter (``--reference-python``),
one process per round. PATH is a checkout of the public repository that the user fetched; nothing of it
lives in this repository: it is imported from PATH on ``sys.path``. Nothing is downloaded: ``clip.load``
is replaced by a CLIP RN50 built with random weights (same architecture as OpenAI's RN50), and the
instruction is a random (53, 512) CLIP-text-shaped tensor, as the public code takes precomputed features.

The setting mirrors ``bench_model.py``'s ``paper`` config: 4 cameras 256x256, C=120, instructions on,
3 sampling levels, 1000 training / 10,000 inference ghost points, fp32, the same random inputs, workspace
box and target distribution. Training step = forward with the ground-truth position as the sampling anchor
(the public default) + the public training loss (per-level soft cross-entropy against
softmax(-distance / 1 cm), 10 x quaternion MSE, gripper BCE) + backward + AdamW step; inference = forward
in eval mode under ``no_grad``. The module is left in train mode for the training step, as the public
trainer does (so its frozen BatchNorm runs in train mode there).

    /tmp/refvenv/bin/python benchmarks/bench_model_reference.py --path /tmp/ref3dda --repeats 3
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import types
from pathlib import Path

from bench_model import median_time  # this script runs from benchmarks/, with the reference venv

WORKSPACE = ((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0))  # = Act3DConfig's default workspace, as in bench_model.py
INSTRUCTION_TOKENS, INSTRUCTION_DIM = 53, 512


def random_clip_load(name: str, device="cpu", jit: bool = False, download_root=None):
    """Stand-in for ``clip.load``: the RN50 CLIP architecture with random weights, fp32, no download."""
    import clip.clip
    import clip.model

    if name != "RN50":
        raise ValueError(f"only RN50 is built offline, not {name!r}")
    model = clip.model.CLIP(embed_dim=1024, image_resolution=224, vision_layers=(3, 4, 6, 3), vision_width=64,
                            vision_patch_size=None, context_length=77, vocab_size=49408,
                            transformer_width=512, transformer_heads=8, transformer_layers=12)
    return model.to(device).float().eval(), clip.clip._transform(224)


def import_reference(path: Path):
    """Import the public Act3D class from PATH without running ``diffuser_actor/__init__.py`` (that one
    also imports the diffusion model, which needs packages Act3D does not)."""
    import clip

    clip.load = random_clip_load
    package_dir = path / "diffuser_actor"
    if not (package_dir / "keypose_optimization" / "act3d.py").is_file():
        raise SystemExit(f"{path}: no diffuser_actor/keypose_optimization/act3d.py (not a 3d_diffuser_actor checkout)")
    sys.path.insert(0, str(path))
    package = types.ModuleType("diffuser_actor")
    package.__path__ = [str(package_dir)]
    sys.modules["diffuser_actor"] = package
    from diffuser_actor.keypose_optimization.act3d import Act3D

    return Act3D


def training_loss(out: dict, gt_action, spread: float = 0.01):
    """The public training objective at its default coefficients (position CE on the last layer of each
    level, rotation 10 x MSE, gripper BCE)."""
    import torch
    import torch.nn.functional as F

    gt_position = gt_action[:, :3]
    levels = out["ghost_pcd_pyramid"]
    total = 0.0
    for points, scores in zip(levels, out["ghost_pcd_masks_pyramid"], strict=True):  # points (B, 3, N)
        distance = (points - gt_position[:, :, None]).square().sum(1).sqrt()
        target = torch.softmax(-distance / spread, dim=-1).detach()
        total = total + F.cross_entropy(scores[-1], target) / len(levels)
    total = total + 10.0 * F.mse_loss(out["rotation"], gt_action[:, 3:7])
    return total + F.binary_cross_entropy(out["gripper"], gt_action[:, 7:8])


def run(path: Path, repeats: int, batch: int) -> dict:
    import numpy as np
    import torch

    Act3D = import_reference(path)
    torch.manual_seed(0)
    np.random.seed(0)
    model = Act3D(backbone="clip", image_size=(256, 256), embedding_dim=120, num_ghost_points=1000,
                  num_ghost_points_val=10000, gripper_loc_bounds=[list(WORKSPACE[0]), list(WORKSPACE[1])],
                  num_sampling_level=3, fine_sampling_ball_diameter=0.16, weight_tying=True, gp_emb_tying=True,
                  rotation_parametrization="quat_from_query", regress_position_offset=False, use_instruction=True)
    S, n = 256, 4
    g = torch.Generator().manual_seed(0)
    pcd = torch.rand(batch, n, 3, S, S, generator=g) - 0.5
    pcd[:, :, 2] += 0.5
    rgb = torch.rand(batch, n, 3, S, S, generator=g)
    # the same draws as bench_model.py (pcd, rgb, target), then the instruction features
    gt_position = torch.rand(batch, 3, generator=g) - 0.5
    # the public sampler rejection-samples a ball around the anchor inside the workspace box: an anchor
    # outside the box would never finish, so keep the target inside (at batch 2 it already is)
    gt_position = gt_position.clamp(torch.tensor(WORKSPACE[0]), torch.tensor(WORKSPACE[1]))
    instruction = torch.randn(batch, INSTRUCTION_TOKENS, INSTRUCTION_DIM, generator=g)
    unit_quat = torch.tensor([[0.0, 0.0, 0.0, 1.0]] * batch)
    curr_gripper = torch.cat([torch.zeros(batch, 3), unit_quat, torch.ones(batch, 1)], dim=1)
    gt_action = torch.cat([gt_position, unit_quat, torch.ones(batch, 1)], dim=1)
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(trainable, lr=1e-4, weight_decay=5e-4)

    def train_step():
        model.train()
        out = model(rgb, pcd, instruction, curr_gripper, gt_action=gt_action)
        loss = training_loss(out, gt_action)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def inference():
        model.eval()
        with torch.no_grad():
            model(rgb, pcd, instruction, curr_gripper)

    commit = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True)
    result = {
        "config": "paper",
        "variant": "public-code",
        "reference_path": str(path),
        "reference_commit": commit.stdout.strip() or None,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "trainable_parameters": sum(p.numel() for p in trainable),
        "train_step_s": round(median_time(train_step, repeats), 3),
        "inference_s": round(median_time(inference, repeats), 3),
    }
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", type=Path, required=True, help="checkout of the public 3d_diffuser_actor repository")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch", type=int, default=2)
    args = parser.parse_args()
    print(json.dumps(run(args.path.resolve(), args.repeats, args.batch)))


if __name__ == "__main__":
    main()
