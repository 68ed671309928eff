"""Turn each car's chosen path (arcs of its CarGraph) into the Schedule every solver returns, and
price it term by term from the paths alone (the solver's objective must equal that total)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver_core.collector import collector_paused
from solver_core.discretise import Discretisation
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
    TimelineStep,
    UnservedCar,
    relative_gap,
)
from solver_core.timegraph import ArcKind, CarGraph

#: ArcKind's members as plain ints for `_car_plan`'s loop: comparing an int with a member costs 12 times as
#: much (18 against 1.5 us for 50 arcs)
_DRIVE, _CHARGE, _WAIT, _ARRIVE, _END = (int(k) for k in (ArcKind.DRIVE, ArcKind.CHARGE, ArcKind.WAIT,
                                                             ArcKind.ARRIVE, ArcKind.END))


@dataclass(frozen=True)
class CarPath:
    """One car's plan: its graph and the arc indices from source to sink, in order."""

    graph: CarGraph
    arcs: np.ndarray


def path_from_flow(graph: CarGraph, x: np.ndarray) -> CarPath:
    """Follow the arcs with x > 0.5 from the source to the sink."""
    chosen = np.flatnonzero(x > 0.5)
    nxt = {int(graph.tail[a]): int(a) for a in chosen}
    arcs: list[int] = []
    s = graph.source
    while s != graph.sink:
        a = nxt.get(s)
        if a is None:
            raise ValueError(f"car {graph.setup.car.id}: flow is not a path (stuck at state {s})")
        arcs.append(a)
        s = int(graph.head[a])
        if len(arcs) > graph.n_arcs:
            raise ValueError(f"car {graph.setup.car.id}: flow has a cycle")
    return CarPath(graph, np.array(arcs, dtype=np.int64))


def _arcs_of_kind(paths: list[CarPath], kind: ArcKind) -> tuple[np.ndarray, ...]:
    """(edge, node, k, steps) of every arc of `kind` on the paths, concatenated."""
    cols: list[list[np.ndarray]] = [[], [], [], []]
    for p in paths:
        g = p.graph
        a = p.arcs[g.kind[p.arcs] == kind]
        for col, values in zip(cols, (g.edge[a], g.node[a], g.k[a], g.steps[a]), strict=True):
            col.append(values)
    return tuple(np.concatenate(c).astype(np.int64) if c else np.zeros(0, dtype=np.int64) for c in cols)


def edge_step_counts(disc: Discretisation, paths: list[CarPath]) -> np.ndarray:
    """Cars on each edge during each step, shape (edges, H)."""
    H = disc.horizon
    e, _, k, steps = _arcs_of_kind(paths, ArcKind.DRIVE)
    dv = np.zeros((len(disc.network.edges), H + 1), dtype=np.int64)
    np.add.at(dv, (e, k), 1)
    np.add.at(dv, (e, np.minimum(k + steps, H)), -1)
    return np.cumsum(dv, axis=1)[:, :H]


def station_step_counts(disc: Discretisation, paths: list[CarPath]) -> np.ndarray:
    """Cars charging at each node during each step, shape (nodes, H)."""
    u = np.zeros((len(disc.network.nodes), disc.horizon), dtype=np.int64)
    _, n, k, _ = _arcs_of_kind(paths, ArcKind.CHARGE)
    np.add.at(u, (n, k), 1)
    return u


def station_cost(disc: Discretisation, u: np.ndarray) -> float:
    """C_bar * sum over stations and steps of |U - rho * chargers|."""
    w = disc.weights
    rows = disc.station_nodes
    if not rows:
        return 0.0
    target = w.preferred_utilisation * disc.chargers[rows][:, None]
    return float(w.station_deviation * np.abs(u[rows] - target).sum())


def assemble_schedule(disc: Discretisation, paths: list[CarPath], unserved: list[UnservedCar], *,
                      solver: str, status: Status, objective: float | None, bound: float | None,
                      wall_seconds: float, notes: list[str] | None = None) -> Schedule:
    """The Schedule for these paths; costs are recomputed here from the paths."""
    v = edge_step_counts(disc, paths)
    u = station_step_counts(disc, paths)
    # tens of thousands of new objects, all kept: the collections their allocation set off had taken
    # 0.38-0.59 s against 0.32 s for 917 Irish cars
    with collector_paused():
        plans = [_car_plan(disc, p, v) for p in paths]
    total = CostBreakdown()
    for plan in plans:
        total.add(plan.cost)
    total.station = station_cost(disc, u)
    net = disc.network
    stations = [
        StationOccupancy(net.nodes[n].id, int(disc.chargers[n]), [int(c) for c in u[n]]) for n in disc.station_nodes
    ]
    if objective is None and paths:
        objective = total.total
    return Schedule(
        solver=solver, status=status, objective=objective, bound=bound, gap=relative_gap(objective, bound),
        wall_seconds=wall_seconds, horizon=disc.horizon, step_minutes=disc.problem.step_minutes,
        energy_step_kwh=disc.q, cars=plans, unserved=list(unserved), stations=stations, costs=total,
        notes=list(notes or []),
    )


def _car_plan(disc: Discretisation, path: CarPath, v: np.ndarray) -> CarPlan:
    g = path.graph
    setup = g.setup
    car = setup.car
    net = disc.network
    q, H, w = disc.q, disc.horizon, disc.weights
    steps: list[TimelineStep] = []
    cost = CostBreakdown()
    route: list[RouteStop] = []
    slots: list[ChargingSlot] = []
    level = int(g.state_level[g.source])
    trip = 0.0
    origin_node = net.nodes[setup.start_node].id
    if setup.entry_edge is None:
        for k in range(min(setup.start_step, H)):
            steps.append(TimelineStep(k, Mode.PENDING, node=origin_node, energy_kwh=level * q))
        route.append(RouteStop(origin_node, 0, None, level * q))
    arrived_at: int | None = None
    arrival_energy: float | None = None
    waits = 0
    final_node: str | None = None
    final_edge: tuple[str, str] | None = None
    final_remaining = 0
    drive_unit, drive_step_cost = disc.drive_unit, disc.drive_step_cost
    charge_time_cost, w_cong = disc.charge_time_cost, w.congestion_quadratic
    arcs = path.arcs
    first_arc = int(arcs[0]) if arcs.size else -1
    # the arcs' columns as Python lists: indexing numpy arrays one scalar at a time was most of the time
    columns = (g.kind[arcs], g.k[arcs], g.steps[arcs], g.edge[arcs], g.node[arcs], g.dlevel[arcs], g.head[arcs],
               g.cost[arcs], arcs)
    for kind, k, n_steps, e, n, d, head, arc_cost, a in zip(*(c.tolist() for c in columns), strict=True):
        if kind == _DRIVE:
            edge = net.edges[e]
            is_entry = setup.entry_edge is not None and k == 0 and a == first_arc
            tau = setup.entry_steps if is_entry else int(disc.edge_steps[e])
            km = setup.entry_km if is_entry else edge.length_km
            offset = (edge.length_km - setup.entry_km) if is_entry else 0.0
            e0, e1 = level * q, (level + d) * q
            if route and route[-1].departure_step is None and not is_entry:
                last = route[-1]
                route[-1] = RouteStop(last.node, last.arrival_step, k, last.energy_kwh)
            ends = (edge.tail, edge.head)
            for i in range(n_steps):
                frac = i / tau
                steps.append(TimelineStep(k + i, Mode.DRIVING, edge=ends, energy_kwh=e0 + (e1 - e0) * frac,
                                          progress_km=offset + km * frac, trip_km=trip + km * frac))
            cost.congestion += w_cong * float(v[e, k:k + n_steps].sum())
            cost.driving += drive_step_cost * n_steps
            level += d
            if head == g.sink:  # the edge continues past the horizon
                cost.terminal += arc_cost - drive_unit * n_steps
                trip += km * n_steps / tau
                final_edge = ends
                final_remaining = tau - n_steps
            else:
                trip += km
                route.append(RouteStop(edge.head, k + n_steps, None, level * q))
        elif kind == _CHARGE:
            kwh = d * q
            node_id = net.nodes[n].id
            steps.append(TimelineStep(k, Mode.CHARGING, node=node_id, energy_kwh=level * q, charge_kwh=kwh,
                                      trip_km=trip))
            price = float(disc.price[n, k]) * kwh
            cost.charging_time += charge_time_cost
            cost.electricity += price
            cost.degradation += float(disc.degradation_cost(car.vehicle, kwh))
            if slots and slots[-1].station == node_id and slots[-1].end_step == k:
                s = slots[-1]
                slots[-1] = ChargingSlot(node_id, s.start_step, k + 1, s.energy_kwh + kwh, s.cost + price)
            else:
                slots.append(ChargingSlot(node_id, k, k + 1, kwh, price))
            level += d
        elif kind == _WAIT:
            steps.append(TimelineStep(k, Mode.WAITING, node=net.nodes[n].id, energy_kwh=level * q, trip_km=trip))
            waits += 1
        elif kind == _ARRIVE:
            node_id = net.nodes[n].id
            for kk in range(k, H):
                steps.append(TimelineStep(kk, Mode.ARRIVED, node=node_id, energy_kwh=level * q, trip_km=trip))
            arrived_at, arrival_energy, final_node = k, level * q, node_id
        elif kind == _END:
            cost.terminal += arc_cost
            final_node = net.nodes[n].id
    wp = car.waited_steps
    cost.waiting = w.waiting_quadratic * ((wp + waits) ** 2 - wp**2)
    for t in COST_TERMS:  # tidy float noise
        setattr(cost, t, float(getattr(cost, t)))
    if len(steps) != H:
        raise AssertionError(f"car {car.id}: timeline has {len(steps)} steps, expected {H}")
    return CarPlan(
        car_id=car.id, timeline=steps, final_energy_kwh=level * q, route=route, charging_slots=slots,
        arrived=arrived_at is not None, arrival_step=arrived_at, arrival_energy_kwh=arrival_energy, cost=cost,
        final_node=final_node, final_edge=final_edge, final_remaining_steps=final_remaining,
    )
