"""Warm starts across receding-horizon ticks: a stateful `auto` solve that remembers its last
scalable solve (prices and plans) and hands it to the next one, shifted by the steps the clock
moved (read off the problems' start hours), so each tick starts where the last one ended."""

from __future__ import annotations

import math
from dataclasses import dataclass

from solver_core.problem import Problem
from solver_core.schedule import Schedule
from solver_core.solvers.scalable import WarmStart
from solver_core.solvers.select import solve_auto_state


def steps_between(before: Problem, after: Problem) -> int | None:
    """Whole steps from `before`'s start to `after`'s (start hours wrap at midnight), or None when
    the two do not share a step grid or `after` starts at or past `before`'s horizon (nothing of the
    old plan is left). A jump of whole days is not seen; the replayed plans are checked anyway."""
    if before.step_minutes != after.step_minutes:
        return None
    hours = math.fmod(after.start_hour - before.start_hour + 48.0, 24.0)
    steps = round(hours / after.step_hours)
    if abs(steps * after.step_hours - hours) > 1e-6 or steps >= before.horizon:
        return None
    return steps


@dataclass
class TickSolver:
    """`solve_auto` with memory: call it once per tick of one loop (the service's loop worker)."""

    state: WarmStart | None = None
    problem: Problem | None = None  # the one `state` was solved for

    def warm_start_for(self, problem: Problem) -> WarmStart | None:
        """The last state shifted to `problem`'s clock, or None (first tick, network changed, clock
        jumped past the last horizon)."""
        if self.state is None or self.problem is None or problem.network != self.problem.network:
            return None
        steps = steps_between(self.problem, problem)
        return None if steps is None else self.state.shifted(steps)

    def __call__(self, problem: Problem, time_limit: float) -> Schedule:
        warm = self.warm_start_for(problem)
        sched, state = solve_auto_state(problem, time_limit=time_limit, warm_start=warm)
        self.state, self.problem = state, problem
        return sched
