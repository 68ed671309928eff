"""True cost of a set of decisions, and a local search that re-plans one group of cars at a time.

A plan is the decision rows of a simulation (car, k, kind, arg, node, level; `SimResult.decisions`).
`evaluate` prices them exactly as `Engine.simulate` does. `improve` takes each (vehicle, destination)
group in turn, removes its cars, and re-plans them by one small backward pass against the other
cars' real marginal costs (congestion w(2v+1) per step, the station deviation increment, no plug
where the others fill the station) and a forward walk that keeps every station within capacity; the
new plans replace the old ones only if the true aggregate cost falls, so the result is never worse.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from solver_core.lagrange.core import INF, K_CHARGE, K_DRIVE, K_END, K_WAIT, Engine, SimResult
from solver_core.lagrange.kernels import evaluate_rows


def plan_rows(sim: SimResult) -> np.ndarray:
    """The decisions of `sim` as one (m, 6) int array."""
    if not sim.decisions:
        return np.zeros((0, 6), dtype=np.int64)
    return np.stack([np.concatenate([d[i] for d in sim.decisions]) for i in range(6)], axis=1).astype(np.int64)


def moves_by_car(n_cars: int, rows: np.ndarray) -> list[list[tuple[int, int, int]]]:
    """Each car's moves (step, kind, argument) in decision `rows`, in step order: its drives, charges
    and waits (arrivals and ends left out), as `selfish.play_fcfs` plays moves and a warm start keeps
    them."""
    rows = rows[np.isin(rows[:, 2], (K_DRIVE, K_CHARGE, K_WAIT))]
    rows = rows[np.lexsort((rows[:, 1], rows[:, 0]))]
    cuts = np.searchsorted(rows[:, 0], np.arange(n_cars + 1))
    steps = rows[:, 1:4].tolist()
    return [[(k, kind, arg) for k, kind, arg in steps[cuts[c]: cuts[c + 1]]] for c in range(n_cars)]


def evaluate(eng: Engine, rows: np.ndarray, cars: np.ndarray, *, reference: bool = False,
             cost: bool = True) -> SimResult:
    """Separable cost, edge and station counts, and waiting of `cars` under the decision `rows` (theirs
    only); `cost` is the aggregate objective when `cars` are all the cars (NaN without `cost`, as
    `Engine.simulate`: for a batch's part, which only `combined` prices, 45 us a call at 2000 cars). An
    engine of one vehicle type is evaluated by the compiled `kernels.evaluate_rows` (`reference`: by
    numpy, its cross-check; the same values bit for bit)."""
    if not reference and len(eng.blocks) == 1:
        blk = eng.blocks[0]
        sep, counts, U, W = evaluate_rows(rows, cars, eng.n_cars, eng.H, eng.tau, eng.head, eng.drive_costs(None),
                                          blk.cons, blk.vctg, eng.group_of, blk.cc, eng.ch_row, eng.st_row,
                                          eng.st_all.size, eng.entry_edge, eng.entry_steps, eng.start_node,
                                          eng.start_level, float(eng.vot), float(eng.du))
        return _result(eng, rows, sep, counts.astype(float), U, W, cost)
    H, n = eng.H, eng.n_cars
    car, k, kind, arg, node, level = rows.T
    sep = np.zeros(n)
    dv = np.zeros((eng.E, H + 1))
    U = np.zeros((eng.st_all.size, H), dtype=np.int64)
    eng.book_entries(cars, sep, dv)
    d = kind == K_DRIVE
    c, e, kk = car[d], arg[d], k[d]
    np.add.at(sep, c, eng.drive_costs(None)[e, kk])
    np.add.at(dv, (e, kk), 1)
    np.add.at(dv, (e, np.minimum(kk + eng.tau[e], H)), -1)
    past = kk + eng.tau[e] > H
    cons = np.zeros(c.size, dtype=np.int64)
    for b, blk in enumerate(eng.blocks):
        sel = eng.block_of[c] == b
        cons[sel] = blk.cons[e[sel]]
    np.add.at(sep, c[past], eng.terminal_values(c[past], eng.head[e[past]], (level[d] - cons)[past]))
    ch = kind == K_CHARGE
    c, nn, kk, dd = car[ch], node[ch], k[ch], arg[ch]
    for b, blk in enumerate(eng.blocks):
        sel = eng.block_of[c] == b
        np.add.at(sep, c[sel], blk.cc[eng.ch_row[nn[sel]], kk[sel], dd[sel]])
    np.add.at(U, (eng.st_row[nn], kk), 1)
    end = kind == K_END
    np.add.at(sep, car[end], eng.terminal_values(car[end], node[end], level[end]))
    W = np.bincount(car[kind == K_WAIT], minlength=n).astype(np.int64)
    return _result(eng, rows, sep, np.cumsum(dv, axis=1)[:, :H], U, W, cost)


def _result(eng: Engine, rows: np.ndarray, sep: np.ndarray, v: np.ndarray, U: np.ndarray, W: np.ndarray,
            cost: bool) -> SimResult:
    """`evaluate`'s result from its counts, priced when `cost`."""
    res = SimResult(sep=sep, v=v, U=U, W=W, cost=np.nan, decisions=[tuple(rows.T.copy())])
    if cost:
        res.cost = eng.aggregate_cost(res)
    return res


@dataclass
class StepClock:
    """The seconds the last step of a search (a group re-plan, a ruin-and-recreate move) took, kept
    across calls, so that a call's first step is judged by it as its later ones are: each call had
    started its first step whatever the time left, and at 1000 Chicago-Sketch cars the search child's
    last calls went on starting steps after its first sweeps had ended 0.02-0.04 s before its
    deadline; a ruin-and-recreate move begun 0.017 s before it ran past the parent's wait, and the
    child was killed (its last posted plan taken, its counts lost) in 5 of 6 solves."""

    last: float = 0.0

    def fits(self, deadline: float) -> bool:
        """Whether a step started now would end by `deadline`, judged by the last one's time."""
        return time.perf_counter() + self.last < deadline


def never(plan: SimResult) -> bool:
    """The stop rule that never stops a search early."""
    return False


#: Memory the groups' own engines may keep between sweeps (each holds a value tensor of the whole
#: network; rebuilding one costs about a millisecond, 10 MB each on Chicago-Sketch).
SUB_ENGINE_BYTES = 256e6


#: The re-plans price a waiting step at its true increment w(2W+1) as if the car had already waited
#: this many steps more than it has: the mean increment of its next 2 * WAIT_AHEAD + 1 waits, where
#: the increment of the next one alone (and the first one's, which the search tried too) priced long
#: waits far below their cost, and the re-plans proposed them only to be refused. From the selfish
#: start at 1000 cars, 4 s of sweeps alone, seeds 1-3 (one run each): Irish 40.2k / 39.3k / 39.9k
#: with 6 (40.2-40.3k / 39.2-39.4k / 39.7-40.0k with 4, 8 or 12), against 41.2k / 40.5k / 40.9k at
#: about 3.5 s and 40.65k / 39.61k for seeds 1-2 after 20-25 s before (40.14k / 38.87k after 30 s
#: with the price at 4 more); Sioux Falls seeds 1-2 40.63k / 40.92k against 41.06k / 41.36-41.44k;
#: Chicago-Sketch 27.51-27.54k / 27.47-27.49k against 27.65k / 27.61k. `bench/search.py` compares values
#: (docs/scalable.md gives its table).
WAIT_AHEAD = 6


def _wait_price(eng: Engine, waited: np.ndarray) -> float:
    """The waiting price of a batch of cars that have waited `waited` steps: the true increment
    w(2W+1) at WAIT_AHEAD steps more, averaged over the cars."""
    return eng.w_wait * (1.0 + 2.0 * (float(waited.mean()) + WAIT_AHEAD))


@dataclass
class _Group:
    cars: np.ndarray  # indices in the main engine

    @property
    def key(self) -> tuple[int, ...]:
        """The group's cars, as the key of its own engine among those kept (`improve`'s `engines`)."""
        return tuple(self.cars.tolist())


def _groups(eng: Engine, batch: int, W: np.ndarray) -> list[_Group]:
    """Cars of one (vehicle, destination) group, in batches of at most `batch` cars of similar waiting
    `W` (so one waiting price fits the batch)."""
    keys = eng.block_of * (1 + int(eng.group_of.max(initial=0))) + eng.group_of
    out = []
    for key in np.unique(keys):
        cars = np.flatnonzero(keys == key)
        cars = cars[np.argsort(W[cars], kind="stable")]
        out += [_Group(np.sort(part)) for part in np.array_split(cars, -(-cars.size // batch))]
    return out


def at_stations(eng: Engine, rows: np.ndarray) -> np.ndarray:
    """Which decision `rows` charge or wait at a station (the rows that hold or queue for a plug)."""
    return np.isin(rows[:, 2], (K_CHARGE, K_WAIT)) & (eng.st_row[rows[:, 4]] >= 0)


def _station_groups(eng: Engine, rows: np.ndarray, batch: int) -> list[_Group]:
    """Cars that charge or wait at one station, in the order they first do, in batches of at most
    `batch`: re-planned together they trade plugs and queue places across destinations, which the
    destination batches cannot (Irish 1000 cars: 41.23k, where those had converged, to 40.88k)."""
    at = at_stations(eng, rows)
    out = []
    for st in np.unique(rows[at, 4]).tolist():
        sel = at & (rows[:, 4] == st)
        car, k = rows[sel, 0], rows[sel, 1]
        order = np.lexsort((car, k))  # by step, then car
        cars = car[order][np.sort(np.unique(car[order], return_index=True)[1])]  # first step at st
        out += [_Group(np.sort(cars[i: i + batch])) for i in range(0, cars.size, batch)]
    return out


def others_of(cur: SimResult, own: SimResult) -> SimResult:
    """Counts and costs of the plan `cur` without the cars whose part is `own`."""
    return SimResult(sep=cur.sep - own.sep, v=cur.v - own.v, U=cur.U - own.U, W=cur.W - own.W, cost=0.0,
                     decisions=[])


def combined(eng: Engine, others: SimResult, new: SimResult) -> SimResult:
    """`others` with the re-planned cars' part `new` added back, priced."""
    res = SimResult(sep=others.sep + new.sep, v=others.v + new.v, U=others.U + new.U, W=others.W + new.W,
                    cost=0.0, decisions=[])
    res.cost = eng.aggregate_cost(res)
    return res


def set_marginal_prices(eng: Engine, sub: Engine, others: SimResult) -> None:
    """Prices of `sub` (an engine over a few cars) at the others' true marginal costs: congestion
    w(2v+1) per driving step, the station deviation increment, no plug where the others fill it."""
    sub.mu = eng.w_cong * (2.0 * others.v + 1.0)
    if eng.st_all.size:
        target = eng.rho * eng.S_all[:, None]
        sub.lam = eng.C * (np.abs(others.U + 1 - target) - np.abs(others.U - target))
        sub.lam[eng.S_all[:, None] <= others.U] = INF


def _replan(eng: Engine, sub: Engine, cars: np.ndarray, others: SimResult, wait_price: float) -> np.ndarray:
    """Decision rows (main car indices) of `cars` re-planned by `sub`, their own engine, against the
    others' marginal costs."""
    set_marginal_prices(eng, sub, others)
    for p in sub.pi:
        p[:] = wait_price
    priced = sub.drive_costs(sub.mu)  # once for the pass and the walk (0.2 ms each time at Irish)
    sub.backward(priced=priced)
    res = sub.simulate(capacity=True, record=True, true_wait=True, used=others.U, priced=priced, cost=False)
    rows = plan_rows(res)
    rows[:, 0] = cars[rows[:, 0]]
    return rows


def improve(eng: Engine, plan: SimResult, deadline: float, max_sweeps: int = 3, batch: int = 1_000_000,
            enough: Callable[[SimResult], bool] = never, by_station: bool = False,
            engines: dict[tuple[int, ...], Engine] | None = None,
            clock: StepClock | None = None) -> tuple[SimResult, int]:
    """Sweeps of group re-planning on `plan` until no group improves, `deadline` (no group is started
    that would end past it, judged by the last one's time), or `enough(plan)` (shown the current plan
    before each group) says stop; returns (plan, accepted re-plans). The groups are batches of one
    destination group, or with `by_station` the cars at one station in `plan`. `engines`: the
    groups' own engines by their cars, kept from earlier calls and for later ones (up to
    SUB_ENGINE_BYTES of value tensors in all; building one costs about 1.5 ms at 1000 Irish cars);
    `clock`: the last group's time, kept from earlier calls and for later ones."""
    rows = plan_rows(plan)
    cur = evaluate(eng, rows, np.arange(eng.n_cars))
    groups = _station_groups(eng, rows, batch) if by_station else _groups(eng, batch, cur.W)
    if engines is None:
        engines = {}
    accepted = 0
    clock = StepClock() if clock is None else clock
    chosen = np.zeros(eng.n_cars, dtype=bool)  # the cars of the group being re-planned
    # value tensors of the groups' engines kept between sweeps and calls
    kept_bytes = sum(sub.tensor_bytes for sub in engines.values())
    for _ in range(max_sweeps):
        gained = False
        for grp in sorted(groups, key=lambda g: -float(cur.W[g.cars].sum())):
            if not clock.fits(deadline) or enough(cur):
                return cur, accepted
            started = time.perf_counter()
            sub = engines.get(grp.key)
            fresh = sub is None
            if sub is None:
                sub = Engine(eng.disc, [eng.setups[c] for c in grp.cars])
            chosen[grp.cars] = True
            mine = chosen[rows[:, 0]]  # a lookup per row, not np.isin's sort (0.035 against 0.11 ms)
            chosen[grp.cars] = False
            own = evaluate(eng, rows[mine], grp.cars, cost=False)
            others = others_of(cur, own)
            new_rows = _replan(eng, sub, grp.cars, others, _wait_price(eng, eng.w0[grp.cars] + own.W[grp.cars]))
            cand = combined(eng, others, evaluate(eng, new_rows, grp.cars, cost=False))
            if cand.cost < cur.cost - 1e-9 * max(1.0, abs(cur.cost)):
                rows = np.concatenate([rows[~mine], new_rows])
                cand.decisions = [tuple(rows.T)]  # views: `rows` is made anew, never written in place
                cur = cand
                accepted += 1
                gained = True
            held = sub.tensor_bytes
            if fresh and kept_bytes + held <= SUB_ENGINE_BYTES:  # kept while the kept stay small
                kept_bytes += held
                engines[grp.key] = sub
            clock.last = time.perf_counter() - started
        if not gained:
            break
    return cur, accepted
