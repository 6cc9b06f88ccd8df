"""Training in several data-parallel processes on one machine (``act3d train --procs N``).

The same DDP path as ``torchrun --standalone --nproc_per_node N`` (gloo on CPU), started from inside
Python with ``torch.distributed``'s own launcher, each process with ``cores // N`` torch threads.
``optim.batch_size`` stays per process, so the global batch is N x batch_size.

Why on a CPU: many of a training step's ops are too small to keep two threads busy (measured with
``benchmarks/bench_train.py``: one two-threaded process kept about 1.2 of 2 cores busy), while two
single-threaded processes each run their own half of the batch.
"""

from __future__ import annotations

import os
import uuid

from act3d.train.checkpoint import latest_checkpoint
from act3d.train.config import ConfigError, TrainConfig
from act3d.train.loop import TrainResult, train
from act3d.train.resume import check_resume_world


def _worker(config: dict, resume: bool, threads: int) -> TrainResult:
    import torch

    torch.set_num_threads(threads)
    result = train(TrainConfig.from_dict(config), resume=resume)
    result.model = None  # results travel back by pickle: the paths and metrics, not the weights
    return result


def train_in_processes(config: TrainConfig, processes: int, resume: bool = False) -> TrainResult:
    """:func:`act3d.train.loop.train` in ``processes`` DDP processes on this machine; rank 0's result
    (``model`` is None: load ``result.checkpoint``). ``processes == 1`` trains in this process."""
    if processes < 1:
        raise ConfigError(f"--procs={processes}: must be >= 1")
    if processes == 1:
        return train(config, resume=resume)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise ConfigError(f"--procs={processes}: already running under torchrun (WORLD_SIZE is set)")
    latest = latest_checkpoint(config.output_dir) if resume else None
    if latest is not None:  # here, as one line, rather than from inside every process
        check_resume_world(latest, processes)
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    launch = LaunchConfig(min_nodes=1, max_nodes=1, nproc_per_node=processes, run_id=uuid.uuid4().hex,
                          rdzv_backend="c10d", rdzv_endpoint="127.0.0.1:0", max_restarts=0, monitor_interval=1,
                          start_method="spawn")
    threads = max(1, (os.cpu_count() or 1) // processes)
    results = elastic_launch(launch, _worker)(config.to_dict(), resume, threads)
    return results[0]
