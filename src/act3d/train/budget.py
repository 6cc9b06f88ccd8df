"""A wall-clock training budget (``optim.minutes``): the step count that fits it.

With ``optim.minutes`` set, a run times itself and then sets ``optim.steps``. It decides at
:func:`decision_step`, the larger of ``optim.warmup_steps`` and a tenth of the configured ``optim.steps``;
until then the learning rate stays at ``optim.lr`` after the warm-up, and the cosine runs from there to the
decided count, so nothing before the decision depends on it. There it has timed the steps of the second half
of the way (validations in that stretch left out) and validates once to time a validation; it takes the
largest step count, up to the configured one, whose remaining steps and validations fit in what is left of
the budget, less a 3% margin. The clock starts when ``train`` is called, so building the feature cache and
loading the data count. Every rank uses the slowest rank's timings, so all agree. The decided count is saved
in the checkpoints' config: a run resumed after the decision keeps it; one resumed before it decides again,
timing from the resume.

The run also decides again at each regular validation after the decision (not the final one), from the
steps timed since the last decision (validations left out) and that validation's time: the host's speed varies
over a run (one ran 0.83 s per step up to step 1,000 and 0.67 s after it, and its budget, decided once, left 15 of
87 minutes unused). A new count moves the cosine's start (``restart_step``, :func:`stretched_restart`) so that
the learning rate of the next step stays where it is and the cosine from ``optim.lr`` now ends at 0 at the new
count: the rate neither jumps nor restarts; the count stays within the configured ``optim.steps`` and is never
stretched so far that the cosine would begin inside the warm-up.

After the decision the budget is also a deadline: a run whose steps slow down later (the host's speed varies)
stops at the first step where what is left of ``optim.minutes`` no longer holds the final validation (the
decision's validation time) and two more steps (each as long as the last one, or the decision's step time if
that is longer), on any rank; it validates, saves that step as its last
(``optim.steps`` in its config becomes that step) and says so. The cosine's remaining steps are skipped then; by
construction they are the run's last few percent, where the learning rate is near 0.

Why a tenth and not the warm-up: on the 2-core CPU the 8-task ``cpu-benchmark`` run's first 100 steps ran
at 15.4 samples/s and the rest at a median 14.1 (12-15 most of the time), so a decision at step 100 promised
8,566 steps in 87 minutes that took 92.6. Why the deadline: deciding at step 1,000 from 0.524 s per step, the
next run of it promised 8,489 steps in 87 minutes, and then its steps 6,500-8,489 ran at 10-13 samples/s
(0.6-0.75 s per step) with nothing else on the machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import torch
import torch.distributed as dist
from tqdm import tqdm

from act3d.train.config import TrainConfig
from act3d.train.distributed import DistContext
from act3d.train.optim import learning_rate

MARGIN = 0.03  # of the budget, kept for the rate's variation over the rest of a run
DECISION_FRACTION = 0.1  # of the configured optim.steps: where the run decides


def decision_step(warmup_steps: int, steps: int) -> int:
    """The step after which a budgeted run decides its step count (module docstring)."""
    return max(warmup_steps, math.ceil(DECISION_FRACTION * steps))


def validations_between(done: int, total: int, val_every: int, validating: bool) -> int:
    """How many validations run after step ``done`` up to ``total``: at each multiple of ``val_every``,
    and at ``total`` if it is not one (none without validation data)."""
    if not validating or total <= done:
        return 0
    return total // val_every - done // val_every + (1 if total % val_every else 0)


def steps_within_budget(remaining_s: float, step_s: float, val_s: float, done: int, cap: int, val_every: int,
                        validating: bool) -> int:
    """The largest total step count ``T`` in [done + 1, cap] with
    ``(T - done) * step_s + validations_between(done, T) * val_s <= remaining_s`` (``done + 1`` when none
    fits: the run stops as soon as it can). Seconds throughout."""
    if step_s <= 0:
        raise ValueError(f"step_s={step_s}: must be > 0")
    total = min(cap, done + max(1, int(remaining_s / step_s)))
    while total > done + 1 and (
        (total - done) * step_s + validations_between(done, total, val_every, validating) * val_s > remaining_s
    ):
        total -= 1
    return max(done + 1, total)


def stretched_restart(done: int, begin: int, steps: int, new_steps: int) -> float:
    """The cosine's start that keeps the learning rate of step ``done`` when its end moves from ``steps`` to
    ``new_steps``: the cosine from ``lr`` at ``begin`` to 0 at ``steps`` and the one from ``lr`` at the returned
    step to 0 at ``new_steps`` are at the same fraction of their way at ``done`` (``begin <= done < steps``,
    ``done < new_steps``; not rounded)."""
    if not begin <= done < min(steps, new_steps):
        raise ValueError(f"stretched_restart: needs begin <= done < steps and new_steps (begin={begin}, "
                         f"done={done}, steps={steps}, new_steps={new_steps})")
    f = (done - begin) / (steps - begin)
    return (done - f * new_steps) / (1.0 - f)


def longest_stretch(done: int, begin: int, steps: int, floor: int) -> float:
    """The largest new end whose :func:`stretched_restart` is not before ``floor`` (the warm-up's end); any end
    when the cosine has not begun yet (``done == begin``)."""
    f = (done - begin) / (steps - begin)
    return math.inf if f == 0 else int((done - floor * (1.0 - f)) / f)


class StepBudget:
    """Times a run and decides its step count (module docstring). ``started``: ``time.perf_counter()`` when
    ``train`` was called; ``start``: the run's first step; ``decide_at``: :func:`decision_step`."""

    def __init__(self, minutes: float, started: float, start: int, decide_at: int):
        self.seconds, self.started, self.decide_at = minutes * 60.0, started, decide_at
        self.timed_from = max(start, decide_at // 2)
        # (step, time) the step timing runs from: replaced at ``timed_from`` when the loop passes it, then at the
        # decision and at each deadline check
        self._mark = (start, time.perf_counter())
        self._excluded = 0.0  # seconds of validation since the mark (the decision's own included)
        # set by :meth:`decide`, for the deadline: the decision's validation and step times (seconds)
        self.val_s: float | None = None
        self.step_s: float | None = None
        # (step, time, validation seconds since) of the last decision, for :meth:`redecide`'s step timing
        self._window: tuple[int, float, float] | None = None
        self.cap = 0  # the configured optim.steps, set by :meth:`decide`

    def _seconds_per_step(self, now: float, done: int) -> float:
        """Seconds per step since the mark, validations passed to :meth:`exclude` left out."""
        mark_step, mark_time = self._mark
        return (now - mark_time - self._excluded) / max(1, done - mark_step)

    def _mark_at(self, done: int, now: float) -> None:
        self._mark, self._excluded = (done, now), 0.0

    def after_step(self, done: int) -> None:
        """Call after each step with the steps done; starts the step timing at ``timed_from``."""
        if done == self.timed_from:
            self._mark_at(done, time.perf_counter())

    def exclude(self, seconds: float) -> None:
        """Leave ``seconds`` (a validation) out of the step timing (the decision's, then the deadline's)."""
        self._excluded += seconds
        if self._window is not None:
            step, at, excluded = self._window
            self._window = (step, at, excluded + seconds)

    def _fit(self, now: float, done: int, step_s: float, val_s: float, cap: int, val_every: int, validating: bool,
             device: torch.device, world: int) -> tuple[int, dict[str, float]]:
        """The largest total step count that fits the rest of the budget (less the margin) at this rank's
        ``step_s`` and ``val_s`` (seconds) or a slower rank's, at most ``cap``, and the timings behind it."""
        timings = torch.tensor([step_s, val_s, now - self.started], dtype=torch.float64, device=device)
        if world > 1:
            dist.all_reduce(timings, op=dist.ReduceOp.MAX)
        step_s, val_s, elapsed = timings.tolist()
        remaining = self.seconds * (1.0 - MARGIN) - elapsed
        total = steps_within_budget(remaining, step_s, val_s, done, cap, val_every, validating)
        self.val_s, self.step_s = (val_s if validating else 0.0), step_s
        self._window = (done, now, 0.0)
        return total, {"step_s": step_s, "val_s": val_s, "elapsed_s": elapsed, "remaining_s": remaining}

    def decide(self, done: int, val_s: float, cap: int, val_every: int, validating: bool,
               device: torch.device, world: int) -> tuple[int, dict[str, float]]:
        """At ``done == decide_at``, after the validation there that took ``val_s`` seconds (and was passed to
        :meth:`exclude`): the total step count, and the timings behind it (seconds; the slowest rank's)."""
        now = time.perf_counter()
        step_s = self._seconds_per_step(now, done)
        self._mark_at(done, now)
        self.cap = cap
        return self._fit(now, done, step_s, val_s, cap, val_every, validating, device, world)

    def redecide(self, done: int, val_s: float, val_every: int, device: torch.device,
                 world: int) -> tuple[int, dict[str, float]]:
        """At a regular validation after :meth:`decide` (that took ``val_s`` seconds and was passed to
        :meth:`exclude`): the total step count that fits the rest of the budget at the steps' speed since the
        last decision, at most the decision's ``cap``, and the timings behind it (seconds; the slowest rank's).
        The caller bounds it further (:func:`longest_stretch`) and moves the cosine (:func:`stretched_restart`)."""
        if self._window is None:
            raise RuntimeError("StepBudget.redecide: the budget has not decided yet")
        now = time.perf_counter()
        step, at, excluded = self._window
        step_s = (now - at - excluded) / max(1, done - step)
        return self._fit(now, done, step_s, val_s, self.cap, val_every, True, device, world)

    def out_of_time(self, done: int, device: torch.device, world: int) -> bool:
        """Call after each step past :meth:`decide` with the steps done: whether what is left of the budget no
        longer holds the final validation and two steps (each as long as the slower of the decision's step time
        and the last step's, validations passed to :meth:`exclude` left out) on some rank; every rank gets the
        same answer."""
        if self.step_s is None:
            raise RuntimeError("StepBudget.out_of_time: the budget has not decided yet")
        now = time.perf_counter()
        step_s = max(self.step_s, self._seconds_per_step(now, done))
        self._mark_at(done, now)
        need = torch.tensor([now - self.started + self.val_s + 2 * step_s], dtype=torch.float64, device=device)
        if world > 1:
            dist.all_reduce(need, op=dist.ReduceOp.MAX)
        return float(need[0]) >= self.seconds


def begin_budget(config: TrainConfig) -> None:
    """A new run with ``optim.minutes``: its cosine begins where the budget decides (``optim.restart_step``)."""
    o = config.optim
    if o.minutes is not None:
        o.restart_step = max(o.restart_step, decision_step(o.warmup_steps, o.steps))


class RunSteps:
    """How many steps the run takes, step by step: ``optim.steps`` as configured, or with ``optim.minutes`` (and
    the decision still ahead at ``start``) the count that the budget decides, decides again and cuts at its
    deadline (module docstring). Each change is written into ``config.optim`` (so checkpoints save it) and
    printed on the main rank. The loop makes one call per step, :meth:`after_step`; :attr:`total` is the count.
    ``validating``: the run has validation data."""

    def __init__(self, config: TrainConfig, d: DistContext, started: float, start: int, validating: bool):
        self.config, self.d, self.validating = config, d, validating
        self.total = config.optim.steps
        o = config.optim
        decided = o.minutes is None or start >= o.restart_step
        self.clock = None if decided else StepBudget(o.minutes, started, start, o.restart_step)

    def after_step(self, done: int, validate: Callable[[int, int, bool], float]) -> int:
        """After step ``done``: ``validate(done, total, force)`` runs the validation when it is due at ``done`` of
        ``total`` steps (or ``force``) and returns its seconds (0 when none ran); the budget times it, decides
        there, decides again after a regular validation, or stops the run at its deadline. Returns the count."""
        clock, d = self.clock, self.d
        if clock is None:
            validate(done, self.total, False)
            return self.total
        deciding = done == clock.decide_at  # the budget also times a validation here
        clock.after_step(done)
        if clock.decide_at < done < self.total and clock.out_of_time(done, d.device, d.world):
            self._stop_at_deadline(done)
        val_s = validate(done, self.total, deciding)
        clock.exclude(val_s)
        if deciding:
            self._decide(done, val_s)
        elif val_s > 0 and clock.decide_at < done < self.total:
            self._redecide(done, val_s)
        return self.total

    def _decide(self, done: int, val_s: float) -> None:
        """At the decision step, after its validation (``val_s`` seconds): the step count that fits."""
        o, cap = self.config.optim, self.config.optim.steps
        total, timings = self.clock.decide(done, val_s, cap, self.config.log.val_every, self.validating,
                                           self.d.device, self.d.world)
        o.steps = self.total = total
        if self.d.main:
            tqdm.write(f"act3d train: budget optim.minutes={o.minutes:g}: {timings['elapsed_s']:.0f} s spent "
                       f"by step {done}, {timings['step_s']:.3f} s per step, {timings['val_s']:.0f} s per validation "
                       f"-> optim.steps={total} (configured at most {cap}; {MARGIN:.0%} of the budget kept as margin)")

    def _redecide(self, done: int, val_s: float) -> None:
        """At a regular validation after the decision (``val_s`` seconds): the count again, with the cosine's start
        moved so that the learning rate goes on from where it is."""
        o = self.config.optim
        old_total, lr = o.steps, learning_rate(done, self.config)
        total, timings = self.clock.redecide(done, val_s, self.config.log.val_every, self.d.device, self.d.world)
        if o.schedule == "cosine":
            begin = max(o.warmup_steps, o.restart_step)
            # never stretched so far that the cosine would begin inside the warm-up (the current count always fits)
            total = max(done + 1, min(total, max(o.steps, longest_stretch(done, begin, o.steps, o.warmup_steps))))
            if total != old_total:
                o.restart_step = max(o.warmup_steps, round(stretched_restart(done, begin, o.steps, total)))
        o.steps = self.total = total
        if self.d.main and total != old_total:
            tqdm.write(f"act3d train: budget optim.minutes={o.minutes:g} decided again at step {done}: "
                       f"{timings['step_s']:.3f} s per step since the last decision, {timings['val_s']:.0f} s per "
                       f"validation, {timings['elapsed_s']:.0f} s spent -> optim.steps={old_total} -> {total}, the "
                       f"learning rate going on from {lr:.2e} (its cosine now from step {o.restart_step})")

    def _stop_at_deadline(self, done: int) -> None:
        """The budget ran out at step ``done``: it becomes the last step."""
        lr = learning_rate(done - 1, self.config)  # the last step's, on the decided schedule
        planned = self.total
        self.config.optim.steps = self.total = done
        if self.d.main:
            tqdm.write(f"act3d train: budget optim.minutes={self.config.optim.minutes:g} reached at step {done} of "
                       f"{planned} (the steps ran slower than at the decision): stopping there, with the learning "
                       f"rate at {lr:.2e}")
