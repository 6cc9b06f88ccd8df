"""Evaluation report pieces: run summaries, tables (success, failure categories), chart."""

import numpy as np
import pytest
from PIL import Image

from act3d.sim.runner.failures import CATEGORIES
from act3d.workflows.evaluation import (
    bar_chart,
    category_definitions,
    decisive_keypose_table,
    failure_table,
    markdown_table,
    summarize_runs,
)


def run(rates: dict, categories: dict | None = None) -> dict:
    tasks = {t: {"success_rate": r, "episodes": 4, "planner_failures": 1, "policy_failures": 0,
                 "failure_categories": {c: (categories or {}).get(t, {}).get(c, 0) for c in CATEGORIES},
                 "stopped_early": 1, "backed_off_keyposes": 2, "seconds_per_episode": 2.0}
             for t, r in rates.items()}
    return {"tasks": tasks, "mean_success_rate": sum(rates.values()) / len(rates)}


def test_summary_mean_and_std_over_runs_and_table():
    s = summarize_runs([run({"a": 1.0, "b": 0.5}), run({"a": 0.5, "b": 0.5}), run({"a": 0.75, "b": 0.5})])
    assert s["tasks"]["a"]["success_mean"] == pytest.approx(0.75)
    assert s["tasks"]["a"]["success_std"] == pytest.approx(0.25)
    assert s["tasks"]["b"]["success_std"] == 0.0
    assert s["mean_success"] == pytest.approx(0.625) and s["tasks"]["a"]["planner_failures"] == 3
    table = markdown_table(s)
    assert "| a | 75.0 ± 25.0 | 4 x 3 | 3 | 0 |" in table and "**62.5" in table


def test_bar_chart_draws_bars(tmp_path):
    s = summarize_runs([run({"a": 1.0, "b": 0.0})])
    bar_chart(s, tmp_path / "c.png")
    img = np.asarray(Image.open(tmp_path / "c.png").convert("RGB"))
    blue = int(np.all(img == (70, 120, 200), axis=-1).sum())
    assert blue > 36 * 200  # task a's full-height bar; task b has none


def test_failure_categories_are_summed_over_runs_and_tabled():
    s = summarize_runs([run({"a": 0.5, "b": 1.0}, {"a": {"wrong_object": 1, "no_path": 1}}),
                        run({"a": 0.75, "b": 1.0}, {"a": {"wrong_object": 1}})])
    assert s["tasks"]["a"]["failure_categories"]["wrong_object"] == 2 and s["tasks"]["a"]["stopped_early"] == 2
    assert s["tasks"]["a"]["backed_off_keyposes"] == 4
    table = failure_table(s)
    assert table.splitlines()[0] == "| task | failed | wrong_object | no_path |"
    assert "| a | 3 | 2 | 1 |" in table and "| b | 0 | 0 | 0 |" in table
    assert "| **all** | **3** | **2** | **1** |" in table
    assert failure_table(summarize_runs([run({"a": 1.0})])) == "No failed episodes.\n"
    assert all(f"`{c}`" in category_definitions() for c in CATEGORIES)


def episode(task, success, category=None, k=0, error=None):
    failure = None if success else {"category": category, "expert_keypose": k, "position_error": error}
    return {"task": task, "success": success, "failure": failure}


def test_decisive_keypose_table_counts_failures_per_task_and_keypose():
    first = {**run({"slide": 0.0, "nut": 0.5}), "episodes": [
        episode("slide", False, "position", 1, 0.07), episode("slide", False, "position", 1, 0.09),
        episode("nut", True), episode("nut", False, "wrong_object", 0, 0.12)]}
    second = {**run({"slide": 0.0, "nut": 0.5}), "episodes": [
        episode("slide", False, "rotation", 1, 0.005), episode("slide", False, "out_of_keyposes", 3),
        episode("nut", False, "position", 0, 0.02), episode("nut", True)]}
    lines = decisive_keypose_table([first, second]).splitlines()
    assert lines[2:] == [
        "| slide | 1 | 3 | position 2, rotation 1 | 8.0 |",  # the rotation failure's error is not counted
        "| slide | 3 | 1 | out_of_keyposes 1 | - |",
        "| nut | 0 | 2 | wrong_object 1, position 1 | 7.0 |",
    ]
    only_successes = {**run({"nut": 1.0}), "episodes": [episode("nut", True)]}
    assert decisive_keypose_table([only_successes]) == "No failed episodes.\n"
