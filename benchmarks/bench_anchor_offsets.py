"""How far a trained checkpoint's fine stages can move from a wrong anchor, printed as JSON.

At inference, stage 1 is anchored at stage 0's selection, which is a few centimetres off the truth (1,000
coarse ghost points in a benchmark workspace of about 0.23 m^3 lie about 3.4 cm apart). A model trained
only with anchors at (or within 1 cm of) the truth may learn to stay near its anchor. This script replaces
stage 0's ghost points by one point at ``truth + offset`` (a fixed distance in a random direction, per
keypose) and reports the stage-1 and final position errors per offset, with and without the model's
refinement passes, on the keyposes of the given demos. It also reports stage 0's own selection error with
its normal ghost points (the anchor error inference really meets).

    python benchmarks/bench_anchor_offsets.py pretrained/cpu-benchmark demos.hdf5 --offsets 0 0.02 0.04 0.06
"""

from __future__ import annotations

import argparse
import json
from unittest import mock

import torch

import act3d.model.act3d as act3d_model
from act3d.data.dataset import KeyposeDataset
from act3d.policy import Act3DPolicy
from act3d.train.checkpoint import resolve_pretrained_model
from act3d.train.sampling import in_order_batches, make_loader
from act3d.train.training_data import batch_to_model


def _summary(errors: list[float]) -> dict:
    e = torch.tensor(errors)
    return {"mean_cm": round(100 * e.mean().item(), 2), "within_2cm": round((e < 0.02).float().mean().item(), 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", help="checkpoint folder, training run or pretrained name")
    parser.add_argument("demos", nargs="+", help="demo files (HDF5) holding the checkpoint's cameras")
    parser.add_argument("--offsets", type=float, nargs="+", default=[0.0, 0.01, 0.02, 0.03, 0.04, 0.06],
                        help="anchor offsets from the truth, metres")
    parser.add_argument("--batch-size", type=int, default=8)
    args = parser.parse_args()

    policy = Act3DPolicy.from_checkpoint(resolve_pretrained_model(args.checkpoint))
    model = policy.model.eval()
    dataset = KeyposeDataset(args.demos, policy.cameras)
    indices = list(range(len(dataset)))
    chunks = in_order_batches(indices, args.batch_size)
    batches = [batch_to_model(model, b, torch.device("cpu")) for b in make_loader(dataset, None, chunks, 0)]

    report = {"checkpoint": args.checkpoint, "keyposes": len(dataset), "offsets": {}}
    with torch.no_grad():
        stage0 = []
        for inputs, targets, features in batches:
            out = model(inputs, generator=torch.Generator().manual_seed(0), backbone_features=features)
            stage0 += (out.stages[0].selected - targets.position).norm(dim=-1).tolist()
        s0 = torch.tensor(stage0)
        report["stage0_selection"] = {**_summary(stage0), **{
            f"over_{cm}cm": round((s0 > cm / 100).float().mean().item(), 3) for cm in (3, 4, 6, 8)}}
        for offset in args.offsets:
            directions = torch.Generator().manual_seed(1)
            stage1, final, final_refined = [], [], []
            for inputs, targets, features in batches:
                d = torch.randn(targets.position.shape, generator=directions)
                anchor = targets.position.float() + offset * d / d.norm(dim=-1, keepdim=True)

                def one_point(batch, count, lower, upper, generator=None, anchor=anchor):
                    return anchor[:, None].expand(batch, count, 3).contiguous()

                with mock.patch.object(act3d_model, "sample_in_box", one_point):
                    refined = model(inputs, generator=torch.Generator().manual_seed(0), backbone_features=features)
                    plain = model(inputs, generator=torch.Generator().manual_seed(0), backbone_features=features,
                                  refine_passes=0)
                stage1 += (plain.stages[1].selected - targets.position).norm(dim=-1).tolist()
                final += (plain.position - targets.position).norm(dim=-1).tolist()
                final_refined += (refined.position - targets.position).norm(dim=-1).tolist()
            report["offsets"][str(offset)] = {"stage1": _summary(stage1), "final": _summary(final),
                                              "final_refined": _summary(final_refined)}
            print(json.dumps({"offset_m": offset, **report["offsets"][str(offset)]}), flush=True)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
