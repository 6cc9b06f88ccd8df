"""bf16 autocast: when it is used, for training and for the policy alike."""

from __future__ import annotations

import torch

from act3d.errors import ConfigError

BF16_MODES = ("auto", "on", "off")


def use_bf16(mode: str, device: torch.device) -> bool:
    """"auto": bf16 on CUDA (when the GPU supports it), fp32 on CPU (where it measured slower for our model
    sizes: ``benchmarks/bench_model.py``); "on": bf16 on any device; "off": fp32."""
    if mode not in BF16_MODES:
        raise ConfigError(f"bf16={mode!r}: must be one of {BF16_MODES}")
    if mode == "auto":
        return device.type == "cuda" and torch.cuda.is_bf16_supported()
    return mode == "on"
