"""Brute force: enumerate every feasible plan of every car by simulating docs/model.md step by step,
then search the cartesian product of the cars' plans for the cheapest aggregate cost.

Independent of timegraph / dp / plan / exact: it shares only the level arithmetic of
discretise.py (levels, consumption, gain table, edge steps, prices) and the terminal values of
costtogo.cost_to_go, and prices plans with its own cost function. For tiny instances only
(3-4 nodes, 1-3 cars, H <= 6); larger ones raise BruteForceTooLarge.

Exactness of the search:
- plans of one car with the same coupling footprint (the (edge, step) pairs it drives and the
  (station, step) pairs it charges) differ only in their own separable cost, so only the cheapest
  per footprint is kept;
- the objective splits as K + sum_c own_c + w_cong * sum (v^2 - v) + 2 C_bar * sum max(0, U - rho S),
  K = C_bar * rho * sum S * H, own_c = separable cost + waiting + w_cong * driving steps - C_bar *
  charging steps; the two coupled extras are >= 0 and only grow as cars are added, so
  K + partial own + partial extras + the other cars' cheapest own is a valid lower bound
  (branch and bound with plans in increasing own cost).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from solver_core.costtogo import cost_to_go, unreachable_reason
from solver_core.discretise import CarSetup, Discretisation
from solver_core.problem import Problem
from solver_core.schedule import (
    COST_TERMS,
    CarPlan,
    ChargingSlot,
    CostBreakdown,
    Mode,
    RouteStop,
    Schedule,
    StationOccupancy,
    Status,
    TerminationCondition,
    TimelineStep,
    UnservedCar,
)


class BruteForceTooLarge(RuntimeError):
    """The instance has too many plans (or takes too long) for enumeration."""


@dataclass(frozen=True)
class _Plan:
    """One car's plan: its moves, footprint and separable costs."""

    moves: tuple[tuple, ...]  # ("pend", k) | ("wait", k, n) | ("charge", k, n, d) | ("drive", k, e, steps, entry)
    #                          | ("arrive", k, n) | ("end", n, level) | ("cut", e, level_at_head)
    drive: tuple[tuple[int, int], ...]  # (edge, k)
    charge: tuple[tuple[int, int], ...]  # (node, k)
    waits: int
    cost: CostBreakdown  # separable terms (no congestion, no station)
    own: float


class _Enumerator:
    """Every plan of one car, by depth-first simulation of the moves of docs/model.md."""

    def __init__(self, disc: Discretisation, setup: CarSetup, deadline: float, budget: list[int]) -> None:
        self.disc = disc
        self.setup = setup
        self.t = setup.tables
        self.deadline = deadline
        self.budget = budget
        self.values = cost_to_go(disc, setup.car.vehicle, setup.dest, setup.arrival_level)
        w = disc.weights
        self.w = w
        self.H = disc.horizon
        self.ts = disc.ts_h
        self.q = disc.q
        self.step_drive = w.value_of_time_driving * self.ts
        self.step_charge = w.value_of_time_charging * self.ts
        self.rest_unit = self.step_drive + w.congestion_quadratic
        self.out_edges = disc.network.out_edges
        self.best: dict[tuple, _Plan] = {}
        self.count = 0

    def charge_step_cost(self, n: int, k: int, d: int) -> tuple[float, float, float]:
        """(time, electricity, degradation) of one charging step adding d levels at node n."""
        veh = self.setup.car.vehicle
        kwh = d * self.q
        p = kwh / self.ts
        wear = (veh.degradation_a * p * p + veh.degradation_b * p + veh.degradation_c) * self.ts
        return self.step_charge, float(self.disc.price[n, k]) * kwh, wear

    def leaf(self, moves: list, drive: list, charge: list, waits: int, cost: list[float]) -> None:
        self.count += 1
        self.budget[0] -= 1
        if self.budget[0] < 0:
            raise BruteForceTooLarge("more plans than max_plans: the instance is too large for brute force")
        if self.count % 4096 == 0 and time.perf_counter() > self.deadline:
            raise BruteForceTooLarge("time limit reached while enumerating plans")
        w = self.w
        w0 = self.setup.car.waited_steps
        wait_cost = w.waiting_quadratic * ((w0 + waits) ** 2 - w0 * w0)
        drv, ct, el, dg, term = cost
        own = (drv + ct + el + dg + term + wait_cost + w.congestion_quadratic * len(drive)
               - w.station_deviation * len(charge))
        key = (tuple(drive), tuple(charge))
        old = self.best.get(key)
        if old is not None and old.own <= own:
            return
        bd = CostBreakdown(driving=drv, charging_time=ct, electricity=el, degradation=dg, terminal=term,
                           waiting=wait_cost)
        self.best[key] = _Plan(tuple(moves), tuple(drive), tuple(charge), waits, bd, own)

    def run(self) -> list[_Plan]:
        s, H = self.setup, self.H
        moves: list = []
        drive: list = []
        cost = [0.0, 0.0, 0.0, 0.0, 0.0]  # driving, charging time, electricity, degradation, terminal
        if s.entry_edge is not None:
            inside = min(s.entry_steps, H)
            moves.append(("drive", 0, s.entry_edge, inside, True))
            drive.extend((s.entry_edge, k) for k in range(inside))
            cost[0] += self.step_drive * inside
            if s.entry_steps > H:
                v = float(self.values[s.start_node, s.start_level])
                if math.isfinite(v):
                    cost[4] = self.rest_unit * (s.entry_steps - H) + v
                    moves.append(("cut", s.entry_edge, s.start_level))
                    self.leaf(moves, drive, [], 0, cost)
                return list(self.best.values())
            k0 = s.entry_steps
        else:
            k0 = min(s.start_step, H)
            moves.extend(("pend", k) for k in range(k0))
        self.dfs(k0, s.start_node, s.start_level, moves, drive, [], 0, cost)
        return list(self.best.values())

    def dfs(self, k: int, n: int, lv: int, moves: list, drive: list, charge: list, waits: int,
            cost: list[float]) -> None:
        s, t, H = self.setup, self.t, self.H
        if n == s.dest and lv >= s.arrival_level:  # arrives at once, absorbing and free
            self.leaf([*moves, ("arrive", k, n)], drive, charge, waits, cost)
            return
        if k == H:
            v = float(self.values[n, lv])
            if math.isfinite(v):
                self.leaf([*moves, ("end", n, lv)], drive, charge, waits, [*cost[:4], v])
            return
        # wait
        self.dfs(k + 1, n, lv, [*moves, ("wait", k, n)], drive, charge, waits + 1, cost)
        # charge (a usable station only: the gain table is 0 elsewhere)
        for d in range(1, int(t.gain[n][lv]) + 1):
            if lv + d > t.lmax:
                break
            ct, el, dg = self.charge_step_cost(n, k, d)
            self.dfs(k + 1, n, lv + d, [*moves, ("charge", k, n, d)], drive, [*charge, (n, k)], waits,
                     [cost[0], cost[1] + ct, cost[2] + el, cost[3] + dg, 0.0])
        # drive
        for e in self.out_edges[n]:
            c = int(t.consumption[e])
            if lv - c < t.lmin:
                continue
            tau = int(self.disc.edge_steps[e])
            head = int(self.disc.edge_head[e])
            inside = min(tau, H - k)
            new_drive = drive + [(e, k + i) for i in range(inside)]
            new_cost = [cost[0] + self.step_drive * inside, cost[1], cost[2], cost[3], 0.0]
            mv = [*moves, ("drive", k, e, inside, False)]
            if k + tau <= H:
                self.dfs(k + tau, head, lv - c, mv, new_drive, charge, waits, new_cost)
            else:
                v = float(self.values[head, lv - c])
                if math.isfinite(v):
                    new_cost[4] = self.rest_unit * (tau - inside) + v
                    self.leaf([*mv, ("cut", e, lv - c)], new_drive, charge, waits, new_cost)


def _objective(disc: Discretisation, plans: list[_Plan]) -> tuple[float, np.ndarray, np.ndarray]:
    """The full objective of a combination of plans (docs/model.md), with counts v and U."""
    w, H = disc.weights, disc.horizon
    v = np.zeros((len(disc.network.edges), H), dtype=np.int64)
    u = np.zeros((len(disc.network.nodes), H), dtype=np.int64)
    total = 0.0
    for p in plans:
        total += sum(getattr(p.cost, t) for t in COST_TERMS)
        for e, k in p.drive:
            v[e, k] += 1
        for n, k in p.charge:
            u[n, k] += 1
    total += w.congestion_quadratic * float((v.astype(float) ** 2).sum())
    for n in disc.station_nodes:
        total += w.station_deviation * float(np.abs(u[n] - w.preferred_utilisation * disc.chargers[n]).sum())
    return total, v, u


class _Search:
    """Branch and bound over the cartesian product of the cars' plans."""

    def __init__(self, disc: Discretisation, plans: list[list[_Plan]], deadline: float) -> None:
        self.disc = disc
        self.plans = [sorted(p, key=lambda x: x.own) for p in plans]
        self.deadline = deadline
        w = disc.weights
        self.wc = w.congestion_quadratic
        self.cs = w.station_deviation
        self.target = w.preferred_utilisation * disc.chargers.astype(float)
        self.cap = disc.chargers
        self.K = float(w.station_deviation * w.preferred_utilisation * disc.chargers[disc.station_nodes].sum()
                       * disc.horizon)
        self.is_station = disc.has_station
        mins = [p[0].own for p in self.plans]
        self.rest = [float(sum(mins[i:])) for i in range(len(mins) + 1)]
        self.v = np.zeros((len(disc.network.edges), disc.horizon), dtype=np.int64)
        self.u = np.zeros((len(disc.network.nodes), disc.horizon), dtype=np.int64)
        self.best = math.inf
        self.best_choice: list[_Plan] | None = None
        self.choice: list[_Plan] = []
        self.nodes = 0

    def run(self) -> tuple[float, list[_Plan]]:
        self.rec(0, 0.0)
        assert self.best_choice is not None
        return self.best, self.best_choice

    def rec(self, i: int, acc: float) -> None:
        if i == len(self.plans):
            total = self.K + acc
            if total < self.best - 1e-9:
                self.best = total
                self.best_choice = list(self.choice)
            return
        for p in self.plans[i]:
            if self.K + acc + p.own + self.rest[i + 1] >= self.best - 1e-9:
                break  # plans are sorted by own cost: no later one can do better
            self.nodes += 1
            if self.nodes % 4096 == 0 and time.perf_counter() > self.deadline:
                raise BruteForceTooLarge("time limit reached in the search over plan combinations")
            extra = 0.0
            ok = True
            for n, k in p.charge:
                if self.u[n, k] + 1 > self.cap[n]:
                    ok = False
                    break
            if not ok:
                continue
            for e, k in p.drive:
                extra += 2.0 * self.wc * self.v[e, k]
            for n, k in p.charge:
                if self.is_station[n]:
                    before = max(0.0, self.u[n, k] - self.target[n])
                    after = max(0.0, self.u[n, k] + 1 - self.target[n])
                    extra += 2.0 * self.cs * (after - before)
            new = acc + p.own + extra
            if self.K + new + self.rest[i + 1] >= self.best - 1e-9:
                continue
            for e, k in p.drive:
                self.v[e, k] += 1
            for n, k in p.charge:
                self.u[n, k] += 1
            self.choice.append(p)
            self.rec(i + 1, new)
            self.choice.pop()
            for e, k in p.drive:
                self.v[e, k] -= 1
            for n, k in p.charge:
                self.u[n, k] -= 1


def _car_plan(disc: Discretisation, setup: CarSetup, plan: _Plan, v: np.ndarray) -> CarPlan:
    """The CarPlan (timeline, route, slots, costs) of one enumerated plan."""
    net, q, H, w = disc.network, disc.q, disc.horizon, disc.weights
    steps: list[TimelineStep] = []
    route: list[RouteStop] = []
    slots: list[ChargingSlot] = []
    level = setup.initial_level
    trip = 0.0
    cost = CostBreakdown(**{t: getattr(plan.cost, t) for t in COST_TERMS})
    cost.congestion = float(sum(w.congestion_quadratic * v[e, k] for e, k in plan.drive))
    arrived_at = arrival_energy = final_node = final_edge = None
    final_remaining = 0
    if setup.entry_edge is None:
        route.append(RouteStop(net.nodes[setup.start_node].id, 0, None, level * q))
    for mv in plan.moves:
        kind = mv[0]
        if kind == "pend":
            steps.append(TimelineStep(mv[1], Mode.PENDING, node=net.nodes[setup.start_node].id, energy_kwh=level * q))
        elif kind == "wait":
            steps.append(TimelineStep(mv[1], Mode.WAITING, node=net.nodes[mv[2]].id, energy_kwh=level * q,
                                      trip_km=trip))
        elif kind == "charge":
            _, k, n, d = mv
            nid = net.nodes[n].id
            kwh = d * q
            price = float(disc.price[n, k]) * kwh
            steps.append(TimelineStep(k, Mode.CHARGING, node=nid, energy_kwh=level * q, charge_kwh=kwh, trip_km=trip))
            if slots and slots[-1].station == nid and slots[-1].end_step == k:
                sl = slots[-1]
                slots[-1] = ChargingSlot(nid, sl.start_step, k + 1, sl.energy_kwh + kwh, sl.cost + price)
            else:
                slots.append(ChargingSlot(nid, k, k + 1, kwh, price))
            level += d
        elif kind == "drive":
            _, k, e, inside, entry = mv
            edge = net.edges[e]
            if entry:
                tau, km, offset, c = setup.entry_steps, setup.entry_km, edge.length_km - setup.entry_km, \
                    setup.entry_levels
            else:
                tau, km, offset, c = int(disc.edge_steps[e]), edge.length_km, 0.0, int(setup.tables.consumption[e])
                last = route[-1]
                route[-1] = RouteStop(last.node, last.arrival_step, k, last.energy_kwh)
            e0, e1 = level * q, (level - c) * q
            for i in range(inside):
                frac = i / tau
                steps.append(TimelineStep(k + i, Mode.DRIVING, edge=(edge.tail, edge.head),
                                          energy_kwh=e0 + (e1 - e0) * frac, progress_km=offset + km * frac,
                                          trip_km=trip + km * frac))
            level -= c
            if inside == tau:
                trip += km
                route.append(RouteStop(edge.head, k + tau, None, level * q))
            else:
                trip += km * inside / tau
                final_edge = (edge.tail, edge.head)
                final_remaining = tau - inside
        elif kind == "arrive":
            _, k, n = mv
            nid = net.nodes[n].id
            for kk in range(k, H):
                steps.append(TimelineStep(kk, Mode.ARRIVED, node=nid, energy_kwh=level * q, trip_km=trip))
            arrived_at, arrival_energy, final_node = k, level * q, nid
        elif kind == "end":
            final_node = net.nodes[mv[1]].id
    if len(steps) != H:
        raise AssertionError(f"brute: car {setup.car.id} timeline has {len(steps)} steps, expected {H}")
    return CarPlan(car_id=setup.car.id, timeline=steps, final_energy_kwh=level * q, route=route,
                   charging_slots=slots, arrived=arrived_at is not None, arrival_step=arrived_at,
                   arrival_energy_kwh=arrival_energy, cost=cost, final_node=final_node, final_edge=final_edge,
                   final_remaining_steps=final_remaining)


def solve_brute(problem: Problem, *, time_limit: float = 60.0, max_plans: int = 2_000_000) -> Schedule:
    """The optimal schedule by exhaustive enumeration (exact; raises BruteForceTooLarge if too big)."""
    t0 = time.perf_counter()
    deadline = t0 + time_limit
    disc = Discretisation(problem)
    unserved: list[UnservedCar] = []
    planned: list[tuple[CarSetup, list[_Plan]]] = []
    budget = [max_plans]
    enumerated = 0
    for setup in disc.cars:
        if setup.unserved is not None:
            unserved.append(UnservedCar(setup.car.id, setup.unserved))
            continue
        en = _Enumerator(disc, setup, deadline, budget)
        plans = en.run()
        enumerated += en.count
        if not plans:
            reason = unreachable_reason(disc, setup) or "no feasible plan within the horizon"
            unserved.append(UnservedCar(setup.car.id, reason))
            continue
        planned.append((setup, plans))
    net = disc.network
    notes = [f"brute force: {enumerated} plans enumerated, "
             f"{sum(len(p) for _, p in planned)} distinct footprints"]
    if not planned:
        sched = Schedule(solver="brute", status=Status(TerminationCondition.OPTIMAL, "no car to plan"),
                         objective=None, bound=None, gap=None, wall_seconds=time.perf_counter() - t0,
                         horizon=disc.horizon, step_minutes=problem.step_minutes, energy_step_kwh=disc.q,
                         unserved=unserved, notes=notes)
        sched.stations = [StationOccupancy(net.nodes[n].id, int(disc.chargers[n]), [0] * disc.horizon)
                          for n in disc.station_nodes]
        sched.costs.station = _objective(disc, [])[0]
        return sched
    search = _Search(disc, [p for _, p in planned], deadline)
    best, choice = search.run()
    total, v, u = _objective(disc, choice)
    if abs(total - best) > 1e-7 * max(1.0, abs(total)):
        raise AssertionError(f"brute: decomposed cost {best!r} != full cost {total!r}")
    plans = [_car_plan(disc, setup, p, v) for (setup, _), p in zip(planned, choice, strict=True)]
    costs = CostBreakdown()
    for p in plans:
        costs.add(p.cost)
    w = disc.weights
    costs.station = float(sum(w.station_deviation * np.abs(u[n] - w.preferred_utilisation * disc.chargers[n]).sum()
                              for n in disc.station_nodes))
    stations = [StationOccupancy(net.nodes[n].id, int(disc.chargers[n]), [int(x) for x in u[n]])
                for n in disc.station_nodes]
    notes.append(f"{search.nodes} search nodes")
    return Schedule(solver="brute", status=Status(TerminationCondition.OPTIMAL, "exhaustive search"),
                    objective=total, bound=total, gap=0.0, wall_seconds=time.perf_counter() - t0,
                    horizon=disc.horizon, step_minutes=problem.step_minutes, energy_step_kwh=disc.q, cars=plans,
                    unserved=unserved, stations=stations, costs=costs, notes=notes)
