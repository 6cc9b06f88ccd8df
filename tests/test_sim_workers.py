"""Worker pools (act3d.sim.runner.workers): results in order, and workers that exit cleanly (no leaked semaphores)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent('''
    import multiprocessing as mp
    from act3d.sim.env import EnvConfig
    from act3d.sim.runner.workers import run_jobs

    _HELD = []

    def job(i, worker):
        _HELD.append(mp.get_context("spawn").RLock())  # a named semaphore held by the worker (as tqdm's lock)
        return 2 * i

    if __name__ == "__main__":
        print(list(run_jobs(list(range(4)), job, EnvConfig(), workers=2)))
''')


def test_pool_returns_results_in_order_and_its_workers_leak_nothing(tmp_path):
    script = tmp_path / "pool_script.py"
    script.write_text(SCRIPT)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[0, 2, 4, 6]"
    # a terminated worker leaves its semaphores to the resource tracker, which warns at shutdown
    assert "leaked" not in done.stderr, done.stderr
