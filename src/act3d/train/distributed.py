"""One process's place in a DDP run (rank, world, device), set up under ``torchrun``, and the collectives
the loop needs (mean of logged values, replica check, a long wait for one rank's work)."""

from __future__ import annotations

import datetime
import os
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.distributed as dist

from act3d.model import Act3D
from act3d.train.config import ConfigError, TrainConfig


@dataclass
class DistContext:
    """This process: rank in ``world`` processes, its device, and whether it created the process group."""

    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")
    owns_group: bool = False

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_distributed(config: TrainConfig) -> DistContext:
    """Device and, under torchrun (WORLD_SIZE > 1), the process group."""
    cuda = config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available())
    if config.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device='cuda': no CUDA device available")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext(device=torch.device("cuda" if cuda else "cpu"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group("nccl" if cuda else "gloo")
    if cuda:
        torch.cuda.set_device(local)
    return DistContext(dist.get_rank(), dist.get_world_size(), torch.device(f"cuda:{local}" if cuda else "cpu"), owns)


# How long the other ranks wait for rank 0's one-off work (the feature-cache build: hours for a large demo set).
# The process group's own timeout (torch's default: 30 min for gloo, 10 min for NCCL) keeps guarding
# every other collective, so a hung step is still noticed.
MAIN_WORK_TIMEOUT = datetime.timedelta(hours=24)


def on_main_while_others_wait(d: DistContext, work: Callable[[], None]) -> None:
    """Run ``work`` on rank 0 while the other ranks wait, up to :data:`MAIN_WORK_TIMEOUT`, on a barrier of
    their own gloo group (formed before the work starts, so forming it cannot time out either)."""
    if d.world == 1:
        work()
        return
    group = dist.new_group(backend="gloo", timeout=MAIN_WORK_TIMEOUT)
    try:
        if d.main:
            work()
        dist.barrier(group=group)
    finally:
        dist.destroy_process_group(group)


def mean_over_ranks(values: dict[str, float], d: DistContext) -> dict[str, float]:
    if d.world == 1 or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=d.device)
    dist.all_reduce(t)
    return {k: float(v) / d.world for k, v in zip(keys, t.tolist(), strict=True)}


def from_main(value, d: DistContext):
    """Rank 0's ``value`` on every rank (any picklable object)."""
    if d.world == 1:
        return value
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def check_replicas(model: Act3D, d: DistContext) -> None:
    """Every rank must hold the same weights (a cheap float64 checksum, gathered)."""
    if d.world == 1:
        return
    local = torch.stack([p.detach().double().sum() for p in model.trainable_parameters()]).to(d.device)
    gathered = [torch.empty_like(local) for _ in range(d.world)]
    dist.all_gather(gathered, local)
    if any(not torch.equal(g, gathered[0]) for g in gathered):
        raise RuntimeError("DDP replicas diverged: ranks hold different weights")
