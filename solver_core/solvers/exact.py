"""Exact solver: the aggregate-cost model on the cars' time-node-energy graphs, in cvxpy.

Variables: one binary per arc (each car's plan is a unit flow from source to sink). Coupling:
station capacity (cars charging <= chargers), station deviation C*|U - rho*S| (secants between
consecutive integers), congestion w*v^2 per edge and step, waiting w*((W0+W)^2 - W0^2) per car.

- backend "highs" (default): an MILP; the quadratics on integer counts are made exact-linear by
  their piecewise-linear interpolation at consecutive integers (increment variables priced 2j).
- backend "scip": the same model with the quadratics kept (MIQP, solved by SCIP via pyscipopt).
Both must give the same optimum; their relaxations differ.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from solver_core.bounds import Bounds, prune_by_bounds, station_constant
from solver_core.deadline import DeadlineExceeded, solve_within
from solver_core.plan import CarPath, assemble_schedule, path_from_flow
from solver_core.problem import Problem
from solver_core.schedule import Schedule, Status, TerminationCondition
from solver_core.solvers.common import Prepared, prepare
from solver_core.timegraph import ArcKind


@dataclass
class _Model:
    problem: cp.Problem
    x: cp.Variable
    offsets: np.ndarray
    constant: float


def _coupling_rows(prep: Prepared) -> dict[str, object]:
    """Global arc arrays and the incidence of arcs on (edge, step), (station, step) and cars."""
    g_all = prep.graphs
    sizes = np.array([g.n_arcs for g in g_all], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    n = int(offsets[-1])
    car_of = np.repeat(np.arange(len(g_all)), sizes)
    cat = {name: np.concatenate([getattr(g, name) for g in g_all]) if g_all else np.zeros(0, dtype=np.int64)
           for name in ("kind", "k", "steps", "node", "edge", "cost")}
    return dict(offsets=offsets, n=n, car_of=car_of, **cat)


def _build(prep: Prepared, *, quadratic: bool, relax: bool) -> _Model:
    disc = prep.disc
    w = disc.weights
    H = disc.horizon
    rows = _coupling_rows(prep)
    n = rows["n"]
    offsets = rows["offsets"]
    kind, kstart, steps = rows["kind"], rows["k"], rows["steps"]
    node, edge, cost = rows["node"], rows["edge"], rows["cost"].astype(float).copy()
    car_of = rows["car_of"]
    x = cp.Variable(n, boolean=not relax, name="arc")
    cons: list[cp.Constraint] = []
    if relax:
        cons += [x >= 0, x <= 1]
    # Flow conservation: per car and state, out - in = 1 at source, -1 at sink.
    state_off = np.concatenate([[0], np.cumsum([g.n_states for g in prep.graphs])])
    tails = np.concatenate([g.tail + state_off[i] for i, g in enumerate(prep.graphs)])
    heads = np.concatenate([g.head + state_off[i] for i, g in enumerate(prep.graphs)])
    n_states = int(state_off[-1])
    arc_ids = np.arange(n)
    A = sp.csr_matrix(
        (np.concatenate([np.ones(n), -np.ones(n)]), (np.concatenate([tails, heads]), np.concatenate([arc_ids] * 2))),
        shape=(n_states, n),
    )
    b = np.zeros(n_states)
    for i, g in enumerate(prep.graphs):
        b[state_off[i] + g.source] += 1
        b[state_off[i] + g.sink] -= 1
    cons.append(A @ x == b)
    constant = 0.0
    # Station use U(n, k): capacity and deviation.
    charge = np.flatnonzero(kind == ArcKind.CHARGE)
    pair = node[charge] * H + kstart[charge]
    upairs, uidx = np.unique(pair, return_inverse=True)
    U = sp.csr_matrix((np.ones(charge.size), (uidx, charge)), shape=(upairs.size, n))
    cap = disc.chargers[upairs // H].astype(float)
    station_terms = cp.Constant(0.0)
    if upairs.size:
        cons.append(U @ x <= cap)
        t = cp.Variable(upairs.size, name="station_dev")
        station_terms = w.station_deviation * cp.sum(t)
        rows, slope, offset = _deviation_secants(cap, w.preferred_utilisation)
        sel = sp.csr_matrix((np.ones(rows.size), (np.arange(rows.size), rows)), shape=(rows.size, upairs.size))
        cons.append(sel @ t >= sp.diags(slope) @ U[rows] @ x + offset)
    # (station, step) pairs no car can charge at keep U = 0: their deviation C*rho*S is a constant.
    constant += station_constant(disc) - w.station_deviation * w.preferred_utilisation * float(cap.sum())
    # Congestion: v(e, k') for every step a drive arc covers inside the horizon.
    drive = np.flatnonzero((kind == ArcKind.DRIVE) & (steps > 0))
    rep = steps[drive]
    d_arc = np.repeat(drive, rep)
    first = np.repeat(np.cumsum(rep) - rep, rep)
    d_step = kstart[d_arc] + (np.arange(d_arc.size) - first)
    d_pair = edge[d_arc] * H + d_step
    vpairs, vidx = np.unique(d_pair, return_inverse=True)
    V = sp.csr_matrix((np.ones(d_arc.size), (vidx, d_arc)), shape=(vpairs.size, n))
    # Waiting count per car.
    wait = np.flatnonzero(kind == ArcKind.WAIT)
    n_cars = len(prep.graphs)
    Wm = sp.csr_matrix((np.ones(wait.size), (car_of[wait], wait)), shape=(n_cars, n))
    w0 = np.array([g.setup.car.waited_steps for g in prep.graphs], dtype=float)
    extra = []
    vmax = _distinct_per_row(vidx, car_of[d_arc], vpairs.size)
    wmax = _distinct_per_row(car_of[wait], kstart[wait], n_cars)
    if quadratic:
        # Arc costs hold the linear parts; remove them and keep the exact quadratics instead.
        np.subtract.at(cost, d_arc, w.congestion_quadratic)
        cost[wait] -= w.waiting_quadratic * (2 * w0[car_of[wait]] + 1)
        if vpairs.size and w.congestion_quadratic > 0:
            extra.append(w.congestion_quadratic * cp.sum_squares(V @ x))
        if wait.size and w.waiting_quadratic > 0:
            extra.append(w.waiting_quadratic * (cp.sum_squares(Wm @ x + w0) - float(np.sum(w0**2))))
    else:
        extra += _excess_terms(V, x, w.congestion_quadratic, vmax, cons, "congestion")
        extra += _excess_terms(Wm, x, w.waiting_quadratic, wmax, cons, "waiting")
    objective = cost @ x + station_terms + constant + sum(extra, cp.Constant(0.0))
    return _Model(cp.Problem(cp.Minimize(objective), cons), x, offsets, constant)


def _deviation_secants(cap: np.ndarray, rho: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Secants of f(U) = |U - rho*S| between consecutive integers 0..S, one row per (pair, j).

    t >= f(j) + (f(j+1) - f(j)) (U - j) for j < S is exact at integer U and, unlike the two
    inequalities t >= +-(U - rho*S), also the tightest convex form over integers (for S = 1 and
    rho = 1/2 it is the constant 1/2, which the plain absolute value lets the LP undercut).
    """
    rows = np.concatenate([np.full(int(c), r) for r, c in enumerate(cap)]).astype(np.int64)
    j = np.concatenate([np.arange(int(c)) for c in cap]).astype(float)
    target = rho * cap[rows]
    f0, f1 = np.abs(j - target), np.abs(j + 1 - target)
    return rows, f1 - f0, f0 - (f1 - f0) * j


def _distinct_per_row(row: np.ndarray, group: np.ndarray, n_rows: int) -> np.ndarray:
    """How many distinct `group` values each row has: the largest count the row can reach."""
    if row.size == 0:
        return np.zeros(n_rows, dtype=np.int64)
    pairs = np.unique(np.stack([row, group]), axis=1)
    return np.bincount(pairs[0], minlength=n_rows)


def _excess_terms(M: sp.csr_matrix, x: cp.Variable, weight: float, cmax: np.ndarray,
                  cons: list[cp.Constraint], name: str) -> list[cp.Expression]:
    """weight * sum_r (c_r^2 - c_r) with c_r = M_r x, exact at integer c_r.

    With a base count b (waiting done earlier), (b+c)^2 - b^2 = (2b+1)c + (c^2 - c): the linear
    part is in the arc costs; this adds the convex rest as increments: c_r <= 1 + sum_j u_rj with
    0 <= u_rj <= 1 priced 2j (j = 1..cmax-1); the cheapest fill gives sum_{j<c} 2j = c^2 - c. One
    row per count (the secant form needs cmax - 1 rows, each repeating all arcs of the count).
    """
    rows = np.flatnonzero(cmax >= 2)
    if rows.size == 0 or weight <= 0:
        return []
    width = (cmax[rows] - 1).astype(np.int64)
    u = cp.Variable(int(width.sum()), nonneg=True, name=f"{name}_excess")
    owner = np.repeat(np.arange(rows.size), width)
    j = (np.arange(owner.size) - np.repeat(np.cumsum(width) - width, width) + 1).astype(float)
    S = sp.csr_matrix((np.ones(owner.size), (owner, np.arange(owner.size))), shape=(rows.size, owner.size))
    cons += [M[rows] @ x - S @ u <= 1.0, u <= 1.0]
    return [weight * (2.0 * j) @ u]


@dataclass
class _Outcome:
    status: str
    value: float | None
    x: np.ndarray | None
    bound: float | None
    solve_seconds: float


def _run(model: _Model, backend: str, time_limit: float, mip_gap: float) -> _Outcome:
    """Solve in this process (called inside the deadline child)."""
    t0 = time.perf_counter()
    if backend == "highs":
        opts = dict(time_limit=float(time_limit), mip_rel_gap=mip_gap, threads=1, presolve="off", output_flag=False,
                    random_seed=0)
        model.problem.solve(solver=cp.HIGHS, **opts)
    elif backend == "scip":
        model.problem.solve(solver=cp.SCIP, scip_params={"limits/time": float(time_limit),
                                                         "limits/gap": mip_gap, "parallel/maxnthreads": 1})
    else:
        raise ValueError(f"unknown backend {backend!r}")
    elapsed = time.perf_counter() - t0
    value = model.problem.value
    x = None if model.x.value is None else np.asarray(model.x.value, dtype=float)
    bound = None
    stats = model.problem.solver_stats
    info = getattr(stats, "extra_stats", None) if stats is not None else None
    if backend == "highs" and info is not None and value is not None and np.isfinite(value):
        raw = getattr(info, "objective_function_value", None)
        dual = getattr(info, "mip_dual_bound", None)
        if raw is not None and dual is not None and np.isfinite(dual):
            bound = float(dual) + (float(value) - float(raw))
    return _Outcome(model.problem.status, None if value is None else float(value), x, bound, elapsed)


def solve_exact(problem: Problem, *, backend: str = "highs", time_limit: float = 60.0,
                mip_gap: float = 1e-7, hard_deadline: bool = True, prune: bool = True) -> Schedule:
    """Optimal schedule, or on time-out the best plan found with its bound and gap.

    `prune` first drops every arc no optimal plan can use (bounds.prune_by_bounds; exact); the
    sequential plan it starts from is the fallback when the MIP returns nothing better in time.
    """
    t0 = time.perf_counter()
    prep = prepare(problem)
    name = "exact" if backend == "highs" else f"exact-{backend}"
    notes = [f"time-node-energy MILP, energy step {problem.energy_step_kwh} kWh, backend {backend}"]
    if not prep.graphs:
        return assemble_schedule(prep.disc, [], prep.unserved, solver=name,
                                 status=Status(TerminationCondition.OPTIMAL, "no car to plan"),
                                 objective=None, bound=None, wall_seconds=time.perf_counter() - t0, notes=notes)
    fallback: Bounds | None = None
    if prune:
        fallback = prune_by_bounds(prep.disc, prep.graphs)
        prep.graphs = fallback.graphs
        notes.append(f"pruned arcs {fallback.arcs_before} -> {fallback.arcs_after}")
    model = _build(prep, quadratic=(backend == "scip"), relax=False)
    try:
        out = solve_within(lambda limit: _run(model, backend, limit, mip_gap), time_limit, t0, hard=hard_deadline)
    except DeadlineExceeded as exc:
        out = _Outcome(f"killed: {exc}", None, None, None, time.perf_counter() - t0)
    return _schedule_from(prep, model, out, name, notes, t0, mip_gap, fallback)


def _paths_or_none(prep: Prepared, model: _Model, out: _Outcome) -> list[CarPath] | None:
    """Per-car paths from the MIP values, or None when they are absent or not an integral plan
    (a time-limited HiGHS run may return values that are no incumbent)."""
    if out.x is None or np.abs(out.x - np.round(out.x)).max(initial=0.0) > 1e-6:
        return None
    try:
        return [path_from_flow(g, out.x[model.offsets[i]: model.offsets[i + 1]]) for i, g in enumerate(prep.graphs)]
    except ValueError:
        return None


def _schedule_from(prep: Prepared, model: _Model, out: _Outcome, name: str, notes: list[str], t0: float,
                   mip_gap: float, fallback: Bounds | None) -> Schedule:
    """The MIP's plan if it has one (and beats the fallback), else the fallback plan."""
    paths = _paths_or_none(prep, model, out)
    has_plan = paths is not None and out.value is not None and np.isfinite(out.value)
    bound = out.bound
    if has_plan and out.status == cp.OPTIMAL and bound is None:
        bound = out.value  # the solver proved it (SCIP's dual bound is not read through cvxpy)
    if fallback is not None:
        bound = fallback.lower if bound is None else max(bound, fallback.lower)
    if has_plan and (fallback is None or out.value <= fallback.upper + 1e-9):
        assert paths is not None and out.value is not None
        objective: float = out.value
        source = f"MIP ({out.status})"
    elif fallback is not None:
        paths, objective = fallback.incumbent, fallback.upper
        source = f"sequential fallback plan; MIP status {out.status}"
    else:
        term = TerminationCondition.INFEASIBLE if out.status == cp.INFEASIBLE else TerminationCondition.NO_SOLUTION
        return assemble_schedule(prep.disc, [], prep.unserved, solver=name,
                                 status=Status(term, f"MIP status {out.status}"), objective=None, bound=None,
                                 wall_seconds=time.perf_counter() - t0, notes=notes)
    proven = bound is not None and objective - bound <= mip_gap * max(1.0, abs(objective)) + 1e-9
    term = TerminationCondition.OPTIMAL if proven else TerminationCondition.TIME_LIMIT
    notes = [*notes, f"plan from {source}; solver time {out.solve_seconds:.3f} s, {model.x.size} arc variables"]
    return assemble_schedule(prep.disc, paths, prep.unserved, solver=name, status=Status(term, source),
                             objective=objective, bound=bound, wall_seconds=time.perf_counter() - t0, notes=notes)


def solve_exact_scip(problem: Problem, *, time_limit: float = 60.0, mip_gap: float = 1e-7,
                     hard_deadline: bool = True, prune: bool = True) -> Schedule:
    """The same model as `solve_exact`, solved by SCIP with the quadratic terms kept (MIQP)."""
    return solve_exact(problem, backend="scip", time_limit=time_limit, mip_gap=mip_gap,
                       hard_deadline=hard_deadline, prune=prune)
