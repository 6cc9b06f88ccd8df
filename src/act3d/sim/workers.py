"""Running episodes in worker processes: each process keeps one :class:`SimEnv` per task (a model
compiles once per process) and the shared settings it was started with.

Worker processes split the CPU cores between them: each gets ``cores // workers`` torch threads and
as many Mesa (llvmpipe) render threads, unless ``LP_NUM_THREADS`` is already set. Without this, two
workers on two cores each run two torch threads and the policy's small ops wait on descheduled threads
(measured on 2 cores: 4 push_button evaluation episodes, 56 keyposes, 54.3 s before, 15.3 s after).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator

from act3d.errors import ConfigError
from act3d.progress import progress_bar
from act3d.sim.env import EnvConfig, SimEnv

_ENVS: dict[str, SimEnv] = {}
_SHARED: dict = {}


def _init(config: EnvConfig, shared: dict, threads: int | None = None) -> None:
    if threads is not None:  # a pool worker: its share of the cores
        import torch

        torch.set_num_threads(threads)
        os.environ.setdefault("LP_NUM_THREADS", str(threads))
    _SHARED.clear()
    _SHARED.update(shared, config=config)
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


def worker_env(task: str) -> SimEnv:
    """This process's environment for ``task``."""
    if task not in _ENVS:
        _ENVS[task] = SimEnv(task, _SHARED["config"])
    return _ENVS[task]


def shared(key: str):
    """A setting passed to :func:`run_jobs` (e.g. the policy), inside a worker."""
    return _SHARED[key]


def run_jobs(
    jobs: list, fn: Callable, config: EnvConfig, workers: int = 1, desc: str = "episodes", **shared_values
) -> Iterator:
    """Yield ``fn(job)`` for every job, in order, with a progress bar, in ``workers`` processes
    (spawned: EGL contexts do not survive a fork). ``shared_values`` must be picklable when
    ``workers > 1``."""
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if workers == 1:
        _init(config, shared_values)
        results: Iterable = map(fn, jobs)
        yield from progress_bar(results, total=len(jobs), desc=desc, unit="ep")
        return
    ctx = mp.get_context("spawn")
    n = min(workers, len(jobs))
    threads = max(1, (os.cpu_count() or 1) // n)
    pool = ctx.Pool(n, initializer=_init, initargs=(config, shared_values, threads))
    try:
        yield from progress_bar(pool.imap(fn, jobs), total=len(jobs), desc=desc, unit="ep")
        pool.close()  # workers exit on their own and release what they hold (semaphores: no leak warning)
    except BaseException:  # an error, Ctrl-C or a consumer that stopped early
        pool.terminate()
        raise
    finally:
        pool.join()
