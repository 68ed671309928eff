"""Column generation: a stronger bound than the price iterations' (the Dantzig-Wolfe master of the
same relaxation, with each car's waiting priced exactly per plan instead of by a shared price).

The master is an LP over the per-car plans generated so far (HiGHS): each car takes a convex
combination of its plans (each at its true separable plus waiting cost), edge counts v(e,k) pay
w_cong*v^2 through unit segments of cost w_cong*(2j-1), station counts U(n,k) <= chargers pay
C*|U - rho*S|. Its duals are prices (mu, lam); at those prices (smoothed towards the best prices so
far) every car's cheapest plan is found by the waited-steps DP, which prices a waiting step from s
waited steps at w_wait*(2s+1), exact up to `cap` and an underestimate beyond, so

    sum over cars of that DP value + the congestion and station copy minima at (mu, lam)

is a valid lower bound at any prices (weak duality, as in `core`). Cars whose DP plan is cheaper
than the master's price for them (negative reduced cost) add it as a column; the loop runs until no
car has one (the bound is then at least the master's value: it counts U in integers, the master
does not) or the deadline.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import highspy
import numpy as np

from solver_core.lagrange.core import K_CHARGE, K_DRIVE, VALUE_RTOL, Engine
from solver_core.lagrange.improve import evaluate
from solver_core.lagrange.strong import slice_stacks
from solver_core.lagrange.waited import waited_rows

#: Weight of the best prices so far in the prices handed to the pricing DP (Wentges smoothing; the
#: master's raw duals swing far while it holds few plans per car).
SMOOTHING = 0.7
#: Congestion segments first created per (edge, step) cell; doubled where the LP fills them all.
FIRST_SEGMENTS = 4
#: Reduced cost below which a plan is a new column.
REDUCED_EPS = 1e-6


@dataclass
class Column:
    """One car's plan as the master sees it: true cost and the cells (flat e*H+k, s*H+k) it uses."""

    car: int
    cost: float
    edge_cells: np.ndarray
    edge_counts: np.ndarray
    station_cells: np.ndarray
    rows: np.ndarray  # its decision rows

    @property
    def key(self) -> tuple[float, bytes, bytes, bytes]:
        """What makes two plans of one car the same to a master or a MIP: cost and cells used."""
        return (round(self.cost, 9), self.edge_cells.tobytes(), self.edge_counts.tobytes(),
                self.station_cells.tobytes())


def columns_of(eng: Engine, rows: np.ndarray, cars: np.ndarray) -> list[Column]:
    """One column per car of `cars` (sorted) from its decision rows in `rows` (a car with none spends
    the horizon on its first edge)."""
    H, EH = eng.H, eng.E * eng.H
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    priced = evaluate(eng, rows, cars)  # separable cost and waiting per car
    car, k, kind, arg, node = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4]
    # edge cells: each drive decision occupies its edge from k to min(k + tau, H) - 1, the forced rest
    # of a first edge from 0 (as `evaluate` counts them)
    d = kind == K_DRIVE
    ent = cars[eng.entry_edge[cars] >= 0]
    c_all = np.concatenate([car[d], ent])
    e_all = np.concatenate([arg[d], eng.entry_edge[ent]])
    k_all = np.concatenate([k[d], np.zeros(ent.size, dtype=np.int64)])
    steps = np.concatenate([np.minimum(k[d] + eng.tau[arg[d]], H) - k[d], np.minimum(eng.entry_steps[ent], H)])
    rep = np.repeat(np.arange(c_all.size), steps)
    offset = np.arange(rep.size) - np.repeat(np.cumsum(steps) - steps, steps)
    keys, counts = np.unique(c_all[rep] * EH + e_all[rep] * H + k_all[rep] + offset, return_counts=True)
    edge_car, edge_cell = keys // EH, keys % EH
    ch = kind == K_CHARGE
    st_car, st_cell = car[ch], eng.st_row[node[ch]] * H + k[ch]
    order = np.lexsort((st_cell, st_car))
    st_car, st_cell = st_car[order], st_cell[order]
    e_lo, e_hi = np.searchsorted(edge_car, cars), np.searchsorted(edge_car, cars, side="right")
    s_lo, s_hi = np.searchsorted(st_car, cars), np.searchsorted(st_car, cars, side="right")
    r_lo, r_hi = np.searchsorted(rows[:, 0], cars), np.searchsorted(rows[:, 0], cars, side="right")
    out = []
    for i, c in enumerate(cars.tolist()):
        w0, W = int(eng.w0[c]), int(priced.W[c])
        out.append(Column(car=c, cost=float(priced.sep[c]) + eng.w_wait * ((w0 + W) ** 2 - w0**2),
                          edge_cells=edge_cell[e_lo[i]: e_hi[i]], edge_counts=counts[e_lo[i]: e_hi[i]].astype(float),
                          station_cells=st_cell[s_lo[i]: s_hi[i]], rows=rows[r_lo[i]: r_hi[i]]))
    return out


def _quiet_highs() -> highspy.Highs:
    """A HiGHS instance with its output off; its constructor prints a banner on stdout (HiGHS 1.16),
    which this process's stdout (the service's log) is spared."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        h = highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
    h.setOptionValue("output_flag", False)
    return h


class Master:
    """The restricted master LP over the columns added so far (HiGHS, warm-started between solves)."""

    def __init__(self, eng: Engine, counts: np.ndarray | None = None) -> None:
        """`counts[e, k]`: cars on each cell in a known plan; each cell's segments start above them."""
        self.eng = eng
        n, E, H, S = eng.n_cars, eng.E, eng.H, eng.st_all.size
        self.r_edge, self.r_station = n, n + E * H
        h = _quiet_highs()
        empty_i, empty_f = np.zeros(0, np.int32), np.zeros(0)
        one = np.zeros(1, np.int32)
        h.addRows(n, np.ones(n), np.ones(n), 0, one, empty_i, empty_f)  # convexity
        h.addRows(E * H + S * H, np.zeros(E * H + S * H), np.zeros(E * H + S * H), 0, one, empty_i, empty_f)
        # station count U = u1 + u2: u1 <= rho*S at -C, u2 <= (1-rho)*S at +C (plus the constant C*rho*S)
        caps = np.repeat(eng.S_all.astype(float), H)
        self.constant = float(eng.C * eng.rho * caps.sum())
        idx = (self.r_station + np.arange(S * H)).astype(np.int32)
        for cost, ub in ((-eng.C, eng.rho * caps), (eng.C, (1.0 - eng.rho) * caps)):
            h.addCols(S * H, np.full(S * H, cost), np.zeros(S * H), ub, S * H, np.arange(S * H, dtype=np.int32),
                      idx, -np.ones(S * H))
        self.h = h
        self.segments = np.zeros(E * H, dtype=np.int64)  # congestion segments created per cell
        self.users = np.zeros(E * H, dtype=np.int64)  # cars with a column on the cell (v <= users)
        self.allowed = np.full(E * H, FIRST_SEGMENTS, dtype=np.int64)  # segments to create, grown on demand
        if counts is not None:
            self.allowed = np.maximum(self.allowed, 2 * counts.ravel().astype(np.int64) + 2)
        self.over = np.full(E * H, -1, dtype=np.int64)  # HiGHS column of each cell's overflow
        self._car_cells: list[set[int]] = [set() for _ in range(n)]
        self._seen: set[tuple[int, tuple[float, bytes, bytes, bytes]]] = set()
        self.columns: list[Column] = []  # the plans, in the order of their HiGHS columns `x_index`
        self.x_index: list[int] = []

    def add(self, columns: list[Column]) -> int:
        """Add the columns not already held; returns how many were new."""
        costs, starts, ind, val = [], [], [], []
        nz = 0
        for col in columns:
            key = (col.car, col.key)
            if key in self._seen:
                continue
            self._seen.add(key)
            self.columns.append(col)
            costs.append(col.cost)
            starts.append(nz)
            ind.append(np.concatenate([[col.car], self.r_edge + col.edge_cells, self.r_station + col.station_cells]))
            val.append(np.concatenate([[1.0], col.edge_counts, np.ones(col.station_cells.size)]))
            nz += ind[-1].size
            mine = self._car_cells[col.car]
            for x in col.edge_cells.tolist():
                if x not in mine:
                    mine.add(x)
                    self.users[x] += 1
        if costs:
            self.x_index.extend(range(self.h.getNumCol(), self.h.getNumCol() + len(costs)))
            self.h.addCols(len(costs), np.array(costs), np.zeros(len(costs)), np.full(len(costs), highspy.kHighsInf),
                           nz, np.array(starts, np.int32), np.concatenate(ind).astype(np.int32),
                           np.concatenate(val))
        self._add_segments()
        return len(costs)

    def _add_segments(self) -> None:
        """Congestion v(e,k) = sum of unit segments j = 1, 2, ... of cost w(2j-1), created up to the
        cell's users (v cannot exceed them) and its allowance (grown when the LP fills them all)."""
        eng = self.eng
        upto = np.minimum(self.users, self.allowed)
        need = upto - self.segments
        cells = np.flatnonzero(need > 0)
        if cells.size == 0 or eng.w_cong <= 0:
            return
        fresh = cells[self.segments[cells] == 0]
        if fresh.size:  # an overflow per cell (priced below) keeps the LP feasible
            f = fresh.size
            self.over[fresh] = self.h.getNumCol() + np.arange(f)
            self.h.addCols(f, np.zeros(f), np.zeros(f), np.full(f, highspy.kHighsInf), f, np.arange(f, dtype=np.int32),
                           (self.r_edge + fresh).astype(np.int32), -np.ones(f))
        cell = np.repeat(cells, need[cells])
        before = np.cumsum(need[cells]) - need[cells]  # position of each cell's first new segment
        j = np.repeat(self.segments[cells] - before, need[cells]) + np.arange(cell.size) + 1
        m = cell.size
        self.h.addCols(m, eng.w_cong * (2.0 * j - 1.0), np.zeros(m), np.ones(m), m, np.arange(m, dtype=np.int32),
                       (self.r_edge + cell).astype(np.int32), -np.ones(m))
        self.segments[cells] = upto[cells]
        # the overflow costs the next segment's w(2S+1), so the master's dual of a cell stays at most
        # the marginal cost the bound's copy sub-problem sees; where it is used, segments are added
        self.h.changeColsCost(cells.size, self.over[cells].astype(np.int32),
                              eng.w_cong * (2.0 * self.segments[cells] + 1.0))

    def solve(self, time_limit: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray] | None:
        """(LP value, sigma per car, mu (E, H), lam (S, H)) of the optimal master, or None if HiGHS
        did not reach optimality in `time_limit` seconds."""
        eng = self.eng
        t_end = time.perf_counter() + time_limit
        while True:
            self.h.setOptionValue("time_limit", max(0.01, t_end - time.perf_counter()))
            self.h.run()
            if self.h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
                return None
            # a cell that uses its overflow needs more segments (its cost there is underestimated)
            made = np.flatnonzero(self.over >= 0)
            x = np.asarray(self.h.getSolution().col_value)
            full = made[(x[self.over[made]] > 1e-9) & (self.segments[made] < self.users[made])]
            if full.size == 0:
                break
            self.allowed[full] *= 2
            self._add_segments()
        rd = np.asarray(self.h.getSolution().row_dual)
        mu = -rd[self.r_edge: self.r_station].reshape(eng.E, eng.H)
        mu[self.segments.reshape(eng.E, eng.H) == 0] = eng.w_cong  # no car there yet: the first car's cost
        lam = -rd[self.r_station:].reshape(eng.st_all.size, eng.H)
        return self.h.getInfo().objective_function_value + self.constant, rd[: eng.n_cars], mu, lam

    def best_integer(self, time_limit: float) -> np.ndarray | None:
        """Decision rows of the cheapest choice of one held plan per car within capacity (the master
        with integral plan weights, a MIP for HiGHS, on a copy), or None if none was found in time."""
        h = _quiet_highs()
        h.passModel(self.h.getModel())
        idx = np.array(self.x_index, dtype=np.int32)
        h.changeColsIntegrality(idx.size, idx, np.full(idx.size, highspy.HighsVarType.kInteger))
        h.setOptionValue("time_limit", max(0.01, time_limit))
        h.setOptionValue("mip_rel_gap", 1e-4)
        h.run()
        if h.getInfo().primal_solution_status != highspy.SolutionStatus.kSolutionStatusFeasible:
            return None
        x = np.asarray(h.getSolution().col_value)[idx]
        chosen = np.flatnonzero(x > 0.5)
        if chosen.size != self.eng.n_cars:
            return None
        return np.concatenate([self.columns[i].rows for i in chosen.tolist()])


def master_of(eng: Engine, plans: list[np.ndarray]) -> Master:
    """A master holding every car's plan in each of `plans` (decision rows), its congestion segments
    sized by the most cars any of them puts on each cell."""
    start = [columns_of(eng, rows, np.arange(eng.n_cars)) for rows in plans]
    counts = np.zeros((len(plans), eng.E * eng.H))  # cars per edge cell in each plan
    for i, cols in enumerate(start):
        for col in cols:
            counts[i, col.edge_cells] += col.edge_counts
    master = Master(eng, counts.max(axis=0).reshape(eng.E, eng.H))
    for cols in start:
        master.add(cols)
    return master


def waited_bound(eng: Engine, cap: int, deadline: float | None = None
                 ) -> tuple[float, np.ndarray, list[np.ndarray]] | None:
    """The lower bound at the engine's (mu, lam) with every car's waiting priced by the waited-steps
    DP (exact up to `cap` waited steps), each car's DP value, and the DP's value tensors; None if
    the DP would end past `deadline` (`Engine.waited_values`)."""
    waited = eng.waited_values(cap, deadline=deadline)
    if waited is None:
        return None
    values, slices = waited
    return eng.lower_bound(values, eng.coupling_minima()[0]), values, slices


def waited_lower(eng: Engine, cap: int, deadline: float | None = None) -> float | None:
    """`waited_bound`'s bound alone, from two slice tensors instead of cap + 1: the engine's own value
    tensors (overwritten) and one carved out of the slice memory kept between solves
    (`strong.slice_stacks`), touched already where stronger iterations, an earlier bound or the last
    tick made it (a fresh tensor's first touch took 0.4 s at Chicago-Sketch's 245 MB, and the bound
    was abandoned at the deadline)."""
    with slice_stacks(eng, 0) as stacks:
        waited = eng.waited_values(cap, keep=False, deadline=deadline, scratch=[stack[0] for stack in stacks])
    return None if waited is None else eng.lower_bound(waited[0], eng.coupling_minima()[0])


@dataclass
class ColgenResult:
    lower: float  # best bound found (-inf if none)
    prices: tuple[np.ndarray, np.ndarray] | None  # (mu, lam) of `lower`
    iterations: int
    columns: int
    lp_value: float  # last master LP value (the bound it converges to), nan if none solved
    converged: bool  # no car had a column of negative reduced cost at the master's own duals
    stalled: bool = False  # the pricing repeated held plans only (waiting beyond the cap): raise the cap
    plan: np.ndarray | None = None  # decision rows of the best integral choice of held plans, if found


def refine_bound(eng: Engine, plans: list[np.ndarray], center: tuple[np.ndarray, np.ndarray], deadline: float, *,
                 cap: int = 4, max_iterations: int = 1000, first_estimate: float = 0.0,
                 integer_seconds: float = 0.0) -> ColgenResult:
    """Column generation from the plans `plans` (decision rows), with pricing smoothed towards the
    best prices so far (first `center`, e.g. the price iterations' best) until `deadline`. Leaves the
    engine's (mu, lam) at the returned prices when a bound was found (its value tensors are those of
    the DP, not of these prices). `first_estimate`: seconds the first iteration is expected to take
    (none is started that would end past the deadline). The last `integer_seconds` go to the master
    with integral plan weights (`Master.best_integer`, after two iterations or more): a plan within
    capacity from the held plans."""
    lp_deadline = deadline - integer_seconds
    master = master_of(eng, plans)
    best = ColgenResult(-np.inf, None, 0, len(master.columns), float("nan"), False)
    alpha = SMOOTHING
    per_iter = first_estimate
    pricing = 0.0  # seconds the last pricing took (the DP, the walks, the columns)
    while best.iterations < max_iterations:
        t = time.perf_counter()
        if t + per_iter > lp_deadline:
            break
        if best.prices is None:
            # the first pricing is at `center`, whatever the master's duals: every car's plan there goes
            # in (the held ones are skipped), with no LP solved to sort them (1.7 s at 2000 cars)
            eng.mu, eng.lam = center[0].copy(), center[1].copy()
            sigma = None
        else:  # an LP that leaves no time for the pricing after it is cut short
            sol = master.solve(lp_deadline - t - pricing)
            if sol is None:
                break
            best.lp_value, sigma, mu, lam = sol
            eng.mu = alpha * best.prices[0] + (1 - alpha) * mu
            eng.lam = alpha * best.prices[1] + (1 - alpha) * lam
        priced_from = time.perf_counter()
        waited = waited_bound(eng, cap, lp_deadline)
        if waited is None:
            break  # the pricing DP would end past the window: no bound from it
        lower, values, slices = waited
        if lower > best.lower:
            best.lower, best.prices = lower, (eng.mu.copy(), eng.lam.copy())
        if sigma is None:
            neg = np.arange(eng.n_cars)
        else:  # the cars whose DP plan has a negative reduced cost (float32 values)
            neg = np.flatnonzero(values - sigma < -(REDUCED_EPS + VALUE_RTOL * np.abs(values)))
        added = master.add(columns_of(eng, waited_rows(eng, slices, neg), neg)) if neg.size else 0
        pricing = time.perf_counter() - priced_from  # the DP, the walks and the new columns
        best.iterations += 1
        if alpha == 0.0 and sigma is not None and neg.size == 0:
            best.converged = True  # at the master's own duals no car has a cheaper plan
            break
        if added == 0:
            if alpha == 0.0:
                # the DP finds only plans the master holds, at a lower price than their true one: waits
                # beyond `cap` are underestimated, and the bound stays below the master's value
                best.stalled = True
                break
            alpha = 0.0  # mispricing at the smoothed prices: try the master's duals themselves
        now = time.perf_counter()
        per_iter = now - t if best.iterations == 1 else 0.5 * (per_iter + now - t)
    best.columns = len(master.columns)
    # after one iteration the held plans are the start plans and one DP plan per car: not worth a MIP
    # (the caller's local search or price iterations take the time back)
    if integer_seconds > 0 and best.iterations >= 2:
        best.plan = master.best_integer(deadline - time.perf_counter())
    if best.prices is not None:
        eng.mu, eng.lam = best.prices
    return best
