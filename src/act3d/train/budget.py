"""A wall-clock training budget (``optim.minutes``): the step count that fits it.

With ``optim.minutes`` set, a run times its own warm-up and sets ``optim.steps`` before the learning rate
depends on it. At step ``optim.warmup_steps`` (where the cosine begins) it has measured the seconds per
step over the second half of the warm-up and validates once to time a validation; it then takes the
largest step count, up to the configured ``optim.steps``, whose remaining steps and validations fit in what
is left of the budget, less a 3% margin. The clock starts when ``train`` is called, so building the
feature cache and loading the data count. Every rank uses the slowest rank's timings, so all agree. The
decided count is saved in the checkpoints' config: a run resumed after the decision keeps it; one resumed
before it decides again, timing from the resume.
"""

from __future__ import annotations

import time

import torch
import torch.distributed as dist

MARGIN = 0.03  # of the budget, kept for the rate's variation over a run (measured: 13-15 samples/s in one run)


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


class StepBudget:
    """Times a run's warm-up and decides its step count (module docstring). ``started``: ``time.perf_counter()``
    when ``train`` was called; ``start``: the run's first step; ``decide_at``: ``optim.warmup_steps``."""

    def __init__(self, minutes: float, started: float, start: int, decide_at: int):
        self.seconds, self.started, self.decide_at = minutes * 60.0, started, decide_at
        self.timed_from = max(start, decide_at // 2)
        self._mark = (start, time.perf_counter())  # replaced at ``timed_from`` when the loop passes it

    def after_step(self, done: int) -> None:
        """Call after each step with the steps done; starts the step timing at ``timed_from``."""
        if done == self.timed_from:
            self._mark = (done, time.perf_counter())

    def decide(self, done: int, val_s: float, cap: int, val_every: int, validating: bool,
               device: torch.device, world: int) -> tuple[int, dict[str, float]]:
        """At ``done == decide_at``, after the timing validation that took ``val_s`` seconds: the total step
        count, and the timings behind it (seconds; the slowest rank's)."""
        now = time.perf_counter()
        mark_step, mark_time = self._mark
        steps_timed = done - mark_step
        timings = torch.tensor([(now - mark_time - val_s) / max(1, steps_timed), val_s, now - self.started],
                               dtype=torch.float64, device=device)
        if world > 1:
            dist.all_reduce(timings, op=dist.ReduceOp.MAX)
        step_s, val_s, elapsed = timings.tolist()
        remaining = self.seconds * (1.0 - MARGIN) - elapsed
        total = steps_within_budget(remaining, step_s, val_s, done, cap, val_every, validating)
        return total, {"step_s": step_s, "val_s": val_s, "elapsed_s": elapsed, "remaining_s": remaining}
