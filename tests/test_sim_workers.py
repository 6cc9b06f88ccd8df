"""Worker pools (act3d.sim.runner.workers): results in order, and workers that exit cleanly (no leaked semaphores)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent('''
    import multiprocessing as mp
    from act3d.sim.env import EnvConfig
    from act3d.sim.runner.workers import run_jobs

    _HELD = []

    def job(i, worker):
        import os, sys
        _HELD.append(mp.get_context("spawn").RLock())  # a named semaphore held by the worker (as tqdm's lock)
        return 2 * i, "torch" in sys.modules, os.environ["OMP_NUM_THREADS"]

    if __name__ == "__main__":
        results = list(run_jobs(list(range(4)), job, EnvConfig(), workers=2))
        print({(torch, threads) for _, torch, threads in results})
        print([r[0] for r in results])
''')


def test_pool_returns_results_in_order_and_its_workers_leak_nothing(tmp_path):
    script = tmp_path / "pool_script.py"
    script.write_text(SCRIPT)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines[-1] == "[0, 2, 4, 6]"
    # a job that needs no torch runs without it (~650 MB less per worker); torch would start with its share of cores
    threads = max(1, (os.cpu_count() or 1) // 2)
    assert lines[-2] == str({(False, str(threads))})
    # a terminated worker leaves its semaphores to the resource tracker, which warns at shutdown
    assert "leaked" not in done.stderr, done.stderr


# A job function that kills its own worker process at seed 2: once by SIGKILL ("once"), or every time by exiting
# with code 3 ("exit"; then only after seed 3 finished, so that a result after the lost job is there to hand over;
# and with LOCAL_MAX_RETRIES = 1, so that the test starts 2 pools, not 4). Seed 4's result is large (it goes
# through a file).
DEATH_SCRIPT = textwrap.dedent('''
    import os, signal, sys, time
    from pathlib import Path
    from act3d.errors import Act3DError
    from act3d.sim.env import EnvConfig
    from act3d.sim.runner import workers

    def job(j, worker):
        task, seed, folder, how = j
        here = Path(folder)
        if seed == 2 and how == "once" and not (here / "died").exists():
            (here / "died").touch()
            os.kill(os.getpid(), signal.SIGKILL)
        if seed == 2 and how == "exit":
            for _ in range(600):
                if (here / "done_3").exists():
                    break
                time.sleep(0.05)
            time.sleep(0.5)  # seed 3's result reaches the parent
            with open(here / "deaths", "a") as f:
                f.write(f"{time.time()}\\n")
            os._exit(3)
        if seed == 3:
            (here / "done_3").touch()
        return "x" * 5000 if seed == 4 else 10 * seed

    if __name__ == "__main__":
        folder, how = sys.argv[1], sys.argv[2]
        if how == "exit":
            workers.LOCAL_MAX_RETRIES = 1
        jobs = [("reach_target", seed, folder, how) for seed in range(6 if how == "once" else 4)]
        try:
            print([r if isinstance(r, int) else len(r) for r in workers.run_jobs(jobs, job, EnvConfig(), workers=2)])
        except Act3DError as err:
            print(f"error: {err}", file=sys.stderr)
            print("finished", [r for _, r in err.finished], "at", time.time())
            sys.exit(2)
''')


def _run_death_script(tmp_path, how):
    script = tmp_path / "death_script.py"
    script.write_text(DEATH_SCRIPT)
    return subprocess.run([sys.executable, str(script), str(tmp_path), how], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path)


def test_a_job_whose_worker_process_is_killed_runs_again_with_the_same_results(tmp_path):
    done = _run_death_script(tmp_path, "once")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[0, 10, 20, 30, 5000, 50]"  # in order, each once
    retries = [line for line in done.stderr.replace("\r", "\n").splitlines() if "died" in line]
    assert retries == ["job (task reach_target, seed 2): its worker process died (signal SIGKILL); running it "
                       "again on a fresh process (retry 1 of 3)"], done.stderr


def test_a_job_whose_worker_always_dies_stops_the_call_with_one_line_naming_it(tmp_path):
    done = _run_death_script(tmp_path, "exit")  # LOCAL_MAX_RETRIES = 1 there
    assert done.returncode == 2, done.stderr
    lines = done.stderr.replace("\r", "\n").splitlines()
    assert [line for line in lines if line.startswith("error:")] == [
        "error: job (task reach_target, seed 2): its worker process died 2 times, the last time with exit code 3; "
        "gave up after 1 retry"], done.stderr
    assert sum("running it again" in line for line in lines) == 1
    deaths = [float(t) for t in (tmp_path / "deaths").read_text().split()]
    finished, at = done.stdout.split("finished ")[-1].split(" at ")
    assert len(deaths) == 2 and finished == "[30]"  # the job after it that had finished is handed over
    assert float(at) - deaths[-1] < 30


class _FakeEnv:
    def __init__(self, task, config):
        self.task_name, self.closed = task, False

    def close(self):
        self.closed = True


def test_a_worker_keeps_at_most_max_envs_environments_closing_the_least_recently_used(monkeypatch):
    from act3d.sim.env import EnvConfig
    from act3d.sim.runner import workers
    from act3d.sim.runner.evaluate import EpisodeSettings, _policy_for

    monkeypatch.setattr(workers, "SimEnv", _FakeEnv)
    worker = workers.Worker(EnvConfig(), EpisodeSettings(policy=lambda env: ("policy for", env)), max_envs=2)
    a, b = worker.env("a"), worker.env("b")
    assert worker.env("a") is a and worker.tasks == ["b", "a"]
    assert _policy_for(worker, b) == ("policy for", b)
    c = worker.env("c")  # b is the least recently used: closed, with its policy
    assert b.closed and not a.closed and worker.tasks == ["a", "c"]
    b2 = worker.env("b")
    assert b2 is not b and a.closed and worker.tasks == ["c", "b"]
    assert _policy_for(worker, b2) == ("policy for", b2)  # a policy of the closed environment is never reused
    worker.close()
    assert c.closed and b2.closed and worker.tasks == []
    assert workers.MAX_ENVS >= 1 and workers.Worker(EnvConfig(), None).max_envs == workers.MAX_ENVS
