"""Whole jobs built from the layers below: evaluate a checkpoint over runs, the quickstart, the benchmark.

- :mod:`act3d.workflows.evaluation` ``evaluate_checkpoint``: runs x episodes in the simulator, report, chart
- :mod:`act3d.workflows.quickstart` ``quickstart``: demos -> train -> evaluate on three tasks
- :mod:`act3d.workflows.demos_train_eval`  ``benchmark``: demos (reused) -> train (resumed) -> evaluate -> report
"""
