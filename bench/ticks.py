"""The benchmarks' next RHC tick: the problem one step on, with 2 % more cars (new ids), as
`bench/scale.py`'s warm-start measurement and `bench/warm_bound.py` use it."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from solver_core.problem import Problem
from solver_core.rhc import advance
from solver_core.schedule import Schedule


def next_tick(generator: Callable[[int, int], Problem], problem: Problem, schedule: Schedule, n_cars: int,
              seed: int) -> Problem:
    """`problem` advanced one step along `schedule` (`rhc.advance`), with max(1, n_cars // 50) cars of
    `generator` (seed + 7919) added under ids prefixed "new-"."""
    ahead = advance(problem, schedule, 1)
    extra = generator(max(1, n_cars // 50), seed + 7919).cars
    new = tuple(dataclasses.replace(c, id=f"new-{c.id}") for c in extra)
    return dataclasses.replace(ahead, cars=tuple(ahead.cars) + new)
