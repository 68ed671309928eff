"""Large-neighbourhood search by small MIPs over generated plans (price-and-branch on one station's
cars at a time).

The stronger price iterations (`lagrange.strong`) hand every car a new plan at each of their prices,
its waiting priced exactly; no single one of those plans is good with the others', but a choice of
one per car among them is. A MIP over all cars' plans at 1000 Irish cars takes minutes (the master
LP alone 44 s over 4.8k plans), so here the other cars stay fixed and a few dozen cars, those at one
station in the current plan and those with a generated plan there, choose among their plans (the
current one included, the MIP's start): HiGHS solves such a MIP in 0.02-0.3 s. Its objective is the
exact change of the aggregate cost: the chosen plans' own costs (separable and waiting), congestion
w((o+a)^2 - o^2) over the others' counts o as unit segments, the station deviation C(|o+a-t| - |o-t|)
in two segments, and no more cars on a station than it has chargers.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import highspy
import numpy as np

from solver_core.lagrange.colgen import Column, _quiet_highs, columns_of
from solver_core.lagrange.core import K_CHARGE, Engine, SimResult
from solver_core.lagrange.improve import at_stations, evaluate, never, others_of, plan_rows

#: Cars in one neighbourhood: those at the station first, then those with a generated plan there.
#: Tried: every station's cars in chunks of 16 by the step they come, each with up to 8 more that have
#: a generated plan there then. A round from a fixed plan saved more that way (480 against 397 in
#: 2.8 s), but inside the solve the plans came out worse (Irish 1000 cars, 15 s, seeds 1-3: 40591 /
#: 39394 / 39977 against 40477 / 39273 / 39883, run alternately).
MAX_CARS = 80
#: Time limit of one neighbourhood's MIP (the best choice found by then is taken; most close in
#: 0.02-0.3 s at 1000 Irish cars, a few hard ones would run on for seconds).
MIP_SECONDS = 0.3


#: Odd 64-bit multipliers of a decision row's columns after the car (step, kind, argument, node,
#: level) in `row_fingerprints`.
_ROW_MULTIPLIERS = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9,
                             0xD6E8FEB86659FD93, 0xFF51AFD7ED558CCD], dtype=np.uint64)


def row_fingerprints(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cars, a 64-bit fingerprint of each car's rows) for decision `rows` sorted by car: each row
    mixed (splitmix64's finaliser) and summed per car with the car's row count. Two plans of a car
    with the same fingerprint are taken as one: a collision (about 2^-64 a pair) would only leave a
    candidate plan out of the pool."""
    if rows.shape[0] == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.uint64)
    starts = np.flatnonzero(np.r_[True, rows[1:, 0] != rows[:-1, 0]])
    with np.errstate(over="ignore"):
        x = (rows[:, 1:6].astype(np.uint64) * _ROW_MULTIPLIERS).sum(axis=1, dtype=np.uint64)
        x ^= x >> np.uint64(30)
        x *= np.uint64(0xBF58476D1CE4E5B9)
        x ^= x >> np.uint64(27)
        x *= np.uint64(0x94D049BB133111EB)
        x ^= x >> np.uint64(31)
        prints = np.add.reduceat(x, starts, dtype=np.uint64) + np.diff(np.r_[starts, rows.shape[0]]).astype(np.uint64)
    return rows[starts, 0], prints


@dataclass
class PlanPool:
    """Each car's distinct plans generated so far (as master columns), and per station the cars with
    a plan that charges there."""

    eng: Engine
    plans: list[dict[tuple[float, bytes, bytes, bytes], Column]] = field(init=False)  # per car, by `Column.key`
    at_station: dict[int, set[int]] = field(init=False)  # station node -> cars
    version: np.ndarray = field(init=False)  # per car: plans added

    seen: set[tuple[int, int]] = field(init=False)  # (car, `row_fingerprints`) of every plan offered

    def __post_init__(self) -> None:
        self.plans = [{} for _ in range(self.eng.n_cars)]
        self.at_station = {}
        self.version = np.zeros(self.eng.n_cars, dtype=np.int64)
        self.seen = set()

    def add(self, rows: np.ndarray) -> int:
        """Add the plans in decision `rows` (every car's, as a price iteration's best responses);
        returns how many were new. Only cars whose rows were not offered before become columns: late
        iterations change few cars' plans (3-5 of 1879 at Sioux Falls 2000 cars), and making every
        car's column had cost 21 ms a call there."""
        eng = self.eng
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        cars, prints = row_fingerprints(rows)
        fresh = [i for i, key in enumerate(zip(cars.tolist(), prints.tolist(), strict=True)) if key not in self.seen]
        if not fresh:
            return 0
        self.seen.update(zip(cars[fresh].tolist(), prints[fresh].tolist(), strict=True))
        if len(fresh) < cars.size:
            rows = rows[np.isin(rows[:, 0], cars[fresh])]
        new = 0
        for col in columns_of(eng, rows, cars[fresh]):
            key = col.key
            mine = self.plans[col.car]
            if key in mine:
                continue
            mine[key] = col
            self.version[col.car] += 1
            new += 1
            charge = col.rows[col.rows[:, 2] == K_CHARGE, 4]
            for node in np.unique(charge).tolist():
                self.at_station.setdefault(node, set()).add(col.car)
        return new

    @property
    def size(self) -> int:
        return sum(len(p) for p in self.plans)


@dataclass
class Choice:
    """One neighbourhood's MIP: the new decision rows of all cars, the MIP's prediction of their
    aggregate cost (exact: `evaluate` agrees), and whether HiGHS proved the choice optimal."""

    rows: np.ndarray
    predicted: float
    optimal: bool


def choose_plans(eng: Engine, cur: SimResult, rows: np.ndarray, cars: np.ndarray, pool: PlanPool,
                 time_limit: float = MIP_SECONDS, deadline: float | None = None) -> Choice | None:
    """The cheapest choice of one plan per car of `cars` (sorted) among its current plan (in `rows`,
    whose cost and counts are `cur`) and its plans in `pool`, the other cars' plans fixed; None if
    HiGHS found no solution in `time_limit` (it starts from the current choice, so it always has one
    unless the limit ends it first), nor after `deadline` (perf_counter seconds) where given: the
    model's making counts against that one."""
    if cars.size == 0:
        return None
    H = eng.H
    mine = np.isin(rows[:, 0], cars)
    own_rows = rows[mine]
    current = columns_of(eng, own_rows, cars)
    others = others_of(cur, evaluate(eng, own_rows, cars, cost=False))
    cols: list[Column] = []
    first = np.zeros(cars.size + 1, dtype=np.int64)  # cars' first column; the current plan first
    for i, c in enumerate(cars.tolist()):
        now = current[i].key
        cols += [current[i]] + [col for key, col in pool.plans[c].items() if key != now]
        first[i + 1] = len(cols)
    owner = np.repeat(np.arange(cars.size), np.diff(first))
    e_cells = np.unique(np.concatenate([col.edge_cells for col in cols]))
    s_cells = np.unique(np.concatenate([col.station_cells for col in cols]))
    e_of = [np.searchsorted(e_cells, col.edge_cells) for col in cols]
    s_of = [np.searchsorted(s_cells, col.station_cells) for col in cols]
    # the most the chosen plans can add on each edge cell: each car's largest count there
    most = np.zeros(e_cells.size)
    for i in range(cars.size):
        car_most = np.zeros(e_cells.size)
        for j in range(first[i], first[i + 1]):
            np.maximum.at(car_most, e_of[j], cols[j].edge_counts)
        most += car_most
    m, ne, ns, nx = cars.size, e_cells.size, s_cells.size, len(cols)
    h = _quiet_highs()
    none_i, none_f = np.zeros(0, np.int32), np.zeros(0)
    h.addRows(m, np.ones(m), np.ones(m), 0, np.zeros(1, np.int32), none_i, none_f)  # one plan per car
    h.addRows(ne + ns, np.zeros(ne + ns), np.zeros(ne + ns), 0, np.zeros(1, np.int32), none_i, none_f)  # counts
    ind = [np.concatenate([[owner[j]], m + e_of[j], m + ne + s_of[j]]) for j in range(nx)]
    val = [np.concatenate([[1.0], cols[j].edge_counts, np.ones(s_of[j].size)]) for j in range(nx)]
    starts = np.cumsum([0] + [x.size for x in ind[:-1]]).astype(np.int32)
    plan_costs = np.array([col.cost for col in cols])
    h.addCols(nx, plan_costs, np.zeros(nx), np.ones(nx), int(sum(x.size for x in ind)),
              starts, np.concatenate(ind).astype(np.int32), np.concatenate(val))
    h.changeColsIntegrality(nx, np.arange(nx, dtype=np.int32), np.full(nx, highspy.HighsVarType.kInteger))
    # congestion: unit segments above the others' counts, the j-th at w(2(o+j)-1)
    o_e = others.v.ravel()[e_cells]
    n_seg = np.ceil(most).astype(np.int64)
    seg_cell = np.repeat(np.arange(ne), n_seg)
    seg_j = np.arange(seg_cell.size) - np.repeat(np.cumsum(n_seg) - n_seg, n_seg) + 1
    n_seg_cols = seg_cell.size
    seg_costs = eng.w_cong * (2.0 * (o_e[seg_cell] + seg_j) - 1.0)
    h.addCols(n_seg_cols, seg_costs, np.zeros(n_seg_cols), np.ones(n_seg_cols), n_seg_cols,
              np.arange(n_seg_cols, dtype=np.int32), (m + seg_cell).astype(np.int32), -np.ones(n_seg_cols))
    # stations: the plugs below the target rho*S at -C each, the rest up to the chargers at +C
    o_s = others.U.ravel()[s_cells].astype(float)
    chargers = np.repeat(eng.S_all.astype(float), H)[s_cells]
    below = np.maximum(0.0, eng.rho * chargers - o_s)
    above = np.maximum(0.0, chargers - o_s - below)
    for cost, ub in ((-eng.C, below), (eng.C, above)):
        h.addCols(ns, np.full(ns, cost), np.zeros(ns), ub, ns, np.arange(ns, dtype=np.int32),
                  (m + ne + np.arange(ns)).astype(np.int32), -np.ones(ns))
    # the start: every car's current plan
    x = np.zeros(nx)
    x[first[:-1]] = 1.0
    a_e, a_s = np.zeros(ne), np.zeros(ns)
    for j in first[:-1].tolist():
        np.add.at(a_e, e_of[j], cols[j].edge_counts)
        np.add.at(a_s, s_of[j], 1.0)
    lo = np.minimum(a_s, below)
    start = highspy.HighsSolution()
    start.col_value = np.concatenate([x, (seg_j <= a_e[seg_cell]).astype(float), lo, a_s - lo]).tolist()
    start.value_valid = True
    h.setSolution(start)
    if deadline is not None:
        time_limit = min(time_limit, deadline - time.perf_counter())
    h.setOptionValue("time_limit", max(0.01, time_limit))
    h.setOptionValue("mip_rel_gap", 1e-6)
    h.run()
    if h.getInfo().primal_solution_status != highspy.SolutionStatus.kSolutionStatusFeasible:
        return None
    value = np.asarray(h.getSolution().col_value)
    chosen = np.flatnonzero(value[:nx] > 0.5)
    new_rows = np.concatenate([rows[~mine]] + [cols[j].rows for j in chosen.tolist()])
    # the solution's own cost: HiGHS's reported objective can differ from it (by 0.3 on a test case)
    costs = np.concatenate([plan_costs, seg_costs, np.full(ns, -eng.C), np.full(ns, eng.C)])
    predicted = float(costs @ value) + eng.aggregate_cost(others)
    return Choice(new_rows, predicted, h.getModelStatus() == highspy.HighsModelStatus.kOptimal)


def _neighbourhood(rows: np.ndarray, pool: PlanPool, node: int, max_cars: int) -> np.ndarray:
    """Cars charging or waiting at station `node` in `rows`, then cars with a pooled plan charging
    there, at most `max_cars` (sorted)."""
    here = at_stations(pool.eng, rows) & (rows[:, 4] == node)
    cars = list(dict.fromkeys(rows[here, 0].tolist()))
    seen = set(cars)
    cars += [c for c in sorted(pool.at_station.get(node, ())) if c not in seen]
    return np.sort(np.array(cars[:max_cars], dtype=np.int64))


def station_order(eng: Engine, rows: np.ndarray) -> list[int]:
    """Station nodes by the car-steps spent charging or waiting there in `rows`, busiest first."""
    at = at_stations(eng, rows)
    nodes, count = np.unique(rows[at, 4], return_counts=True)
    return nodes[np.argsort(-count, kind="stable")].tolist()


@dataclass
class MipSearch:
    """Rounds of station neighbourhoods' MIPs over `pool`; remembers the neighbourhoods that gained
    nothing (their cars' plans unchanged and nothing added to their pools since: skipped)."""

    eng: Engine
    pool: PlanPool
    max_cars: int = MAX_CARS
    mip_seconds: float = MIP_SECONDS
    fruitless: dict[int, bytes] = field(default_factory=dict)  # station -> signature when tried

    def _signature(self, rows: np.ndarray, cars: np.ndarray) -> bytes:
        """The neighbourhood's cars, their pools' versions and their plans (rows in a canonical order:
        re-plans move rows, not only change them)."""
        mine = rows[np.isin(rows[:, 0], cars)]
        mine = mine[np.lexsort((mine[:, 2], mine[:, 1], mine[:, 0]))]
        return cars.tobytes() + self.pool.version[cars].tobytes() + np.ascontiguousarray(mine).tobytes()

    def round(self, plan: SimResult, deadline: float,
              enough: Callable[[SimResult], bool] = never) -> tuple[SimResult, int]:
        """One pass over the stations, busiest first, until `deadline` (no MIP is started that would
        end past it, judged by the last one's time, and its HiGHS time limit ends there, at least
        0.01 s) or `enough(plan)`; returns (plan, accepted choices). A choice is taken only if the true
        aggregate cost falls and every station stays within capacity; a neighbourhood is skipped
        until it changes only once HiGHS proved its current choice the best."""
        eng = self.eng
        rows = plan_rows(plan)
        cur = evaluate(eng, rows, np.arange(eng.n_cars))
        accepted = 0
        last = 0.0  # seconds the last MIP took
        for node in station_order(eng, rows):
            started = time.perf_counter()
            if started + last > deadline or enough(cur):
                break
            cars = _neighbourhood(rows, self.pool, node, self.max_cars)
            sig = self._signature(rows, cars)
            if self.fruitless.get(node) == sig:
                continue
            choice = choose_plans(eng, cur, rows, cars, self.pool, min(self.mip_seconds, deadline - started))
            last = time.perf_counter() - started
            if choice is None:
                continue
            cand = evaluate(eng, choice.rows, np.arange(eng.n_cars))
            if (cand.cost < cur.cost - 1e-9 * max(1.0, abs(cur.cost))
                    and (cand.U - eng.S_all[:, None]).max(initial=0) <= 0):
                rows = choice.rows
                cur = cand
                accepted += 1
                self.fruitless.pop(node, None)
            elif choice.optimal:
                self.fruitless[node] = sig
        return cur, accepted
