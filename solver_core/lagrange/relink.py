"""Path relinking: the best choice, car by car, between two plans within capacity (one MIP over all
cars, two plans each).

The local search from the selfish plan converges to a local optimum that its moves cannot leave: at
1000 Irish cars (seed 1) 40.2k, where the best choice among column generation's plans is 39.02k (its
waiting 1481 against 2825: many cars charging in shorter sessions at more stations, which no re-plan
of a few cars against the others fixed finds). A second plan from another start, the capacity walk
along the stronger price iterations' slices searched for a while, is no cheaper, but the two
combine: the MIP over every car's two plans (`poolmip.choose_plans` over all cars; the coupling
exact: congestion segments, station deviation, chargers) closes at the root or nearly in 0.3-1.5 s,
where one over the price iterations' plans (which exceed capacity together) finds little in 10 s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from solver_core.lagrange.core import Engine, SimResult
from solver_core.lagrange.improve import evaluate
from solver_core.lagrange.poolmip import PlanPool, choose_plans, row_fingerprints


@dataclass
class Relinked:
    """What one relinking did: the two plans' costs and the chosen combination's (None: no choice
    found in time, or none cheaper than both plans)."""

    current: float
    partner: float
    chosen: float | None
    seconds: float = 0.0  # the choice's own time (its MIP's model and solve)
    cars: int = 0  # the cars whose two plans differ, which choose
    apart: bool = False  # no choice made: the plans' costs too far apart, the cheaper kept

    def describe(self) -> str:
        """One line for the schedule's notes."""
        head = f"relinking with a second plan ({self.partner:.2f}, the search's {self.current:.2f}): "
        if self.apart:
            return head + "too far apart to choose between, the cheaper kept"
        return head + ("no cheaper choice" if self.chosen is None else f"{self.chosen:.2f}") + (
            f" ({self.cars} cars chose in {self.seconds:.2f} s)")


def choose_between(eng: Engine, cur: SimResult, rows: np.ndarray, partner: np.ndarray, deadline: float
                   ) -> tuple[SimResult, Relinked]:
    """The cheapest of `rows` (cost and counts `cur`), `partner` (decision rows of every car, within
    capacity too) and the best plan made of each car's plan in one or the other, as HiGHS finds it by
    `deadline` (perf_counter seconds) from the choice of `rows` (taken only within every station's
    chargers, which the MIP's rows hold); and a summary. Only the cars whose two plans differ choose."""
    started = time.perf_counter()
    cars = np.arange(eng.n_cars)
    other = evaluate(eng, partner, cars)
    differ = differing_cars(eng.n_cars, rows, partner)
    pool = PlanPool(eng)
    pool.add(partner[np.isin(partner[:, 0], differ)])
    choice = choose_plans(eng, cur, rows, differ, pool, np.inf, deadline) if differ.size else None
    summary = Relinked(cur.cost, other.cost, None, time.perf_counter() - started, int(differ.size))
    best = other if other.cost < cur.cost and within_capacity(eng, other) else cur
    if choice is not None:
        found = evaluate(eng, choice.rows, cars)
        if found.cost < best.cost - 1e-9 * max(1.0, abs(best.cost)) and within_capacity(eng, found):
            summary.chosen = found.cost
            best = found
    return best, summary


def within_capacity(eng: Engine, plan: SimResult) -> bool:
    """Whether no station has more cars charging than chargers at any step in `plan`."""
    return bool((plan.U - eng.S_all[:, None]).max(initial=0) <= 0)


def differing_cars(n_cars: int, rows: np.ndarray, other: np.ndarray) -> np.ndarray:
    """The cars (sorted) whose decision rows differ between two plans of `n_cars` cars."""
    prints = []
    for plan in (rows, other):
        cars, fp = row_fingerprints(plan[np.argsort(plan[:, 0], kind="stable")])
        full = np.zeros(n_cars, dtype=np.uint64)  # a car without rows: 0
        full[cars] = fp
        prints.append(full)
    return np.flatnonzero(prints[0] != prints[1])
