"""An independent plan checker: replays each car's timeline against docs/model.md and reprices it.

It rebuilds every state, move, count and cost term from the Schedule's timelines and the Problem
alone (not from plan.py, timegraph.py or the solvers), so a bug in plan assembly or in a solver
shows up as a violation. Only the definitions are shared: the level arithmetic of discretise.py
and the terminal value V of costtogo.cost_to_go.

Violation codes (stable): problem_mismatch, unknown_car, missing_car, duplicate_car, unserved,
timeline_length, mode, initial_state, adjacency, travel_time, energy_dynamics, energy_bounds,
charge_rate, no_station, arrival, final_state, terminal, capacity, station_occupancy,
cost_mismatch, objective_mismatch.

Conventions checked: a car's state at step k is its node and level (energy_kwh / q) for a
non-driving step; a drive's consumption is booked on arrival at the head; a car still on an edge
at step H reports as final energy its level on reaching the head (the level V is evaluated at).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from solver_core.costtogo import cost_to_go
from solver_core.discretise import CarSetup, Discretisation
from solver_core.problem import Problem
from solver_core.schedule import COST_TERMS, CarPlan, CostBreakdown, Mode, Schedule, TimelineStep

_LEVEL_TOL = 1e-6  # energies are multiples of q up to this fraction of q


@dataclass(frozen=True)
class Violation:
    """One broken rule: a stable `code`, where (car, step; None when global) and a readable message."""

    code: str
    car_id: str | None
    step: int | None
    message: str


@dataclass
class _Replay:
    """What replaying one car's timeline yields: its costs, counts and where it ends."""

    cost: CostBreakdown = field(default_factory=CostBreakdown)
    drive_steps: list[tuple[int, int]] = field(default_factory=list)  # (edge, k)
    charge_steps: list[tuple[int, int]] = field(default_factory=list)  # (node, k)
    waits: int = 0
    arrival_step: int | None = None
    final_level: int | None = None
    final_node: int | None = None
    final_edge: int | None = None
    final_remaining: int = 0


class _Checker:
    """Holds the problem's tables and the violations found so far."""

    def __init__(self, problem: Problem, schedule: Schedule, rel_tol: float) -> None:
        self.problem = problem
        self.schedule = schedule
        self.rel_tol = rel_tol
        self.disc = Discretisation(problem)
        self.net = problem.network
        self.q = problem.energy_step_kwh
        self.H = problem.horizon
        self.out: list[Violation] = []

    def add(self, code: str, car: str | None, step: int | None, message: str) -> None:
        self.out.append(Violation(code, car, step, message))

    def close(self, a: float, b: float) -> bool:
        """Equal up to the relative tolerance (on max(1, |b|))."""
        return abs(a - b) <= self.rel_tol * max(1.0, abs(b))

    def level_of(self, energy_kwh: float) -> tuple[int, bool]:
        """The level an energy stands for, and whether it is a whole number of levels."""
        x = energy_kwh / self.q
        lv = round(x)
        return int(lv), abs(x - lv) <= _LEVEL_TOL

    # ----------------------------------------------------------------------------------- cars
    def run(self) -> list[Violation]:
        """Every check, in a stable order."""
        s, p = self.schedule, self.problem
        if s.horizon != p.horizon or not math.isclose(s.step_minutes, p.step_minutes) or not math.isclose(
            s.energy_step_kwh, p.energy_step_kwh
        ):
            self.add("problem_mismatch", None, None,
                     f"schedule has H={s.horizon}, Ts={s.step_minutes}, q={s.energy_step_kwh}; problem has "
                     f"H={p.horizon}, Ts={p.step_minutes}, q={p.energy_step_kwh}")
        setups = {st.car.id: st for st in self.disc.cars}
        seen: dict[str, int] = {}
        for cid in [c.car_id for c in s.cars] + [u.car_id for u in s.unserved]:
            seen[cid] = seen.get(cid, 0) + 1
            if cid not in setups:
                self.add("unknown_car", cid, None, f"car {cid!r} is not in the problem")
        for cid, n in seen.items():
            if n > 1 and cid in setups:
                self.add("duplicate_car", cid, None, f"car {cid!r} is listed {n} times (plans + unserved)")
        for cid in setups:
            if cid not in seen:
                self.add("missing_car", cid, None, f"car {cid!r} is neither planned nor unserved")
        for u in s.unserved:
            if u.car_id in setups and self._plannable(setups[u.car_id]):
                self.add("unserved", u.car_id, None,
                         f"car {u.car_id!r} is listed unserved ({u.reason}) but a feasible plan exists")
        replays: list[tuple[CarPlan, CarSetup, _Replay]] = []
        for plan in s.cars:
            setup = setups.get(plan.car_id)
            if setup is None:
                continue
            rep = self._replay(plan, setup)
            if rep is not None:
                replays.append((plan, setup, rep))
        self._coupled(replays)
        return self.out

    def _plannable(self, setup: CarSetup) -> bool:
        """Whether the car has any plan: a start within bounds from which the destination is reachable.

        Waiting is always allowed, so any start with a finite-cost way to the destination yields a
        feasible plan (wait and pay V at H). Checked by a plain search over (node, level).
        """
        t = setup.tables
        if setup.initial_level < t.lmin or setup.start_level < t.lmin:
            return False
        disc, dest, need = self.disc, setup.dest, setup.arrival_level
        start = (setup.start_node, setup.start_level)
        seen = {start}
        todo = deque([start])
        while todo:
            n, lv = todo.popleft()
            if n == dest and lv >= need:
                return True
            nxt = [(n, lv + d) for d in range(1, int(t.gain[n][lv]) + 1)]
            for e in self.net.out_edges[n]:
                nxt.append((int(disc.edge_head[e]), lv - int(t.consumption[e])))
            for state in nxt:
                if state[1] >= t.lmin and state not in seen:
                    seen.add(state)
                    todo.append(state)
        return False

    def _replay(self, plan: CarPlan, setup: CarSetup) -> _Replay | None:
        """Walk the timeline step by step, checking every move; None if it cannot be replayed."""
        cid, H, q, net, disc = plan.car_id, self.H, self.q, self.net, self.disc
        tl = plan.timeline
        if len(tl) != H:
            self.add("timeline_length", cid, None, f"timeline has {len(tl)} steps, expected {H}")
            return None
        t = setup.tables
        w = self.problem.weights
        ts = disc.ts_h
        rep = _Replay()
        dep = 0 if setup.entry_edge is not None else setup.start_step
        origin = setup.start_node
        # Current state: ("node", n, level) | ("edge", e, done, tau, dep_level, levels) | ("arrived", n, level)
        # | ("lost",) after an unknown edge (resynchronised at the next node step).
        if setup.entry_edge is not None:
            state: tuple = ("edge", setup.entry_edge, 0, setup.entry_steps, setup.initial_level, setup.entry_levels)
        else:
            state = ("node", origin, setup.initial_level)
        pending_ok = True
        for k, s in enumerate(tl):
            if s.k != k:
                self.add("timeline_length", cid, k, f"step {k} is labelled k={s.k}")
            self._fields(cid, k, s)
            if k == 0:
                self._initial(cid, setup, s)
            if s.mode is Mode.DRIVING:
                eidx = net.edge_index.get(tuple(s.edge)) if s.edge is not None else None
                if eidx is not None:
                    rep.drive_steps.append((eidx, k))
                    rep.cost.driving += w.value_of_time_driving * ts
            if s.mode is not Mode.PENDING:
                pending_ok = False
            elif not pending_ok or k >= dep:
                self.add("mode", cid, k, f"pending at step {k}: only allowed before departure step {dep}")
            if s.mode is not Mode.PENDING and k < dep:
                self.add("mode", cid, k, f"mode {s.mode.value} before the earliest departure step {dep}")
            kind = state[0]
            if kind == "edge":
                _, e, done, tau, l_dep, c = state
                edge = net.edges[e]
                if s.mode is Mode.DRIVING and s.edge is not None and tuple(s.edge) == (edge.tail, edge.head):
                    lo, hi = (l_dep - c) * q, l_dep * q
                    if not (lo - _LEVEL_TOL * q <= s.energy_kwh <= hi + _LEVEL_TOL * q):
                        self.add("energy_dynamics", cid, k, f"energy {s.energy_kwh:g} kWh on edge "
                                 f"{edge.tail}->{edge.head} outside [{lo:g}, {hi:g}]")
                    done += 1
                    state = ("edge", e, done, tau, l_dep, c)
                    if done == tau:
                        state = self._reach_head(cid, k + 1, e, l_dep - c, t.lmin)
                    continue
                self.add("travel_time", cid, k,
                         f"left edge {edge.tail}->{edge.head} after {done} of {tau} steps")
                state = self._resync(s)
                kind = state[0]
            if kind == "lost":
                if s.mode is Mode.DRIVING:
                    continue
                state = self._resync(s)
                kind = state[0]
            if kind == "arrived":
                _, n, lv = state
                lv_s, _ = self.level_of(s.energy_kwh)
                if s.mode is Mode.ARRIVED and s.node == net.nodes[n].id and lv_s == lv:
                    continue
                self.add("arrival", cid, k, f"arrived is absorbing: step {k} is {s.mode.value} at {s.node}")
                state = self._resync(s)
                if state[0] != "node":
                    continue
            state = self._node_step(cid, k, s, state, setup, rep)
        self._final(plan, setup, rep, state)
        return rep

    def _fields(self, cid: str, k: int, s: TimelineStep) -> None:
        """A driving step names an edge and no node, any other step a node and no edge."""
        if s.mode is Mode.DRIVING:
            if s.edge is None or s.node is not None:
                self.add("mode", cid, k, f"driving step must have an edge and no node (edge={s.edge}, node={s.node})")
        elif s.node is None or s.edge is not None:
            self.add("mode", cid, k, f"{s.mode.value} step must have a node and no edge (node={s.node}, edge={s.edge})")
        if s.mode is not Mode.CHARGING and abs(s.charge_kwh) > _LEVEL_TOL * self.q:
            self.add("energy_dynamics", cid, k, f"{s.mode.value} step charges {s.charge_kwh:g} kWh")

    def _initial(self, cid: str, setup: CarSetup, s: TimelineStep) -> None:
        """Step 0 is the observed state: same node or edge, level floor(E/q)."""
        st, net = setup.car.state, self.net
        if setup.entry_edge is not None:
            ok = s.mode is Mode.DRIVING and s.edge is not None and tuple(s.edge) == tuple(st.edge or ())
            where = f"on edge {st.edge}"
        else:
            ok = s.mode is not Mode.DRIVING and s.node == st.node
            if s.mode is Mode.DRIVING and s.edge is not None:
                e = net.edge_index.get(tuple(s.edge))
                ok = e is not None and net.edges[e].tail == st.node
            where = f"at node {st.node}"
        if not ok:
            self.add("initial_state", cid, 0, f"step 0 must start {where}; got {s.mode.value} {s.node or s.edge}")
        if not math.isclose(s.energy_kwh, setup.initial_level * self.q, abs_tol=_LEVEL_TOL * self.q):
            self.add("initial_state", cid, 0,
                     f"step 0 energy {s.energy_kwh:g} kWh, observed level gives {setup.initial_level * self.q:g} kWh")

    def _reach_head(self, cid: str, k: int, e: int, level: int, lmin: int) -> tuple:
        """The state on reaching an edge's head at step k (arrival level must respect the reserve)."""
        if level < lmin:
            self.add("energy_bounds", cid, k, f"arrives at {self.net.edges[e].head} with level {level} < lmin {lmin}")
        return ("node", int(self.disc.edge_head[e]), level)

    def _resync(self, s: TimelineStep) -> tuple:
        """Adopt the timeline's own claim after a violation, so one error is reported once."""
        lv, _ = self.level_of(s.energy_kwh)
        if s.mode is Mode.DRIVING:
            e = self.net.edge_index.get(tuple(s.edge)) if s.edge is not None else None
            if e is None:
                return ("lost",)
            return ("node", int(self.disc.edge_tail[e]), lv)
        if s.node is None or not self.net.has_node(s.node):
            return ("lost",)
        n = self.net.node_index(s.node)
        return ("arrived", n, lv) if s.mode is Mode.ARRIVED else ("node", n, lv)

    def _node_step(self, cid: str, k: int, s: TimelineStep, state: tuple, setup: CarSetup, rep: _Replay) -> tuple:
        """One step from a node state; returns the state at k+1."""
        net, disc, q, t = self.net, self.disc, self.q, setup.tables
        _, n, lv = state
        lv_s, whole = self.level_of(s.energy_kwh)
        if not whole:
            self.add("energy_dynamics", cid, k, f"energy {s.energy_kwh:g} kWh at a node is not a multiple of q={q:g}")
        if lv_s != lv:
            if k > 0:  # step 0 is reported as initial_state
                self.add("energy_dynamics", cid, k,
                         f"energy {s.energy_kwh:g} kWh at step {k}, the previous step leaves {lv * q:g} kWh")
            lv = lv_s
        if not t.lmin <= lv <= t.lmax:
            self.add("energy_bounds", cid, k, f"level {lv} outside [{t.lmin}, {t.lmax}] at step {k}")
        if s.mode is not Mode.DRIVING and s.node != net.nodes[n].id:
            if k > 0:
                self.add("adjacency", cid, k, f"at node {net.nodes[n].id} but step {k} claims node {s.node}")
            if s.node is None or not net.has_node(s.node):
                return ("lost",)
            n = net.node_index(s.node)
        at_goal = n == setup.dest and lv >= setup.arrival_level
        if at_goal and s.mode not in (Mode.ARRIVED, Mode.PENDING):
            self.add("arrival", cid, k, f"at destination with level {lv} >= {setup.arrival_level} but {s.mode.value}")
        if s.mode is Mode.PENDING:
            return ("node", n, lv)
        if s.mode is Mode.WAITING:
            rep.waits += 1
            return ("node", n, lv)
        if s.mode is Mode.ARRIVED:
            if not at_goal:
                self.add("arrival", cid, k, f"arrived at {net.nodes[n].id} with level {lv}; needs destination "
                         f"{net.nodes[setup.dest].id} and level >= {setup.arrival_level}")
            rep.arrival_step = k
            return ("arrived", n, lv)
        if s.mode is Mode.CHARGING:
            return self._charge(cid, k, s, n, lv, setup, rep)
        # Driving from node n.
        e = net.edge_index.get(tuple(s.edge)) if s.edge is not None else None
        if e is None:
            self.add("adjacency", cid, k, f"edge {s.edge} does not exist")
            return ("lost",)
        edge = net.edges[e]
        if edge.tail != net.nodes[n].id:
            self.add("adjacency", cid, k, f"drives {edge.tail}->{edge.head} but is at node {net.nodes[n].id}")
        tau, c = int(disc.edge_steps[e]), int(t.consumption[e])
        if tau == 1:
            return self._reach_head(cid, k + 1, e, lv - c, t.lmin)
        return ("edge", e, 1, tau, lv, c)

    def _charge(self, cid: str, k: int, s: TimelineStep, n: int, lv: int, setup: CarSetup, rep: _Replay) -> tuple:
        """A charging step at node n from level lv: station, rate limit g_n(l), costs."""
        net, disc, q, t = self.net, self.disc, self.q, setup.tables
        w, ts, veh = self.problem.weights, disc.ts_h, setup.car.vehicle
        station = net.nodes[n].station
        if station is None or station.chargers < 1:
            self.add("no_station", cid, k, f"charges at node {net.nodes[n].id}, which has no usable station")
        d, whole = self.level_of(s.charge_kwh)
        if not whole:
            self.add("charge_rate", cid, k, f"charges {s.charge_kwh:g} kWh, not a multiple of q={q:g}")
        g = int(t.gain[n][lv]) if 0 <= lv <= t.lmax else 0
        if station is not None and station.chargers >= 1 and not 1 <= d <= g:
            self.add("charge_rate", cid, k, f"charges {d} levels at level {lv}; allowed 1..{g}")
        rep.charge_steps.append((n, k))
        kwh = s.charge_kwh
        rep.cost.charging_time += w.value_of_time_charging * ts
        rep.cost.electricity += float(disc.price[n, k]) * kwh
        p = kwh / ts
        if p > 0:
            rep.cost.degradation += (veh.degradation_a * p * p + veh.degradation_b * p + veh.degradation_c) * ts
        return ("node", n, lv + d)

    def _final(self, plan: CarPlan, setup: CarSetup, rep: _Replay, state: tuple) -> None:
        """The state at step H: arrival, terminal cost-to-go, and the plan's summary fields."""
        cid, net, disc, q, t, H = plan.car_id, self.net, self.disc, self.q, setup.tables, self.H
        w = self.problem.weights
        values = cost_to_go(disc, setup.car.vehicle, setup.dest, setup.arrival_level)
        kind = state[0]
        if kind == "node":
            _, n, lv = state
            rep.final_node, rep.final_level = n, lv
            if not t.lmin <= lv <= t.lmax:
                self.add("energy_bounds", cid, H, f"level {lv} outside [{t.lmin}, {t.lmax}] at step H={H}")
            if n == setup.dest and lv >= setup.arrival_level:
                rep.arrival_step = H
            else:
                v = float(values[n, lv]) if 0 <= lv <= t.lmax else math.inf
                if not math.isfinite(v):
                    self.add("terminal", cid, H, f"ends at {net.nodes[n].id} level {lv}, destination unreachable")
                else:
                    rep.cost.terminal = v
        elif kind == "edge":
            _, e, done, tau, l_dep, c = state
            head, lv = int(disc.edge_head[e]), l_dep - c
            rep.final_edge, rep.final_remaining, rep.final_level = e, tau - done, lv
            if lv < t.lmin:
                self.add("energy_bounds", cid, H, f"would reach {net.nodes[head].id} with level {lv} < lmin {t.lmin}")
            v = float(values[head, lv]) if 0 <= lv <= t.lmax else math.inf
            if not math.isfinite(v):
                self.add("terminal", cid, H, f"on edge at H, destination unreachable from {net.nodes[head].id}")
            else:
                rep.cost.terminal = (w.value_of_time_driving * disc.ts_h + w.congestion_quadratic) * (tau - done) + v
        elif kind == "arrived":
            _, n, lv = state
            rep.final_node, rep.final_level = n, lv
        w0 = setup.car.waited_steps
        rep.cost.waiting = w.waiting_quadratic * ((w0 + rep.waits) ** 2 - w0**2)
        # The plan's summary fields.
        arrived = rep.arrival_step is not None
        if plan.arrived != arrived or plan.arrival_step != rep.arrival_step:
            self.add("arrival", cid, rep.arrival_step,
                     f"plan says arrived={plan.arrived} at {plan.arrival_step}; "
                     f"timeline gives arrived={arrived} at {rep.arrival_step}")
        elif arrived:
            e_arr = rep.final_level * q if rep.final_level is not None else None
            if plan.arrival_energy_kwh is None or e_arr is None or not math.isclose(
                plan.arrival_energy_kwh, e_arr, abs_tol=_LEVEL_TOL * q
            ):
                self.add("arrival", cid, rep.arrival_step,
                         f"arrival energy {plan.arrival_energy_kwh} kWh, timeline gives {e_arr} kWh")
        if rep.final_level is not None and not math.isclose(
            plan.final_energy_kwh, rep.final_level * q, abs_tol=_LEVEL_TOL * q
        ):
            self.add("final_state", cid, H,
                     f"final energy {plan.final_energy_kwh:g} kWh, timeline gives {rep.final_level * q:g} kWh")
        if kind in ("node", "arrived", "edge"):
            node_id = net.nodes[rep.final_node].id if rep.final_node is not None else None
            e = rep.final_edge
            edge_id = (net.edges[e].tail, net.edges[e].head) if e is not None else None
            got_edge = tuple(plan.final_edge) if plan.final_edge is not None else None
            if plan.final_node != node_id or got_edge != edge_id or plan.final_remaining_steps != rep.final_remaining:
                self.add("final_state", cid, H,
                         f"plan ends at node={plan.final_node} edge={plan.final_edge} "
                         f"remaining={plan.final_remaining_steps}; timeline gives node={node_id} edge={edge_id} "
                         f"remaining={rep.final_remaining}")

    # ------------------------------------------------------------------------------- coupling
    def _coupled(self, replays: list[tuple[CarPlan, CarSetup, _Replay]]) -> None:
        """Counts over all cars: congestion, station capacity and occupancy, per-car and total costs."""
        disc, net, H, w = self.disc, self.net, self.H, self.problem.weights
        v = np.zeros((len(net.edges), H), dtype=np.int64)
        u = np.zeros((len(net.nodes), H), dtype=np.int64)
        for _, _, rep in replays:
            for e, k in rep.drive_steps:
                v[e, k] += 1
            for n, k in rep.charge_steps:
                u[n, k] += 1
        usable = disc.chargers >= 1  # charging elsewhere is reported as no_station
        for n, k in zip(*np.nonzero((u > disc.chargers[:, None]) & usable[:, None]), strict=True):
            self.add("capacity", None, int(k),
                     f"{u[n, k]} cars charge at {net.nodes[n].id} with {disc.chargers[n]} chargers")
        stations = [i for i, node in enumerate(net.nodes) if node.station is not None]
        reported: dict[str, int] = {}
        for occ in self.schedule.stations:
            reported[occ.station] = reported.get(occ.station, 0) + 1
            if not net.has_node(occ.station) or net.nodes[net.node_index(occ.station)].station is None:
                self.add("station_occupancy", None, None, f"occupancy for {occ.station!r}, which is not a station")
                continue
            n = net.node_index(occ.station)
            if occ.chargers != int(disc.chargers[n]):
                self.add("station_occupancy", None, None,
                         f"{occ.station}: reports {occ.chargers} chargers, network has {disc.chargers[n]}")
            counts = list(occ.charging)
            if len(counts) != H:
                self.add("station_occupancy", None, None, f"{occ.station}: {len(counts)} steps, expected {H}")
                continue
            for k in range(H):
                if counts[k] != u[n, k]:
                    self.add("station_occupancy", None, k,
                             f"{occ.station}: reports {counts[k]} charging, timelines give {u[n, k]}")
        for n in stations:
            c = reported.get(net.nodes[n].id, 0)
            if c != 1:
                self.add("station_occupancy", None, None, f"station {net.nodes[n].id} listed {c} times, expected 1")
        total = CostBreakdown()
        for plan, _, rep in replays:
            for e, k in rep.drive_steps:
                rep.cost.congestion += w.congestion_quadratic * float(v[e, k])
            for term in COST_TERMS:
                got, want = float(getattr(plan.cost, term)), float(getattr(rep.cost, term))
                if not self.close(got, want):
                    self.add("cost_mismatch", plan.car_id, None, f"{term}: plan says {got:.9g}, recomputed {want:.9g}")
            total.add(rep.cost)
        if stations:
            target = w.preferred_utilisation * disc.chargers[stations][:, None]
            total.station = float(w.station_deviation * np.abs(u[stations] - target).sum())
        for term in COST_TERMS:
            got, want = float(getattr(self.schedule.costs, term)), float(getattr(total, term))
            if not self.close(got, want):
                self.add("cost_mismatch", None, None, f"total {term}: schedule says {got:.9g}, recomputed {want:.9g}")
        obj = self.schedule.objective
        if obj is None:
            if self.schedule.cars:
                self.add("objective_mismatch", None, None, "cars are planned but the objective is missing")
        elif not self.close(float(obj), total.total):
            self.add("objective_mismatch", None, None, f"objective {obj:.9g}, recomputed total {total.total:.9g}")


def check_schedule(problem: Problem, schedule: Schedule, *, rel_tol: float = 1e-6) -> list[Violation]:
    """Every way `schedule` breaks docs/model.md for `problem` (empty list: a valid, correctly priced plan)."""
    return _Checker(problem, schedule, rel_tol).run()


def assert_valid(problem: Problem, schedule: Schedule, *, rel_tol: float = 1e-6) -> None:
    """Raise AssertionError listing every violation (for tests)."""
    found = check_schedule(problem, schedule, rel_tol=rel_tol)
    if found:
        lines = [f"[{v.code}] car={v.car_id} step={v.step}: {v.message}" for v in found]
        raise AssertionError(f"{len(found)} violation(s):\n" + "\n".join(lines))
