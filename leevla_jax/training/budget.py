"""A wall-clock budget for train.py (config.BudgetConfig): how many steps fit.

The run trains a probe of `warmup_steps` steps first. Their learning rates are the linear
warm-up's, which does not depend on the step count, so a budgeted run that then chooses N steps
and resumes from the probe's checkpoint takes exactly the steps of a run started with
`--steps N` (same parameters, batches and keys; tests/test_train_cli.py). The choice is made
once, from measured times, and recorded in config.json: the run is reproducible from it, while
another machine's budget chooses another N.

The plan is not re-made when the machine slows down during the run (that would change the
schedule of steps already taken); instead the plan carries a deadline: training stops there,
with its checkpoint, even if planned steps remain, so that the final evaluation keeps at least
its floor of minutes. The floor is stretched by how much slower than the probe the recent steps
run (`BudgetPlan.stops`): the evaluation runs on the same slowed machine (session 25: steps
1.5x the probe's at the end of the run, the final evaluation 272 s against 184 s). A stopped
run is the `--steps N` run's state at the step it reached, and `train.py --resume RUN`
finishes its schedule.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from typing import Sequence


class BudgetError(ValueError):
    """The budget leaves no time to train past the probe."""


@dataclasses.dataclass(frozen=True)
class BudgetPlan:
    """The chosen step count and what it was computed from (seconds; config.json's
    "budget_plan")."""

    steps: int  # train.steps: the probe's steps + those that fit
    budget_s: float  # the whole run's budget
    elapsed_s: float  # since train.py started, at the end of the probe
    eval_reserve_s: float  # kept for the final evaluation
    compile_s: float  # the probe's first step less a typical step: the continuation's compile
    step_s: float  # median wall time of the probe's other steps
    probe_steps: int
    deadline_s: float  # since train.py started: training stops here at the probe's pace

    def stops(self, elapsed_s: float, recent_step_s: float) -> bool:
        """Whether training stops now, `elapsed_s` after train.py started: once the final
        evaluation's floor (budget_s - deadline_s), stretched by the pace `recent_step_s /
        step_s` (at least 1), no longer fits before the budget's end. At the probe's pace the
        deadline is deadline_s; at 1.5x the probe's step time a 4-minute floor becomes 6."""
        pace = max(1.0, recent_step_s / self.step_s) if self.step_s > 0 else 1.0
        return elapsed_s >= self.budget_s - (self.budget_s - self.deadline_s) * pace

    def to_json(self) -> dict:
        return {
            k: round(v, 3) if isinstance(v, float) else v
            for k, v in dataclasses.asdict(self).items()
        }


def recent_step_s(step_ends: Sequence[float], n: int = 100) -> float:
    """Median wall time of the last `n` steps, from the clock after each step [>= 2]."""
    tail = step_ends[-(n + 1) :]
    return statistics.median(b - a for a, b in zip(tail, tail[1:]))


def plan_steps(
    budget_s: float,
    elapsed_s: float,
    eval_reserve_s: float,
    probe_step_s: Sequence[float],
    eval_floor_s: float = 0.0,
) -> BudgetPlan:
    """The steps that fit: probe + floor((budget - elapsed - reserve - compile) / step), and the
    deadline budget - eval_floor_s (eval_floor_s <= eval_reserve_s: the evaluation's minimum).

    probe_step_s [P >= 2]: the wall time of each probe step, the first including the step's
    compile. The continuation after the probe compiles its step again (its schedule's length is
    a constant of the program), which the first step's excess over the median estimates.
    Raises BudgetError, with the figures, when not one step fits after the probe.
    """
    if len(probe_step_s) < 2:
        raise ValueError(f"plan_steps needs >= 2 probe step times, got {len(probe_step_s)}")
    if not 0 <= eval_floor_s <= eval_reserve_s:
        raise ValueError(
            f"eval_floor_s {eval_floor_s} must be in [0, eval_reserve_s {eval_reserve_s}]"
        )
    step_s = statistics.median(probe_step_s[1:])
    compile_s = max(probe_step_s[0] - step_s, 0.0)
    left_s = budget_s - elapsed_s - eval_reserve_s - compile_s
    fit = math.floor(left_s / step_s) if step_s > 0 else 0
    if fit < 1:
        raise BudgetError(
            f"the budget of {budget_s / 60:.1f} min leaves no time to train past the "
            f"{len(probe_step_s)}-step probe: {elapsed_s / 60:.1f} min gone, "
            f"{eval_reserve_s / 60:.1f} min kept for the final evaluation, a "
            f"{compile_s:.0f} s compile and {step_s:.3f} s a step"
        )
    return BudgetPlan(
        steps=len(probe_step_s) + fit,
        budget_s=budget_s,
        elapsed_s=elapsed_s,
        eval_reserve_s=eval_reserve_s,
        compile_s=compile_s,
        step_s=step_s,
        probe_steps=len(probe_step_s),
        deadline_s=budget_s - eval_floor_s,
    )
