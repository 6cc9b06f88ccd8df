"""Running episodes in worker processes: ``run_jobs(jobs, fn, config, settings=...)`` yields ``fn(job, worker)``
for every job, in order. Each process holds one :class:`Worker`: the settings of the call it was started for
(any picklable object, e.g. the evaluation's :class:`act3d.sim.runner.evaluate.EpisodeSettings`), at most
:data:`MAX_ENVS` :class:`SimEnv` (one per task, the least recently used closed first; a model compiles once per
process and task, and jobs come grouped by task) and a cache per environment (:meth:`Worker.task_cache`).

Worker processes split the CPU cores between them: each gets ``cores // workers`` torch threads and
as many Mesa (llvmpipe) render threads, unless ``LP_NUM_THREADS`` is already set. Without this, two
workers on two cores each run two torch threads and the policy's small ops wait on descheduled threads
(measured on 2 cores: 4 push_button evaluation episodes, 56 keyposes, 54.3 s before, 15.3 s after). A worker
imports torch only when its job needs it (a process with torch holds about 650 MB more; recording demos needs
none): the thread count is set on torch when the call's settings loaded it, else through ``OMP_NUM_THREADS``,
which torch reads when it is imported.

A worker process that dies (SIGKILL, the out-of-memory killer, a segfault in EGL, MuJoCo or OMPL) never hangs
the call. The local pool is a :class:`concurrent.futures.ProcessPoolExecutor` (spawned processes), which
reports a dead worker as :class:`~concurrent.futures.process.BrokenProcessPool` on every unfinished job and stops
its other workers. The finished results are kept; a new pool is started and every unfinished job is submitted
again. The job that was running on the dead process (each worker notes in shared memory which job it is
running) is charged one retry; when which process died cannot be told (e.g. all were stopped by SIGTERM), every
job that was running is charged. A job charged more than :data:`LOCAL_MAX_RETRIES` times stops the call with
:class:`act3d.errors.WorkerDiedError`, one line naming the job (task, seed) and the cause (``exit code N`` or
``signal SIGKILL``). Jobs are deterministic from their seeds, so a job run again gives the result it would
have given, and the results still come in job order, each once. A worker sends a large result through a file
(only its name through the pool's pipe), so a worker killed while sending cannot leave a half-written message
that the pool would wait on for ever.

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
import pickle
import shutil
import signal
import socket
import sys
import tempfile
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from act3d.errors import ConfigError, WorkerDiedError
from act3d.progress import progress_bar
from act3d.sim.env import EnvConfig, SimEnv

#: a Ray task whose worker process died is run again at most this many times
RAY_MAX_RETRIES = 3
#: a local pool's job whose worker process died is run again, on a fresh process, at most this many times
LOCAL_MAX_RETRIES = 3
#: environments a worker process keeps at most; the least recently used one is closed to make room
MAX_ENVS = 2
#: a pool worker's result larger than this (pickled, bytes) goes through a file: a pipe write up to 4096 bytes
#: (PIPE_BUF) is atomic, so a worker killed while sending never leaves half a message in the pool's pipe
PIPE_RESULT_BYTES = 2048


class Worker:
    """What one worker process holds for a :func:`run_jobs` call: ``settings`` (as passed), its environments
    (:meth:`env`, one per task, built with ``config``, at most ``max_envs`` of them) and :meth:`task_cache`, a dict
    per task that goes with the task's environment (e.g. a policy built for that environment)."""

    def __init__(self, config: EnvConfig, settings: Any, max_envs: int | None = None):
        max_envs = MAX_ENVS if max_envs is None else max_envs
        if max_envs < 1:
            raise ConfigError(f"max_envs must be >= 1, got {max_envs}")
        self.config, self.settings, self.max_envs = config, settings, max_envs
        self._envs: dict[str, SimEnv] = {}  # least recently used first
        self._task_caches: dict[str, dict] = {}

    def env(self, task: str) -> SimEnv:
        """This process's environment for ``task``: built on first use; when ``max_envs`` are held, the least
        recently used one is closed first (with its :meth:`task_cache`)."""
        env = self._envs.pop(task, None)
        if env is None:
            while len(self._envs) >= self.max_envs:
                oldest = next(iter(self._envs))
                self._envs.pop(oldest).close()
                self._task_caches.pop(oldest, None)
            env = SimEnv(task, self.config)
        self._envs[task] = env
        return env

    @property
    def tasks(self) -> list[str]:
        """The tasks whose environments this worker holds, least recently used first."""
        return list(self._envs)

    def task_cache(self, task: str) -> dict:
        """A dict for state that belongs to ``task``'s current environment; emptied when it is closed."""
        return self._task_caches.setdefault(task, {})

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
        self._task_caches.clear()


#: this process's worker: (the key of the run_jobs call it serves, its Worker, the call's job function), and in a
#: local pool's worker: the shared array it notes its running job in, the folder for large results
_WORKER: dict = {"key": None, "worker": None, "fn": None, "running": None, "spill": None}


def _init(key: str, fn: Callable, config: EnvConfig, settings: Any, threads: int | None = None,
          running=None, spill: str | None = None) -> None:
    """Set up this process's :class:`Worker` for call ``key`` (closing a previous call's environments)."""
    if threads is not None:  # a pool worker: its share of the cores
        if "torch" in sys.modules:  # e.g. loaded with the settings (an evaluation's policy)
            sys.modules["torch"].set_num_threads(threads)
        else:  # torch is not imported for this (~650 MB per process, recording needs none): it reads this if loaded
            os.environ["OMP_NUM_THREADS"] = str(threads)
        os.environ.setdefault("LP_NUM_THREADS", str(threads))
    if running is not None:  # a local pool's worker: Ctrl-C is for the parent, which stops the workers
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if _WORKER["worker"] is not None:
        _WORKER["worker"].close()
    _WORKER.update(key=key, worker=Worker(config, settings), fn=fn, running=running, spill=spill)


def _run_job(job):
    """A pool worker's task: the call's job function on ``job`` with this process's worker."""
    return _WORKER["fn"](job, _WORKER["worker"])


def _pool_job(index: int, job):
    """A local pool's task: note ``index`` as this process's running job, run it; a large result is pickled
    into a file of the call's spill folder and only ``(_SPILLED, path)`` is returned."""
    _WORKER["running"][index] = os.getpid()
    result = _run_job(job)
    data = pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL)
    if len(data) <= PIPE_RESULT_BYTES:
        return result
    path = os.path.join(_WORKER["spill"], f"{index}-{os.getpid()}.pkl")
    with open(path, "wb") as f:
        f.write(data)
    return (_SPILLED, path)


_SPILLED = "act3d.sim.runner.workers:spilled-result"


def _unspill(result):
    if isinstance(result, tuple) and len(result) == 2 and result[0] == _SPILLED:
        with open(result[1], "rb") as f:
            data = f.read()
        os.unlink(result[1])
        return pickle.loads(data)
    return result


def job_name(job) -> str:
    """How a job is named in messages: ``task T, seed S`` for a ``(task, seed, ...)`` tuple (the jobs of
    recording and evaluation), else its ``repr``."""
    if isinstance(job, tuple) and len(job) >= 2 and isinstance(job[0], str) and isinstance(job[1], int):
        return f"task {job[0]}, seed {job[1]}"
    return repr(job)


def exit_cause(exitcode: int | None) -> str:
    """A process's end in words: ``signal SIGKILL`` (a negative exit code), ``exit code N``."""
    if exitcode is None:
        return "unknown cause"
    if exitcode < 0:
        try:
            return f"signal {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"signal {-exitcode}"
    return f"exit code {exitcode}"


def run_jobs(
    jobs: list, fn: Callable, config: EnvConfig, workers: int = 1, desc: str = "episodes",
    ray_address: str | None = None, settings: Any = None,
) -> Iterator:
    """Yield ``fn(job, worker)`` (``worker``: this process's :class:`Worker`, holding ``settings``) for every
    job, in order, with a progress bar, in ``workers`` processes (spawned: EGL contexts do not survive a fork),
    or as Ray tasks on the cluster at ``ray_address`` (see :func:`connect_ray`; ``workers`` is then unused: Ray
    runs as many at once as it has CPUs). ``fn`` and ``settings`` must be picklable when ``workers > 1`` or on
    Ray (on Ray, ``fn`` must also be importable by the workers). A job whose worker process dies is run again
    (module docstring); after :data:`LOCAL_MAX_RETRIES` retries :class:`act3d.errors.WorkerDiedError`. An error
    the job itself raises comes out as itself."""
    key = uuid.uuid4().hex
    if ray_address is not None:
        yield from _ray_jobs(jobs, fn, config, desc, ray_address, settings, key)
        return
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if not jobs:
        return
    if workers == 1:
        _init(key, fn, config, settings)
        results: Iterable = map(_run_job, jobs)
        yield from progress_bar(results, total=len(jobs), desc=desc, unit="ep")
        return
    pool = _pool_jobs(jobs, fn, config, settings, key, min(workers, len(jobs)))
    try:
        yield from progress_bar(pool, total=len(jobs), desc=desc, unit="ep")
    finally:
        pool.close()  # a consumer that stopped early: the workers are stopped now, not when garbage is collected


def _say(message: str) -> None:
    from tqdm import tqdm

    tqdm.write(message, file=sys.stderr)


def _pool_jobs(jobs: list, fn: Callable, config: EnvConfig, settings: Any, key: str, n: int) -> Iterator:
    """The local pool: :func:`run_jobs`' results in job order, a new pool after each worker death."""
    ctx = mp.get_context("spawn")
    threads = max(1, (os.cpu_count() or 1) // n)  # kept by the pools after a death: the same results
    running = ctx.RawArray("q", len(jobs))  # per job: the pid of the worker running it in the current pool, or 0
    charged = [0] * len(jobs)  # per job: deaths of the worker running it
    idle_deaths = 0  # pools that broke with no job running on the dead worker (e.g. it died while starting)
    done: dict[int, Future] = {}  # finished (result or the job's own error), not yet yielded
    spill = tempfile.mkdtemp(prefix="act3d-results-")
    nxt = 0
    try:
        while nxt < len(jobs):
            todo = [i for i in range(nxt, len(jobs)) if i not in done]
            if not todo:  # every job left finished before a pool broke
                while nxt < len(jobs):
                    result = _unspill(done.pop(nxt).result())
                    nxt += 1
                    yield result
                break
            for i in todo:
                running[i] = 0
            executor = ProcessPoolExecutor(min(n, len(todo)), mp_context=ctx, initializer=_init,
                                           initargs=(key, fn, config, settings, threads, running, spill))
            futures: dict[int, Future] = {}
            try:
                for i in todo:
                    futures[i] = executor.submit(_pool_job, i, jobs[i])
                while nxt < len(jobs):
                    future = done.pop(nxt, None) or futures[nxt]
                    result = _unspill(future.result())  # the job's own error is raised here, as itself
                    nxt += 1
                    yield result
                executor.shutdown(wait=True)  # workers exit on their own and release what they hold
            except BrokenProcessPool:
                processes = list((getattr(executor, "_processes", None) or {}).values())  # CPython's own record
                executor.shutdown(wait=True)  # the pool has stopped its other workers: wait until they are gone
                for i, f in futures.items():
                    if i >= nxt and f.done() and not isinstance(f.exception(), BrokenProcessPool):
                        done[i] = f  # finished before the death: kept
                unfinished = [i for i in todo if i >= nxt and i not in done]
                idle_deaths += _charge(jobs, unfinished, running, processes, charged, idle_deaths)
            except BaseException:  # an error, Ctrl-C or a consumer that stopped early: nothing is left running
                for p in list((getattr(executor, "_processes", None) or {}).values()):
                    p.terminate()
                executor.shutdown(wait=True, cancel_futures=True)
                raise
    except WorkerDiedError as err:
        err.finished = [(jobs[i], _unspill(f.result())) for i, f in sorted(done.items())
                        if f.exception() is None]
        raise
    finally:
        shutil.rmtree(spill, ignore_errors=True)


def _charge(jobs: list, unfinished: list[int], running, processes: list, charged: list[int],
            idle_deaths: int) -> int:
    """After a pool broke: charge one retry to the job(s) running on the dead worker(s), say so, and raise
    :class:`WorkerDiedError` for a job charged more than :data:`LOCAL_MAX_RETRIES` times. Returns 1 when no job
    was running (a worker died while starting, or idle), else 0; more than :data:`LOCAL_MAX_RETRIES` such pools
    in one call also raise."""
    ended = {p.pid: p.exitcode for p in processes}
    # the pool stops its other workers with SIGTERM: a worker that ended otherwise is the one that died
    dead = {pid: code for pid, code in ended.items() if code is not None and code != -signal.SIGTERM}
    if not dead:
        dead = {pid: code for pid, code in ended.items() if code is not None}
    on_job = {i: running[i] for i in unfinished if running[i]}
    victims = {i: dead[pid] for i, pid in on_job.items() if pid in dead}
    if not victims and len(dead) != 1:  # which process ran which job is not known: every running job is charged
        victims = dict.fromkeys(on_job, next(iter(dead.values()), None))
    if not victims:
        cause = exit_cause(next(iter(dead.values()), None))
        if unfinished and idle_deaths >= LOCAL_MAX_RETRIES:
            first = jobs[unfinished[0]]
            raise WorkerDiedError(f"job ({job_name(first)}): worker processes died {idle_deaths + 1} times before "
                                  f"it could run, the last time with {cause}", job=first)
        _say(f"a worker process died ({cause}) while running no job; starting the pool again")
        return 1
    for i, code in sorted(victims.items()):
        charged[i] += 1
        cause = exit_cause(code)
        if charged[i] > LOCAL_MAX_RETRIES:
            raise WorkerDiedError(f"job ({job_name(jobs[i])}): its worker process died {charged[i]} times, the "
                                  f"last time with {cause}; gave up after {LOCAL_MAX_RETRIES} "
                                  f"{'retry' if LOCAL_MAX_RETRIES == 1 else 'retries'}", job=jobs[i])
        _say(f"job ({job_name(jobs[i])}): its worker process died ({cause}); running it again on a fresh "
             f"process (retry {charged[i]} of {LOCAL_MAX_RETRIES})")
    return 0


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
