"""How large a checkpoint's token colour embedding is next to the FPN features it is added to, printed as JSON.

With ``token_colour`` each coarse token's features (the FPN's stride-8 map, width C) get a learned embedding
of the token's pixel colours added (after ``token_norm`` where the model has it) before the language layers.
This script runs the model on the keyposes of the given demos and reports, per coarse token, the mean L2 norm
of both parts and of their variation over the tokens of one image (each minus its mean over the image's
tokens: the part that can tell one token from another), and the colour / FPN ratios.

    python benchmarks/bench_colour_share.py pretrained/cpu-benchmark OTHER_CHECKPOINT --demos demos.hdf5
"""

from __future__ import annotations

import argparse
import json

import torch

from act3d.data.dataset import KeyposeDataset
from act3d.policy import Act3DPolicy
from act3d.train.checkpoint import resolve_pretrained_model
from act3d.train.sampling import in_order_batches, make_loader
from act3d.train.training_data import batch_to_model


def _norms(tokens: torch.Tensor) -> tuple[float, float]:
    """tokens (images, tokens, C) -> (mean norm, mean norm of each token minus its image's token mean)."""
    spread = tokens - tokens.mean(dim=1, keepdim=True)
    return tokens.norm(dim=-1).mean().item(), spread.norm(dim=-1).mean().item()


def colour_share(checkpoint: str, demos: list[str], samples: int, batch_size: int) -> dict:
    """The colour embedding's and the FPN coarse features' sizes over ``samples`` keyposes spread over ``demos``."""
    if samples < 1:
        raise SystemExit(f"--samples={samples}: must be positive")
    policy = Act3DPolicy.from_checkpoint(resolve_pretrained_model(checkpoint))
    model = policy.model.eval()
    if model.colour_embed is None:
        raise SystemExit(f"{checkpoint}: the model has no token colour embedding (token_colour=false)")
    dataset = KeyposeDataset(demos, policy.cameras)
    indices = list(range(0, len(dataset), max(1, len(dataset) // samples)))[:samples]
    chunks = in_order_batches(indices, batch_size)
    seen: dict[str, torch.Tensor] = {}

    def keep(name):
        def hook(module, args, output):
            seen.setdefault(name, output[0] if isinstance(output, tuple) else output)
        return hook

    model.colour_embed.register_forward_hook(keep("colour"))  # its first call per forward: the coarse tokens
    # the features the colour is added to: the FPN's coarse tokens (after token_norm where the model has it)
    model.token_norm.register_forward_hook(keep("fpn"))  # first call per forward: coarse tokens (B, N, C)
    sums = torch.zeros(4)
    with torch.no_grad():
        for batch in make_loader(dataset, None, chunks, 0):
            inputs, _, features = batch_to_model(model, batch, torch.device("cpu"))
            seen.clear()
            model(inputs, generator=torch.Generator().manual_seed(0), backbone_features=features)
            images = inputs.rgb.shape[0] * inputs.rgb.shape[1]
            colour = seen["colour"].reshape(images, -1, seen["colour"].shape[-1])
            fpn = seen["fpn"].reshape(images, -1, seen["fpn"].shape[-1])
            sums += torch.tensor([*_norms(colour), *_norms(fpn)]) * len(inputs.rgb)
    colour_norm, colour_spread, fpn_norm, fpn_spread = (sums / len(indices)).tolist()
    return {"checkpoint": checkpoint, "keyposes": len(indices),
            "colour_norm": round(colour_norm, 3), "fpn_norm": round(fpn_norm, 3),
            "colour_spread": round(colour_spread, 3), "fpn_spread": round(fpn_spread, 3),
            "norm_ratio": round(colour_norm / fpn_norm, 4), "spread_ratio": round(colour_spread / fpn_spread, 4)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint folders, training runs or pretrained names")
    parser.add_argument("--demos", nargs="+", required=True, help="demo files (HDF5) holding the checkpoints' cameras")
    parser.add_argument("--samples", type=int, default=24, help="keyposes, spread evenly over the demos")
    parser.add_argument("--batch-size", type=int, default=8)
    args = parser.parse_args()
    print(json.dumps([colour_share(c, args.demos, args.samples, args.batch_size) for c in args.checkpoints], indent=2))


if __name__ == "__main__":
    main()
