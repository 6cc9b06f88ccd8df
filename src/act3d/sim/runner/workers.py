"""Running episodes in worker processes: ``run_jobs(jobs, fn, config, settings=...)`` yields ``fn(job, worker)``
for every job, in order. Each process holds one :class:`Worker`: the settings of the call it was started for
(any picklable object, e.g. the evaluation's :class:`act3d.sim.runner.evaluate.EpisodeSettings`), one
:class:`SimEnv` per task it has met (a model compiles once per process) and a per-process cache.

Worker processes split the CPU cores between them: each gets ``cores // workers`` torch threads and
as many Mesa (llvmpipe) render threads, unless ``LP_NUM_THREADS`` is already set. Without this, two
workers on two cores each run two torch threads and the policy's small ops wait on descheduled threads
(measured on 2 cores: 4 push_button evaluation episodes, 56 keyposes, 54.3 s before, 15.3 s after).

On a Ray cluster (``ray_address``) every episode is one Ray task (1 CPU, 1 torch thread). The function
and the call's settings (the policy, the :class:`EnvConfig`) go into Ray's object store once; a worker
process loads them the first time it runs a task of that call and keeps them, with its environments,
for the tasks after it. A task whose worker process dies (a crash, the out-of-memory killer, a lost
node) is run again, up to :data:`RAY_MAX_RETRIES` times; results come back in job order, each once.
Ray is optional (``pip install 'act3d[ray]'``) and imported only here, when asked for.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import socket
import uuid
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from act3d.errors import ConfigError
from act3d.progress import progress_bar
from act3d.sim.env import EnvConfig, SimEnv

#: a Ray task whose worker process died is run again at most this many times
RAY_MAX_RETRIES = 3


class Worker:
    """What one worker process holds for a :func:`run_jobs` call: ``settings`` (as passed), its environments
    (:meth:`env`, one per task, built with ``config``) and ``cache``, a dict the job function may keep
    per-process state in (e.g. a policy built once per task)."""

    def __init__(self, config: EnvConfig, settings: Any):
        self.config, self.settings = config, settings
        self.cache: dict = {}
        self._envs: dict[str, SimEnv] = {}

    def env(self, task: str) -> SimEnv:
        """This process's environment for ``task``."""
        if task not in self._envs:
            self._envs[task] = SimEnv(task, self.config)
        return self._envs[task]

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


#: this process's worker: (the key of the run_jobs call it serves, its Worker, the call's job function)
_WORKER: dict = {"key": None, "worker": None, "fn": None}


def _init(key: str, fn: Callable, config: EnvConfig, settings: Any, threads: int | None = None) -> None:
    """Set up this process's :class:`Worker` for call ``key`` (closing a previous call's environments)."""
    if threads is not None:  # a pool worker: its share of the cores
        import torch

        torch.set_num_threads(threads)
        os.environ.setdefault("LP_NUM_THREADS", str(threads))
    if _WORKER["worker"] is not None:
        _WORKER["worker"].close()
    _WORKER.update(key=key, worker=Worker(config, settings), fn=fn)


def _run_job(job):
    """A pool worker's task: the call's job function on ``job`` with this process's worker."""
    return _WORKER["fn"](job, _WORKER["worker"])


def run_jobs(
    jobs: list, fn: Callable, config: EnvConfig, workers: int = 1, desc: str = "episodes",
    ray_address: str | None = None, settings: Any = None,
) -> Iterator:
    """Yield ``fn(job, worker)`` (``worker``: this process's :class:`Worker`, holding ``settings``) for every
    job, in order, with a progress bar, in ``workers`` processes (spawned: EGL contexts do not survive a fork),
    or as Ray tasks on the cluster at ``ray_address`` (see :func:`connect_ray`; ``workers`` is then unused: Ray
    runs as many at once as it has CPUs). ``fn`` and ``settings`` must be picklable when ``workers > 1`` or on
    Ray (on Ray, ``fn`` must also be importable by the workers)."""
    key = uuid.uuid4().hex
    if ray_address is not None:
        yield from _ray_jobs(jobs, fn, config, desc, ray_address, settings, key)
        return
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if workers == 1:
        _init(key, fn, config, settings)
        results: Iterable = map(_run_job, jobs)
        yield from progress_bar(results, total=len(jobs), desc=desc, unit="ep")
        return
    ctx = mp.get_context("spawn")
    n = min(workers, len(jobs))
    threads = max(1, (os.cpu_count() or 1) // n)
    pool = ctx.Pool(n, initializer=_init, initargs=(key, fn, config, settings, threads))
    try:
        yield from progress_bar(pool.imap(_run_job, jobs), total=len(jobs), desc=desc, unit="ep")
        pool.close()  # workers exit on their own and release what they hold (semaphores: no leak warning)
    except BaseException:  # an error, Ctrl-C or a consumer that stopped early
        pool.terminate()
        raise
    finally:
        pool.join()


# -- Ray ------------------------------------------------------------------------------------------
def connect_ray(address: str):
    """The ``ray`` module, connected to ``address``: ``auto`` (the cluster this machine belongs to,
    e.g. after ``ray start``), ``local`` (a new one-machine instance), ``HOST:PORT`` of a head node or
    ``ray://HOST:10001``. A Ray already initialised in this process is used as it is."""
    import ray

    if not ray.is_initialized():
        _check_listening(address)
        options = {"include_dashboard": False} if address == "local" else {}
        try:
            ray.init(address=address, logging_level=logging.WARNING, **options)
        except ConnectionError as err:
            first = (str(err).strip().splitlines() or [type(err).__name__])[0]
            raise ConfigError(f"--ray {address}: cannot connect to a Ray cluster: {first}") from None
    return ray


def _check_listening(address: str, timeout_s: float = 10.0) -> None:
    """For a ``[ray://]HOST:PORT`` address: refuse it at once when nothing accepts a connection there
    (Ray itself retries such an address for minutes)."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return  # auto, local: Ray finds (or starts) the cluster itself
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise ConfigError(f"--ray {address}: cannot connect to a Ray cluster: nothing answers at {host}:{port} "
                          f"({err.strerror or err})") from None


def _ray_episode(setup: list, key: str, job):
    """A Ray task: ``fn(job, worker)`` in this worker process, after loading the call's settings once
    (``setup`` is ``[ObjectRef]``: a list, so Ray does not fetch the settings for every task)."""
    if _WORKER["key"] != key:
        import ray

        fn, config, settings = ray.get(setup[0])
        _init(key, fn, config, settings, threads=1)
    return _run_job(job)


def _ray_jobs(jobs: list, fn: Callable, config: EnvConfig, desc: str, address: str, settings: Any,
              key: str) -> Iterator:
    ray = connect_ray(address)
    setup = ray.put((fn, config, settings))
    task = ray.remote(_ray_episode).options(num_cpus=1, max_retries=RAY_MAX_RETRIES, retry_exceptions=False)
    refs = [task.remote([setup], key, job) for job in jobs]
    try:
        yield from progress_bar((_ray_result(ray, ref) for ref in refs), total=len(refs), desc=desc, unit="ep")
    except BaseException:  # an error, Ctrl-C or a consumer that stopped early: nothing is left running
        # only unfinished tasks, and without force: Ray 2.61 aborts the driver process ("Tried to complete
        # task that was not pending") when a force-cancel meets a task's reply in flight (seen in this
        # project's test suite); a plain cancel drops queued tasks and interrupts running ones in Python
        _, unfinished = ray.wait(refs, num_returns=len(refs), timeout=0)
        for ref in unfinished:
            ray.cancel(ref)
        raise


def _ray_result(ray, ref):
    """The task's result; an exception the job raised comes out as itself (e.g. a one-line ConfigError)."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:
        if isinstance(err.cause, Exception):
            raise err.cause from err
        raise
