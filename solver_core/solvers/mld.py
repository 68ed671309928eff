"""The paper's mixed-logical-dynamical (MLD) big-M model, with its faults fixed, on docs/model.md.

This is deliberately *not* the network-flow model of `exact.py`: it keeps the paper's switched
affine dynamics, mode selector and edge-selector FSM written as big-M implications, so its LP
relaxation is as weak as the paper's and its solve time grows quickly with the horizon. It must
give the same optimum as `exact` wherever both finish (tests/test_crosscheck.py).

Per car c (indices: decision steps k = s0..H-1 with s0 = the car's first free step, states
k = s0..H; before s0 the car is pending at its origin or on the forced rest of its current edge,
beta_pend = 1, which is data):

Variables
- E[k] integer in [lmin, lmax]: energy level (units of q). E[s0] = start level.
- beta_wait, beta_charge, beta_arr [k] binary and xi[e, k] binary (driving on edge e during k);
  mode one-hot: beta_wait + beta_charge + beta_arr + sum_e xi[e, k] = 1  (beta_drive = sum_e xi).
- delta[e, k] binary: the event "reaches the head of e at the end of step k" (delta <= xi).
- pos[n, k] binary: at node n at time k; mid[k] = sum_e (xi[e,k-1] - delta[e,k-1]) is "part-way
  along an edge"; sum_n pos[n, k] + mid[k] = 1.
- eps[k] integer in [0, tau_max - 1]: steps done on the current edge (reset to 0 at nodes).
- d[k] continuous: trip distance (derived: d[k+1] = d[k] + sum_e xi[e,k] * length_e / tau_e).
- ch[n, k] binary (charging at station node n), dE[n, k] integer in [0, gmax_n]: levels added.
- z[n, l] binary one-hot over the finite-V (node, level) pairs at step H (the terminal state).

Logic (the FSM of the paper; the edge index runs over real edges, not the N^2 matrix)
- leave only from the tail: xi[e,k] <= pos[tail(e),k] + mid[k]; keep the edge until its head:
  xi[e,k] >= xi[e,k-1] - delta[e,k-1]; node transition
  pos[n,k+1] = pos[n,k] - sum_{e out of n} dep[e,k] + sum_{e into n} delta[e,k], with the
  departures dep[e,k] = xi[e,k] - xi[e,k-1] + delta[e,k-1].
- counter: eps[k+1] = eps[k] + sum_e xi[e,k] - sum_e tau_e delta[e,k];
  xi[e,k] => eps[k] <= tau_e - 1 (big-M tau_max - tau_e); eps[k] <= (tau_max - 1) mid[k]
  (eps = 0 at a node). With eps >= 0 these force delta[e,k] = 1 exactly when the tau_e-th step
  of e is done: no overshoot, the paper's epsilon guard problem gone.
- arrival (absorbing, free): beta_arr[k] <= pos[dest,k], beta_arr[k+1] >= beta_arr[k],
  beta_arr[k] => E[k] >= floor (big-M floor - lmin), and at the destination with
  E[k] >= floor the car must arrive: E[k] <= floor - 1 + (lmax - floor + 1)(1 - pos[dest,k] + beta_arr[k]).
- charging: ch[n,k] <= pos[n,k], sum_n ch[n,k] = beta_charge[k], ch <= dE[n,k] <= gmax_n ch,
  CV part of the curve: sum_n dE[n,k] <= Ts (m - n_cv q E[k]) / q + M_cv (1 - beta_charge[k]),
  M_cv = max(0, Ts n_cv lmax - Ts m / q) (dE is 0 when not charging); the lmax - l cap is E <= lmax.
- switched energy dynamics, the paper's four-inequality big-M form per mode, with the tight
  bounds -C <= E[k+1] - E[k] <= G (G = largest one-step gain of the car over the stations,
  C = largest edge consumption):
    stay (wait, arrived, driving without reaching the head): |E[k+1] - E[k]| <= 0 when active,
      E[k+1] - E[k] in [-C, G] (1 - stay) otherwise;
    charge: E[k+1] - E[k] - dE[k] in [-C, G] (1 - beta_charge);
    reach the head of e: E[k+1] - E[k] + c_e in [-(C - c_e), G + c_e] (1 - delta[e,k]).
- capacity: sum_c ch[c,n,k] <= chargers(n).
- terminal (the paper's missing terminal condition): the terminal node is pos[n,H] plus, for a
  car still on edge e at H, the head of e; the terminal level E[H] - c_e for a car on e. The
  one-hot z picks (node, level) among the finite values of V (so a state the destination cannot
  be reached from is infeasible), and the car pays sum z V plus, on an edge, the rest of it:
  (Ts*vot_drive + w_cong) (tau_e - eps[H]).

Cost (docs/model.md), all exact at integer points:
- congestion w sum v(e,k)^2 = w sum v + w sum s, s >= 2j v - j^2 - j (j = 1..cars-1) (secants);
- waiting w ((W0+W)^2 - W0^2) = w (2 W0 + 1) W + w s_W, s_W >= 2j W - j^2 - j;
- degradation per charge step (a (dq/Ts)^2 + b dq/Ts + c) Ts = A dE^2 + B dE + C' beta_charge,
  with A dE^2 = A dE + A s_dE and secants s_dE >= 2j dE - j^2 - j;
- station C |U - rho S| by two inequalities; electricity price(n,k) q dE[n,k]; time terms linear.
With backend "scip" the squares are kept (MIQP).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from solver_core.costtogo import cost_to_go
from solver_core.deadline import DeadlineExceeded, solve_within
from solver_core.discretise import EPS, CarSetup, Discretisation, floor_div
from solver_core.plan import CarPath, assemble_schedule
from solver_core.problem import Problem
from solver_core.schedule import Schedule, Status, TerminationCondition
from solver_core.solvers.common import split_cars
from solver_core.timegraph import ArcKind, CarGraph, build_car_graph


@dataclass
class _CarVars:
    """One active car's variables (time index t = k - s0)."""

    setup: CarSetup
    s0: int
    T: int
    E: cp.Variable
    bw: cp.Variable
    bc: cp.Variable
    ba: cp.Variable
    xi: cp.Variable
    delta: cp.Variable
    pos: cp.Variable
    eps: cp.Variable
    dist: cp.Variable
    ch: cp.Variable | None
    dE: cp.Variable | None
    z: cp.Variable
    z_pairs: list[tuple[int, int]]
    charge_nodes: list[int]


@dataclass
class _Model:
    problem: cp.Problem
    cars: list[_CarVars]
    fixed: list[CarSetup]  # cars with no decision inside the horizon
    constant: float
    big_m: dict[str, float] = field(default_factory=dict)


def _selection(H: int, s0: int, T: int) -> sp.csr_matrix:
    """(H x T) matrix putting local step t at global step s0 + t."""
    return sp.csr_matrix((np.ones(T), (np.arange(s0, s0 + T), np.arange(T))), shape=(H, T))


def _cv_line(disc: Discretisation, setup: CarSetup) -> tuple[float, float]:
    """(a, b) with floor(a - b*l) = the CV-limited gain in levels at level l (before the P_max cap)."""
    veh = setup.car.vehicle
    ts, q = disc.ts_h, disc.q
    return ts * veh.cv_m / q + EPS, ts * veh.cv_n


def _gmax(disc: Discretisation, setup: CarSetup, n: int) -> int:
    """Levels gained per step at the constant-current power of station n."""
    st = disc.network.nodes[n].station
    assert st is not None
    return floor_div(disc.ts_h * setup.car.vehicle.p_max(st.power_kw), disc.q)


def _check_gain_lines(disc: Discretisation, setup: CarSetup, nodes: list[int]) -> None:
    """The linear charge limits must reproduce the gain table at every integer level (with margin
    against the MIP feasibility tolerance); a mismatch would make this model differ from the others."""
    t = setup.tables
    a, b = _cv_line(disc, setup)
    for n in nodes:
        g = _gmax(disc, setup, n)
        for lv in range(t.lmin, t.lmax + 1):
            rhs = min(float(g), a - b * lv, float(t.lmax - lv))
            want = int(t.gain[n][lv])
            if math.floor(rhs + 1e-6) != want and want >= 0:
                raise RuntimeError(f"mld: charge limit at node {n} level {lv} gives {rhs:.9f}, table {want}")


def _build(disc: Discretisation, setups: list[CarSetup], quadratic: bool) -> _Model:
    net = disc.network
    w = disc.weights
    H = disc.horizon
    q = disc.q
    N, nE = len(net.nodes), len(net.edges)
    tau = disc.edge_steps.astype(float)
    tau_max = int(disc.edge_steps.max(initial=1))
    length = np.array([e.length_km for e in net.edges])
    A_tail = sp.csr_matrix((np.ones(nE), (disc.edge_tail, np.arange(nE))), shape=(N, nE))
    A_head = sp.csr_matrix((np.ones(nE), (disc.edge_head, np.arange(nE))), shape=(N, nE))
    drive_unit = disc.drive_step_cost + w.congestion_quadratic
    cons: list[cp.Constraint] = []
    obj: list[cp.Expression] = []
    constant = 0.0
    v_const = np.zeros((H, nE))
    v_terms: list[cp.Expression] = []
    station_rows = disc.station_nodes
    u_terms: dict[int, list[cp.Expression]] = {n: [] for n in station_rows}
    cars: list[_CarVars] = []
    fixed: list[CarSetup] = []
    big_m: dict[str, float] = {}
    n_active = 0
    for setup in setups:
        t = setup.tables
        car = setup.car
        values = cost_to_go(disc, car.vehicle, setup.dest, setup.arrival_level)
        if setup.entry_edge is not None:
            e0 = setup.entry_edge
            inside = min(setup.entry_steps, H)
            v_const[:inside, e0] += 1
            constant += disc.drive_step_cost * inside
            if setup.entry_steps > H:  # on its current edge for the whole horizon
                constant += drive_unit * (setup.entry_steps - H) + float(values[setup.start_node, setup.start_level])
                fixed.append(setup)
                continue
        s0 = min(setup.start_step, H)
        T = H - s0
        if T == 0:  # pending (or still driving) until H: its state at H is given
            constant += float(values[setup.start_node, setup.start_level])
            fixed.append(setup)
            continue
        n_active += 1
        lmin, lmax = t.lmin, t.lmax
        fl = setup.arrival_level
        dest = setup.dest
        cvec = t.consumption.astype(float)
        charge_nodes = [n for n in range(N) if int(t.gain[n].max(initial=0)) > 0]
        _check_gain_lines(disc, setup, charge_nodes)
        gm = np.array([_gmax(disc, setup, n) for n in charge_nodes], dtype=float)
        G = float(gm.max(initial=0.0))
        C = float(cvec.max(initial=0.0))
        tag = car.id
        E = cp.Variable(T + 1, integer=True, name=f"E[{tag}]")
        bw = cp.Variable(T, boolean=True, name=f"beta_wait[{tag}]")
        bc = cp.Variable(T, boolean=True, name=f"beta_charge[{tag}]")
        ba = cp.Variable(T, boolean=True, name=f"beta_arr[{tag}]")
        xi = cp.Variable((T, nE), boolean=True, name=f"xi[{tag}]")
        delta = cp.Variable((T, nE), boolean=True, name=f"delta[{tag}]")
        pos = cp.Variable((T + 1, N), boolean=True, name=f"pos[{tag}]")
        eps = cp.Variable(T + 1, integer=True, name=f"eps[{tag}]")
        dist = cp.Variable(T + 1, name=f"d[{tag}]")
        drive = cp.sum(xi, axis=1)  # beta_drive
        cont = xi - delta  # still on the edge after the step
        mid = cp.hstack([cp.Constant(np.zeros(1)), cp.sum(cont, axis=1)])  # part-way along an edge at t
        cons += [lmin <= E, lmax >= E, E[0] == setup.start_level]
        cons += [bw + bc + ba + drive == 1]
        cons += [cp.sum(pos, axis=1) + mid == 1, pos[0, setup.start_node] == 1]
        cons += [delta <= xi]
        cons += [xi <= pos[:T] @ A_tail + cp.reshape(mid[:T], (T, 1), order="C") @ np.ones((1, nE))]
        if T > 1:
            cons += [xi[1:] >= cont[:-1]]
            dep = cp.vstack([xi[0:1], xi[1:] - cont[:-1]])
        else:
            dep = xi
        cons += [pos[1:] == pos[:T] - dep @ A_tail.T + delta @ A_head.T]
        # Edge-progress counter.
        cons += [eps >= 0, eps <= tau_max - 1, eps[0] == 0, eps >= mid, eps <= (tau_max - 1) * mid]
        cons += [eps[1:] == eps[:T] + drive - delta @ tau]
        eps_col = cp.reshape(eps[:T], (T, 1), order="C") @ np.ones((1, nE))
        m_eps = np.broadcast_to(tau_max - tau, (T, nE))  # big-M of "on e => eps <= tau_e - 1"
        cons += [eps_col <= np.broadcast_to(tau - 1, (T, nE)) + cp.multiply(m_eps, 1 - xi)]
        cons += [eps[T] <= (tau - 1) + cp.multiply(tau_max - tau, 1 - cont[T - 1])]
        cons += [dist[0] == 0.0, dist[1:] == dist[:T] + xi @ (length / tau)]
        # Arrival: absorbing, only at the destination with enough energy, and forced there.
        cons += [ba <= pos[:T, dest]]
        if T > 1:
            cons += [ba[1:] >= ba[:-1]]
        cons += [E[:T] >= lmin + (fl - lmin) * ba]
        cons += [E[:T] <= fl - 1 + (lmax - fl + 1) * (1 - pos[:T, dest] + ba)]
        # Charging.
        ch = dE = None
        dE_tot: cp.Expression = cp.Constant(np.zeros(T))
        if not charge_nodes:  # nowhere to charge: the charging mode is off
            cons.append(bc == 0)
        else:
            S = len(charge_nodes)
            ch = cp.Variable((T, S), boolean=True, name=f"ch[{tag}]")
            dE = cp.Variable((T, S), integer=True, name=f"dE[{tag}]")
            cons += [ch <= pos[:T, charge_nodes], cp.sum(ch, axis=1) == bc, dE >= ch,
                     dE <= cp.multiply(np.broadcast_to(gm, (T, S)), ch)]
            dE_tot = cp.sum(dE, axis=1)
            a_cv, b_cv = _cv_line(disc, setup)
            m_cv = max(0.0, b_cv * lmax - a_cv)
            if a_cv - b_cv * lmax < G:  # the CV limit binds somewhere
                cons += [dE_tot <= a_cv - b_cv * E[:T] + m_cv * (1 - bc)]
            big_m.setdefault("cv", m_cv)
            price = disc.price[charge_nodes][:, s0:H].T  # (T, S)
            obj.append(cp.sum(cp.multiply(price * q, dE)))
            sel = _selection(H, s0, T)
            for j, n in enumerate(charge_nodes):
                u_terms.setdefault(n, []).append(sel @ ch[:, j])
            veh = car.vehicle
            A_deg = veh.degradation_a * q * q / disc.ts_h
            B_deg = veh.degradation_b * q
            C_deg = veh.degradation_c * disc.ts_h
            obj.append(disc.charge_time_cost * cp.sum(bc) + B_deg * cp.sum(dE_tot) + C_deg * cp.sum(bc))
            if A_deg > 0:
                if quadratic:
                    obj.append(A_deg * cp.sum_squares(dE_tot))
                elif G >= 2:
                    s_deg = cp.Variable(T, nonneg=True, name=f"deg_excess[{tag}]")
                    for j in range(1, int(G)):
                        cons.append(s_deg >= 2 * j * dE_tot - j * j - j)
                    obj.append(A_deg * (cp.sum(dE_tot) + cp.sum(s_deg)))
                else:
                    obj.append(A_deg * cp.sum(dE_tot))
        # Switched energy dynamics (big-M, per mode).
        dif = E[1:] - E[:T]
        stay = bw + ba + cp.sum(cont, axis=1)
        cons += [dif <= G * (1 - stay), dif >= -C * (1 - stay)]
        cons += [dif - dE_tot <= G * (1 - bc), dif - dE_tot >= -C * (1 - bc)]
        dif_col = cp.reshape(dif, (T, 1), order="C") @ np.ones((1, nE))
        cvec_b = np.broadcast_to(cvec, (T, nE))
        cons += [dif_col + cvec_b <= cp.multiply(np.broadcast_to(G + cvec, (T, nE)), 1 - delta),
                 dif_col + cvec_b >= -cp.multiply(np.broadcast_to(C - cvec, (T, nE)), 1 - delta)]
        big_m.update(energy_up=max(big_m.get("energy_up", 0.0), G), energy_down=max(big_m.get("energy_down", 0.0), C),
                     eps=float(tau_max - 1))
        # Terminal state one-hot over finite V.
        pairs = [(n, lv) for n in range(N) for lv in range(lmin, lmax + 1) if np.isfinite(values[n, lv])]
        z = cp.Variable(len(pairs), boolean=True, name=f"z[{tag}]")
        zn = sp.csr_matrix((np.ones(len(pairs)), ([p[0] for p in pairs], np.arange(len(pairs)))), shape=(N, len(pairs)))
        zl = np.array([p[1] for p in pairs], dtype=float)
        zv = np.array([values[p] for p in pairs])
        last = cont[T - 1]
        cons += [zn @ z == pos[T] + A_head @ last, zl @ z == E[T] - cvec @ last]
        obj.append(zv @ z + drive_unit * (tau @ last - eps[T]))
        # Time costs and waiting.
        obj.append(disc.drive_step_cost * cp.sum(drive))
        v_terms.append(_selection(H, s0, T) @ xi)
        W = cp.sum(bw)
        w0 = car.waited_steps
        if w.waiting_quadratic > 0:
            if quadratic:
                obj.append(w.waiting_quadratic * (cp.square(W + w0) - w0 * w0))
            else:
                obj.append(w.waiting_quadratic * (2 * w0 + 1) * W)
                if T >= 2:
                    s_w = cp.Variable(nonneg=True, name=f"wait_excess[{tag}]")
                    cons += [s_w >= 2 * j * W - j * j - j for j in range(1, T)]
                    obj.append(w.waiting_quadratic * s_w)
        cars.append(_CarVars(setup, s0, T, E, bw, bc, ba, xi, delta, pos, eps, dist, ch, dE, z, pairs, charge_nodes))
    # Congestion v(e, k).
    if w.congestion_quadratic > 0:
        v = sum(v_terms, cp.Constant(v_const)) if v_terms else cp.Constant(v_const)
        vmax = len(setups)
        if quadratic or not v_terms:
            obj.append(w.congestion_quadratic * cp.sum_squares(v))
        else:
            obj.append(w.congestion_quadratic * cp.sum(v))
            if vmax >= 2:
                s_v = cp.Variable((H, nE), nonneg=True, name="congestion_excess")
                for j in range(1, vmax):
                    cons.append(s_v >= 2 * j * v - j * j - j)
                obj.append(w.congestion_quadratic * cp.sum(s_v))
    # Stations: capacity and deviation.
    for n in station_rows:
        S = float(disc.chargers[n])
        target = w.preferred_utilisation * S
        terms = u_terms.get(n, [])
        if not terms:
            constant += w.station_deviation * target * H
            continue
        U = sum(terms[1:], terms[0])
        cons.append(U <= S)
        dev = cp.Variable(H, name=f"station_dev[{net.nodes[n].id}]")
        cons += [dev >= U - target, dev >= target - U]
        obj.append(w.station_deviation * cp.sum(dev))
    objective = cp.Minimize(sum(obj, cp.Constant(constant)))
    return _Model(cp.Problem(objective, cons), cars, fixed, constant, big_m)


@dataclass
class _Outcome:
    status: str
    value: float | None
    sol: list[dict[str, np.ndarray]] | None
    bound: float | None
    solve_seconds: float


def _run(model: _Model, backend: str, time_limit: float, mip_gap: float) -> _Outcome:
    t0 = time.perf_counter()
    prob = model.problem
    with warnings.catch_warnings():  # a time-limited run is reported through the status, not a warning
        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        if backend == "highs":
            prob.solve(solver=cp.HIGHS, time_limit=float(time_limit), mip_rel_gap=mip_gap, threads=1, random_seed=0,
                       output_flag=False)
        elif backend == "scip":
            prob.solve(solver=cp.SCIP, scip_params={"limits/time": float(time_limit), "limits/gap": mip_gap,
                                                    "parallel/maxnthreads": 1})
        else:
            raise ValueError(f"unknown backend {backend!r}")
    elapsed = time.perf_counter() - t0
    value = prob.value
    if value is None or not np.isfinite(value) or any(cv.E.value is None for cv in model.cars):
        return _Outcome(prob.status, None, None, None, elapsed)
    sol = []
    for cv in model.cars:
        d: dict[str, np.ndarray] = {}
        for name in ("E", "bw", "bc", "ba", "xi", "delta", "pos", "eps", "dE"):
            var = getattr(cv, name)
            raw = np.zeros((cv.T, 0)) if var is None else np.asarray(var.value, dtype=float)
            if np.abs(raw - np.rint(raw)).max(initial=0.0) > 1e-5:  # values of no incumbent
                return _Outcome(prob.status, None, None, None, elapsed)
            d[name] = np.rint(raw).astype(np.int64)
        sol.append(d)
    bound = None
    stats = prob.solver_stats
    info = getattr(stats, "extra_stats", None) if stats is not None else None
    if backend == "highs" and info is not None:
        raw = getattr(info, "objective_function_value", None)
        dual = getattr(info, "mip_dual_bound", None)
        if raw is not None and dual is not None and np.isfinite(dual):
            bound = float(dual) + (float(value) - float(raw))
    elif backend == "scip" and prob.status == cp.OPTIMAL:
        bound = float(value)
    return _Outcome(prob.status, float(value), sol, bound, elapsed)


def _moves(cv: _CarVars, sol: dict[str, np.ndarray], H: int) -> list[tuple[ArcKind, int, int, int]]:
    """(kind, k, node or edge, dlevel) of each move from the car's first free step to the end."""
    out: list[tuple[ArcKind, int, int, int]] = []
    t = 0
    while t < cv.T:
        k = cv.s0 + t
        node = int(np.argmax(sol["pos"][t]))
        if sol["ba"][t]:
            out.append((ArcKind.ARRIVE, k, node, 0))
            return out
        if sol["bw"][t]:
            out.append((ArcKind.WAIT, k, node, 0))
            t += 1
        elif sol["bc"][t]:
            j = int(np.argmax(sol["dE"][t]))
            out.append((ArcKind.CHARGE, k, cv.charge_nodes[j], int(sol["dE"][t, j])))
            t += 1
        else:
            e = int(np.argmax(sol["xi"][t]))
            out.append((ArcKind.DRIVE, k, e, 0))
            done = np.flatnonzero(sol["delta"][t:, e])
            if done.size == 0:  # still on the edge at H
                return out
            t += int(done[0]) + 1
    return out


def _matches(graph: CarGraph, a: int, kind: ArcKind, k: int | None, ref: int, d: int | None) -> bool:
    """Whether arc a is the move (kind, start step k, edge or node ref, level change d)."""
    if graph.kind[a] != kind or (k is not None and graph.k[a] != k):
        return False
    if kind == ArcKind.DRIVE:
        return bool(graph.edge[a] == ref)
    return bool(graph.node[a] == ref and (d is None or graph.dlevel[a] == d))


def _path_on_graph(graph: CarGraph, moves: list[tuple[ArcKind, int, int, int]], end_node: int) -> CarPath:
    """Follow the moves on the car's time-node-energy graph from its source (the forced rest of its
    current edge first), then the terminal arc (arrive or pay the cost-to-go at H)."""
    out: dict[int, list[int]] = {}
    for a in range(graph.n_arcs):
        out.setdefault(int(graph.tail[a]), []).append(a)
    setup = graph.setup
    wanted: list[tuple[tuple[ArcKind, ...], int | None, int, int | None]] = []
    if setup.entry_edge is not None:
        wanted.append(((ArcKind.DRIVE,), 0, setup.entry_edge, None))
    for kind, k, ref, d in moves:
        wanted.append(((kind,), k, ref, d if kind == ArcKind.CHARGE else None))
    wanted.append(((ArcKind.ARRIVE, ArcKind.END), None, end_node, None))
    arcs: list[int] = []
    s = graph.source
    for kinds, k, ref, d in wanted:
        if s == graph.sink:
            break
        found = [a for a in out.get(s, []) if any(_matches(graph, a, kd, k, ref, d) for kd in kinds)]
        if not found:
            raise RuntimeError(f"mld: car {setup.car.id}: no arc for move {kinds[0].name} k={k} at state {s}")
        arcs.append(found[0])
        s = int(graph.head[found[0]])
    if s != graph.sink:
        raise RuntimeError(f"mld: car {setup.car.id}: the solution does not end at the sink")
    return CarPath(graph, np.array(arcs, dtype=np.int64))


def _paths(disc: Discretisation, setups: list[CarSetup], model: _Model,
           sol: list[dict[str, np.ndarray]]) -> list[CarPath]:
    """Each car's solution as a path of its (bound-unpruned) time-node-energy graph."""
    by_id = {cv.setup.car.id: (cv, s) for cv, s in zip(model.cars, sol, strict=True)}
    paths: list[CarPath] = []
    for setup in setups:
        graph = build_car_graph(disc, setup)
        if setup.car.id in by_id:
            cv, s = by_id[setup.car.id]
            end_node = int(np.argmax(s["pos"][cv.T]))
            paths.append(_path_on_graph(graph, _moves(cv, s, disc.horizon), end_node))
        else:  # no decision inside the horizon
            paths.append(_path_on_graph(graph, [], setup.start_node))
    return paths


def solve_mld(problem: Problem, *, time_limit: float = 60.0, backend: str = "highs", mip_gap: float = 1e-7,
              hard_deadline: bool = True) -> Schedule:
    """Optimal schedule of the paper's big-M MLD model (or the incumbent with bound on time-out)."""
    t0 = time.perf_counter()
    disc = Discretisation(problem)
    setups, unserved = split_cars(disc)
    name = "mld" if backend == "highs" else f"mld-{backend}"
    notes = [f"paper's big-M MLD model, energy step {problem.energy_step_kwh} kWh, backend {backend}"]
    if not setups:
        return assemble_schedule(disc, [], unserved, solver=name,
                                 status=Status(TerminationCondition.OPTIMAL, "no car to plan"), objective=None,
                                 bound=None, wall_seconds=time.perf_counter() - t0, notes=notes)
    model = _build(disc, setups, quadratic=(backend == "scip"))
    notes.append("big-M: " + ", ".join(f"{k}={v:g}" for k, v in sorted(model.big_m.items())))
    try:
        out = solve_within(lambda limit: _run(model, backend, limit, mip_gap), time_limit, t0, hard=hard_deadline)
    except DeadlineExceeded as exc:
        return assemble_schedule(disc, [], unserved, solver=name,
                                 status=Status(TerminationCondition.NO_SOLUTION, f"killed: {exc}"), objective=None,
                                 bound=None, wall_seconds=time.perf_counter() - t0, notes=notes)
    wall = time.perf_counter() - t0
    if out.sol is None or out.value is None:
        term = TerminationCondition.INFEASIBLE if out.status == cp.INFEASIBLE else TerminationCondition.NO_SOLUTION
        return assemble_schedule(disc, [], unserved, solver=name, status=Status(term, f"cvxpy status {out.status}"),
                                 objective=None, bound=None, wall_seconds=wall, notes=notes)
    try:
        paths = _paths(disc, setups, model, out.sol)
    except RuntimeError as exc:  # a time-limited run may hold values that are no plan
        return assemble_schedule(disc, [], unserved, solver=name,
                                 status=Status(TerminationCondition.NO_SOLUTION, f"cvxpy status {out.status}: {exc}"),
                                 objective=None, bound=None, wall_seconds=wall, notes=notes)
    optimal = out.status == cp.OPTIMAL
    bound = out.bound if out.bound is not None else (out.value if optimal else None)
    if optimal and (bound is None or out.value - bound <= mip_gap * max(1.0, abs(out.value)) + 1e-6):
        term = TerminationCondition.OPTIMAL
    else:
        term = TerminationCondition.TIME_LIMIT
    notes.append(f"solver time {out.solve_seconds:.3f} s, {model.problem.size_metrics.num_scalar_variables} variables")
    sched = assemble_schedule(disc, paths, unserved, solver=name, status=Status(term, f"cvxpy status {out.status}"),
                              objective=out.value, bound=bound, wall_seconds=time.perf_counter() - t0, notes=notes)
    if abs(sched.costs.total - out.value) > 1e-6 * max(1.0, abs(out.value)):
        sched.notes.append(f"warning: solver objective {out.value:.9g} != repriced plan {sched.costs.total:.9g}")
    return sched
