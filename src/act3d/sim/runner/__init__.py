"""The benchmark runner: episodes fanned out to worker processes (or Ray), expert demonstrations recorded
into demo files, policies evaluated, and every failed episode given a category.

- :mod:`act3d.sim.runner.workers`        ``run_jobs``: jobs in order over a process pool or Ray; ``Worker``
- :mod:`act3d.sim.runner.expert_demos`   ``record_demos``: scripted expert episodes -> HDF5 demo file
- :mod:`act3d.sim.runner.expert_policy`  the scripted expert behind the ``predict`` interface
- :mod:`act3d.sim.runner.evaluate`       ``evaluate``: N episodes per task, success, planner failures
- :mod:`act3d.sim.runner.failures`       ``categorise``: why a failed episode failed

The runner drives the simulator only through :class:`act3d.sim.env.SimEnv`.
"""
