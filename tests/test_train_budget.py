"""optim.minutes: a run times its warm-up and fits its step count to a wall-clock budget."""

import copy
import math
import re
import shutil

import pytest
import torch
from fixtures_train import tiny_config, write_demos

from act3d.train.budget import (
    MARGIN,
    decision_step,
    longest_stretch,
    steps_within_budget,
    stretched_restart,
    validations_between,
)
from act3d.train.checkpoint import list_checkpoints, read_train_config
from act3d.train.config import ConfigError, TrainConfig
from act3d.train.loop import train
from act3d.train.optim import learning_rate
from act3d.train.resume import extend_run, keep_decided_steps, resume_config


def test_validations_between_counts_the_multiples_and_the_end():
    assert validations_between(10, 60, 20, True) == 3  # 20, 40, 60
    assert validations_between(10, 65, 20, True) == 4  # 20, 40, 60 and the end
    assert validations_between(20, 39, 20, True) == 1  # the end only
    assert validations_between(10, 60, 20, False) == 0
    assert validations_between(60, 60, 20, True) == 0


@pytest.mark.parametrize("remaining,step_s,val_s,val_every", [(100.0, 1.0, 10.0, 20), (1000.0, 0.37, 41.0, 100),
                                                              (55.0, 2.0, 0.0, 7)])
def test_the_decided_step_count_is_the_largest_that_fits(remaining, step_s, val_s, val_every):
    done, cap = 10, 100_000

    def cost(total):
        return (total - done) * step_s + validations_between(done, total, val_every, True) * val_s

    total = steps_within_budget(remaining, step_s, val_s, done, cap, val_every, True)
    assert cost(total) <= remaining < cost(total + 1)  # the cost never falls with more steps


def test_the_budget_never_goes_past_the_cap_and_a_spent_one_stops_at_the_next_step():
    assert steps_within_budget(1e9, 0.5, 3.0, 10, 500, 100, True) == 500
    assert steps_within_budget(-20.0, 0.5, 3.0, 10, 500, 100, True) == 11
    with pytest.raises(ValueError, match="step_s"):
        steps_within_budget(10.0, 0.0, 3.0, 10, 500, 100, True)


@pytest.mark.parametrize("done,begin,steps,new_steps", [(2500, 1000, 6772, 7900), (5000, 1000, 6772, 6000),
                                                        (1000, 1000, 6772, 9000), (30, 4, 40, 31)])
def test_a_stretched_cosine_keeps_the_learning_rate_where_it_is(done, begin, steps, new_steps):
    """Moving the cosine's end from ``steps`` to ``new_steps`` with the start :func:`stretched_restart`
    leaves the rate of step ``done`` unchanged, and the new cosine still ends at 0 at ``new_steps``."""
    restart = stretched_restart(done, begin, steps, new_steps)

    def rate(step, start, end):
        return 0.5 * (1.0 + math.cos(math.pi * (step - start) / (end - start)))

    assert rate(done, restart, new_steps) == pytest.approx(rate(done, begin, steps), abs=1e-12)
    assert restart == begin if done == begin else (restart < begin) == (new_steps > steps)
    assert restart <= done
    floor = begin // 2  # e.g. the warm-up's end
    longest = longest_stretch(done, begin, steps, floor)
    if done > begin:  # the longest stretch starts its cosine at the floor, not before it
        assert stretched_restart(done, begin, steps, longest) >= floor > stretched_restart(done, begin, steps,
                                                                                           longest + 1)
    with pytest.raises(ValueError, match="begin <= done < steps"):
        stretched_restart(steps, begin, steps, new_steps)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return write_demos(tmp_path_factory.mktemp("budget") / "demos.hdf5", n=4)


BUDGETED = ("optim.steps=40", "optim.warmup_steps=4", "optim.schedule=cosine", "checkpoint.every=2")


def test_a_spent_budget_stops_after_the_warm_up_and_saves_the_decided_count(tmp_path, demos, capsys):
    out = tmp_path / "run"
    config = tiny_config(demos, out, *BUDGETED, "optim.minutes=0.0001")  # 6 ms: spent before the first step
    result = train(config)
    assert result.step == 5 and len(result.losses) == 5
    assert TrainConfig.from_dict(read_train_config(result.checkpoint)).optim.steps == 5
    assert "-> optim.steps=5 (configured at most 40" in capsys.readouterr().out
    assert config.optim.steps == 40  # the caller's config is not changed
    # interrupted after the decision (checkpoint 4 is written right after it: remove 5), then resumed with
    # the original config: the decided count holds
    for later in list_checkpoints(out):
        if int(later.name) > 4:
            shutil.rmtree(later)
    (out / "checkpoints" / "last").unlink()
    with pytest.raises(ConfigError, match=r"optim\.steps=40: the checkpoint's run has optim\.steps=5"):
        train(config, resume=True)  # the cap is not the run's step count ...
    again = train(keep_decided_steps(config), resume=True)  # ... the decided one is (what act3d benchmark does)
    assert again.step == 5 and again.losses == result.losses[4:]
    assert keep_decided_steps(config) is not config and config.optim.steps == 40
    # the decided run extends like any other (act3d train --resume --extend)
    longer = train(extend_run(resume_config(out, ["optim.steps=7"])), resume=True)
    assert longer.step == 7


def test_the_decision_comes_after_the_warm_up_or_a_tenth_of_the_steps():
    assert decision_step(100, 10_000) == 1000
    assert decision_step(500, 1000) == 500
    assert decision_step(4, 41) == 5


def test_an_ample_budget_runs_the_configured_steps_and_its_cosine_begins_at_the_decision(tmp_path, demos):
    overrides = (*BUDGETED, "optim.steps=30", "optim.warmup_steps=1", "optim.minutes=600")
    result = train(tiny_config(demos, tmp_path / "run", *overrides))
    assert result.step == 30
    saved = TrainConfig.from_dict(read_train_config(result.checkpoint))
    assert saved.optim.steps == 30 and saved.optim.restart_step == 3  # a tenth of 30, after the 1-step warm-up
    peak = saved.optim.lr
    assert [learning_rate(s, saved) for s in (1, 2, 3)] == [peak] * 3  # held until the decision
    assert learning_rate(15, saved) < 0.6 * peak and learning_rate(29, saved) < 0.01 * peak


@pytest.mark.parametrize("overrides,match", [
    (("optim.minutes=0",), r"optim\.minutes=0"),
    (("optim.minutes=-5",), r"optim\.minutes=-5"),
    (("optim.minutes=10", "optim.warmup_steps=0", "optim.steps=10"), r"optim\.minutes: .* at step 1 "),
    (("optim.minutes=10", "optim.warmup_steps=40", "optim.steps=40"), r"optim\.warmup_steps=40 .*optim\.steps=40"),
])
def test_bad_budgets_are_refused_naming_the_field(tmp_path, demos, overrides, match):
    with pytest.raises(ConfigError, match=match):
        tiny_config(demos, tmp_path / "run", *overrides).validate()


def test_two_processes_agree_on_the_decided_count(tmp_path, demos, capsys):
    """Each rank times itself; the slowest rank's timings decide for both, so both stop at the same step
    (a disagreement would hang or fail DDP's collective calls)."""
    from act3d.train.local_processes import train_in_processes

    config = tiny_config(demos, tmp_path / "run", *BUDGETED, "optim.minutes=0.0001")
    result = train_in_processes(config, 2)
    assert result.step == 5
    assert TrainConfig.from_dict(read_train_config(result.checkpoint)).optim.steps == 5


def test_steps_that_slow_down_after_the_decision_stop_at_the_deadline(tmp_path, demos, monkeypatch, capsys):
    """The decision (step 4) sees fast steps and plans all 40; then every step takes 25 s more on the budget's
    clock, so the 5-minute budget runs out before step 40: the run stops inside it, within about two of those
    steps of its end (what it keeps for them), and saves that step as its last, its config saying so."""
    import time
    import types

    import act3d.train.budget as budget_module
    import act3d.train.loop as loop_module

    late = [0.0]  # seconds the budget's clock is ahead of the real one
    ahead = types.SimpleNamespace(perf_counter=lambda: time.perf_counter() + late[0])
    monkeypatch.setattr(budget_module, "time", ahead)
    real_step = loop_module.train_step

    def slow_step(model, ddp, optimizer, batch, step, *rest):
        if step >= 4:
            late[0] += 25.0
        return real_step(model, ddp, optimizer, batch, step, *rest)

    monkeypatch.setattr(loop_module, "train_step", slow_step)
    started = time.perf_counter()
    result = train(tiny_config(demos, tmp_path / "run", *BUDGETED, "optim.minutes=5"))
    spent = ahead.perf_counter() - started  # on the budget's clock
    out = capsys.readouterr().out
    assert "-> optim.steps=40 (configured at most 40" in out  # planned in full at the decision
    assert f"reached at step {result.step} of 40" in out and result.step < 40
    assert 300.0 - 4 * 25.0 <= spent <= 300.0, spent  # inside the budget, and not long before its end
    assert len(result.losses) == result.step and int(result.checkpoint.name) == result.step
    assert TrainConfig.from_dict(read_train_config(result.checkpoint)).optim.steps == result.step


def test_steps_that_speed_up_after_the_decision_are_used_by_deciding_again(tmp_path, demos, monkeypatch, capsys):
    """Steps 3-4 take 25 s more on the budget's clock, so the decision (step 4) plans about 13 of 40 steps in the
    5-minute budget; after it the steps are fast, and the validation at step 5 decides again: more steps, with
    the cosine's start moved back so the learning rate goes on from where it was, inside the budget."""
    import time
    import types

    import act3d.train.budget as budget_module
    import act3d.train.loop as loop_module

    late = [0.0]  # seconds the budget's clock is ahead of the real one
    ahead = types.SimpleNamespace(perf_counter=lambda: time.perf_counter() + late[0])
    monkeypatch.setattr(budget_module, "time", ahead)
    real_step = loop_module.train_step

    def slow_then_fast(model, ddp, optimizer, batch, step, *rest):
        if step in (2, 3):  # the steps the decision times
            late[0] += 25.0
        return real_step(model, ddp, optimizer, batch, step, *rest)

    monkeypatch.setattr(loop_module, "train_step", slow_then_fast)
    started = time.perf_counter()
    overrides = (*BUDGETED, "optim.warmup_steps=1", "log.val_every=5", "data.val_fraction=0.25", "optim.minutes=5")
    result = train(tiny_config(demos, tmp_path / "run", *overrides))
    spent = ahead.perf_counter() - started  # on the budget's clock
    out = capsys.readouterr().out
    first = int(re.search(r"-> optim\.steps=(\d+) \(configured at most 40", out).group(1))
    assert 10 <= first <= 14, out  # about 9 more steps of 25 s fit in what the decision has left
    assert "decided again at step 5: " in out and f"optim.steps={first} -> " in out
    saved = TrainConfig.from_dict(read_train_config(result.checkpoint))
    assert first < result.step == saved.optim.steps <= 40 and saved.optim.restart_step < 4
    assert spent <= 300.0
    decided = copy.deepcopy(saved)
    decided.optim.steps, decided.optim.restart_step = first, 4  # the schedule of the first decision
    # the rate of step 5 is the first decision's (up to the start's rounding to a whole step), then decays to 0
    assert learning_rate(5, saved) == pytest.approx(learning_rate(5, decided), rel=0.05)
    assert learning_rate(result.step - 1, saved) < 0.01 * saved.optim.lr


def test_the_deadline_keeps_the_final_validation_and_two_of_the_last_steps_and_leaves_validations_out(monkeypatch):
    import types

    import act3d.train.budget as budget_module
    from act3d.train.budget import StepBudget

    clock = [0.0]
    monkeypatch.setattr(budget_module, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    budget = StepBudget(minutes=1.0, started=0.0, start=0, decide_at=10)  # 60 s; times steps 5-10
    for done in range(1, 11):
        clock[0] += 1.0
        budget.after_step(done)
    budget.exclude(5.0)  # the decision's validation
    clock[0] += 5.0
    total, timings = budget.decide(10, 5.0, 1000, 100, True, torch.device("cpu"), 1)
    # 15 s spent; 38 more steps of 1 s and the final 5 s validation fit the 58.2 s less the margin
    assert timings["step_s"] == pytest.approx(1.0) and total == 48 and 60 * (1 - MARGIN) == pytest.approx(58.2)
    with pytest.raises(RuntimeError, match="not decided"):
        StepBudget(1.0, 0.0, 0, 10).out_of_time(11, torch.device("cpu"), 1)
    clock[0] += 1.0
    assert not budget.out_of_time(11, torch.device("cpu"), 1)  # 16 s + a 5 s validation + 2 x 1 s < 60
    clock[0] += 20.0  # a 20 s validation, then a 1 s step: the step counts as 1 s
    budget.exclude(20.0)
    clock[0] += 1.0
    assert not budget.out_of_time(12, torch.device("cpu"), 1)  # 37 s + 5 + 2
    clock[0] += 10.0  # one 10 s step: the next two are reckoned at 10 s each
    assert budget.out_of_time(13, torch.device("cpu"), 1)  # 47 s + 5 + 2 x 10 >= 60
