"""The bundle method's primal: each car's plan weighted by the cuts its trial point rests on, rounded.

At a proximal bundle step the next prices come from a convex combination of the cuts (`bundle`); the
same weights over the iterations' best responses are an approximate solution of the relaxation's
primal (the master LP of column generation), and where the dual has converged it is nearly within
capacity. Rounded, each car taking the plan that carries the most of that weight, it is a plan that
coordinates the cars as the prices do: at 2000 Sioux Falls cars, after 151 stronger iterations (the
bound at 96950), 112 plug-steps over capacity at a cost of 96477; the lightest of the plans on each
full plug-step dropped (95 cars) and walked again within capacity along the slices at the best prices
gives 98979, where the walk of every car at those prices (`waited.capacity_walk`) gives 99754, and
the local search from each for 2 s 98430 against 99110 (docs/scalable.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from solver_core.lagrange.core import K_CHARGE, Engine
from solver_core.lagrange.improve import evaluate, moves_by_car
from solver_core.lagrange.poolmip import row_fingerprints
from solver_core.lagrange.waited import capacity_walk, walk_at, walk_waited


@dataclass
class CutPlans:
    """Every car's best response of each stronger iteration whose cut the bundle still holds (decision
    rows sorted by car, as int32), and the cut weights of its last step (iteration number, weight)."""

    rows: dict[int, np.ndarray] = field(default_factory=dict)
    weights: list[tuple[int, float]] = field(default_factory=list)

    def record(self, iteration: int, rows: np.ndarray) -> None:
        """The best responses of `iteration` (the cut the bundle adds next is numbered so)."""
        self.rows[iteration] = rows[np.argsort(rows[:, 0], kind="stable")].astype(np.int32)

    def weigh(self, weights: list[tuple[int, float]], held: list[int]) -> None:
        """The last step's cut weights; the plans of cuts the bundle no longer holds (`held`) dropped."""
        self.weights = [(i, w) for i, w in weights if i in self.rows]
        keep = set(held)
        for i in [i for i in self.rows if i not in keep]:
            del self.rows[i]


def heaviest_plans(n_cars: int, plans: CutPlans) -> tuple[np.ndarray, np.ndarray]:
    """(decision rows, weight) of each car's plan that carries the most cut weight, identical plans of
    a car (the same rows) adding up; the weights are shares of the total. A car none of the weighted
    plans covers gets weight 0 and no rows."""
    cars, prints, weight, source = [], [], [], []
    total = sum(w for _, w in plans.weights)
    for i, w in plans.weights:
        c, p = row_fingerprints(plans.rows[i])
        cars.append(c)
        prints.append(p)
        weight.append(np.full(c.size, w / total))
        source.append(np.full(c.size, i))
    if not cars:
        return np.zeros((0, 6), dtype=np.int64), np.zeros(n_cars)
    car, fp, wt, src = (np.concatenate(a) for a in (cars, prints, weight, source))
    # the weight of each (car, plan), then per car the heaviest (ties: the latest iteration's)
    order = np.lexsort((fp, car))
    car, fp, wt, src = car[order], fp[order], wt[order], src[order]
    first = np.flatnonzero(np.r_[True, (car[1:] != car[:-1]) | (fp[1:] != fp[:-1])])
    summed = np.add.reduceat(wt, first)
    latest = np.maximum.reduceat(src, first)
    kcar = car[first]
    pick = np.lexsort((latest, summed, kcar))  # per car the last of its plans in this order is the heaviest
    last = pick[np.r_[kcar[pick][1:] != kcar[pick][:-1], True]]
    share = np.zeros(n_cars)
    share[kcar[last]] = summed[last]
    parts = []
    for i in np.unique(latest[last]).tolist():
        mine = kcar[last][latest[last] == i]
        rows = plans.rows[i]
        parts.append(rows[np.isin(rows[:, 0], mine)])
    rows = np.concatenate(parts).astype(np.int64)
    return rows[np.argsort(rows[:, 0], kind="stable")], share


def heaviest_moves(n_cars: int, plans: CutPlans) -> list[list[tuple[int, int]]] | None:
    """Each car's moves [(kind, argument)] along its heaviest plan (`heaviest_plans`), in step order,
    waits included, to be played out with first-come-first-served queues (`selfish.play_fcfs`): a car
    that finds its station full queues there, then goes on with its plan; a car none of the weighted
    plans covers takes its plan of the newest cut held. None where no cut weights are held."""
    if not plans.weights:
        return None
    rows, _ = heaviest_plans(n_cars, plans)
    newest = plans.rows[max(plans.rows)]
    missing = np.setdiff1d(np.arange(n_cars), np.unique(rows[:, 0]))
    rows = np.concatenate([rows, newest[np.isin(newest[:, 0], missing)].astype(np.int64)])
    return [[(kind, arg) for _, kind, arg in car] for car in moves_by_car(n_cars, rows)]


def over_capacity_cars(eng: Engine, rows: np.ndarray, share: np.ndarray) -> np.ndarray:
    """The cars to take out of `rows` so that no station exceeds its chargers: at each plug-step over
    capacity, as many of the cars charging there as it is over, those whose plans carry the least
    weight (`share`) first, counting the cars already taken out at another plug-step."""
    cars = np.arange(eng.n_cars)
    over = evaluate(eng, rows, cars, cost=False).U - eng.S_all[:, None]
    charging = rows[rows[:, 2] == K_CHARGE]
    row_of = eng.st_row[charging[:, 4]]
    out: set[int] = set()
    for s, k in zip(*np.nonzero(over > 0), strict=True):
        here = np.unique(charging[(row_of == s) & (charging[:, 1] == k), 0])
        left = [c for c in here.tolist() if c not in out]
        need = int(over[s, k]) - (here.size - len(left))
        out.update(sorted(left, key=lambda c: share[c])[:max(0, need)])
    return np.array(sorted(out), dtype=np.int64)


def rounded_within_capacity(eng: Engine, plans: CutPlans, stacks: list[np.ndarray]) -> np.ndarray | None:
    """Decision rows of every car within capacity: each car's heaviest plan (`heaviest_plans`), the
    cars over capacity and those with no weighted plan taken out (`over_capacity_cars`) and walked
    again, in order of their start step, along the waited-steps slices `stacks` at the engine's
    prices, charging only where the others leave a plug. None where no cut weights are held."""
    if not plans.weights:
        return None
    rows, share = heaviest_plans(eng.n_cars, plans)
    uncovered = np.setdiff1d(np.arange(eng.n_cars), np.unique(rows[:, 0]))
    out = np.union1d(over_capacity_cars(eng, rows, share), uncovered)
    kept = rows[~np.isin(rows[:, 0], out)]
    stay = np.setdiff1d(np.arange(eng.n_cars), out)
    used = evaluate(eng, kept, stay, cost=False).U.astype(np.int64)
    dc, lam_ch = eng.drive_costs(eng.mu), eng.charge_prices()
    walked = [walk_waited(eng, c, stacks[eng.block_of[c]], used, dc, lam_ch)
              for c in out[np.argsort(eng.start_step[out], kind="stable")].tolist()]
    return np.concatenate([kept, *walked])


def rounded_within_capacity_at(eng: Engine, stacks: list[np.ndarray], prices: tuple[np.ndarray, np.ndarray],
                               plans: CutPlans) -> np.ndarray:
    """`rounded_within_capacity` along slices at the prices (mu, lam) `prices` (`waited.walk_at`: into
    `stacks`, the engine's prices kept); where no cut weights are held, every car walked within
    capacity along them (`waited.capacity_walk`)."""

    def rounded(eng: Engine, stacks: list[np.ndarray]) -> np.ndarray:
        rows = rounded_within_capacity(eng, plans, stacks)
        return capacity_walk(eng, stacks) if rows is None else rows

    return walk_at(eng, stacks, prices, rounded)
