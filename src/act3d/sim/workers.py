"""Running episodes in worker processes: each process keeps one :class:`SimEnv` per task (a model
compiles once per process) and the shared settings it was started with."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator

from tqdm import tqdm

from act3d.sim.env import EnvConfig, SimEnv

_ENVS: dict[str, SimEnv] = {}
_SHARED: dict = {}


def _init(config: EnvConfig, shared: dict) -> None:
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
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1:
        _init(config, shared_values)
        results: Iterable = map(fn, jobs)
        yield from tqdm(results, total=len(jobs), desc=desc, unit="ep")
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(min(workers, len(jobs)), initializer=_init, initargs=(config, shared_values)) as pool:
        yield from tqdm(pool.imap(fn, jobs), total=len(jobs), desc=desc, unit="ep")
