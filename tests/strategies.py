"""Hypothesis strategies for tiny instances (brute-force sized): 3-4 nodes, 1-3 cars, H = 2..6.

Edges take 1-3 steps, batteries are small (10-16 kWh at q = 2 kWh: a handful of levels), stations
have 0-2 chargers (some too weak to add a level in one step), cars start at a node, plugged in or
part-way along an edge, with earliest departures, earlier waiting, arrival floors, energies below
the reserve and destinations that may be unreachable (networks need not be strongly connected).
"""

from __future__ import annotations

from hypothesis import strategies as st

from solver_core.costs import CostWeights
from solver_core.network import DEFAULT_TOU, Edge, Network, Node, PriceSegment, Station, TouPrices
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.vehicle import Vehicle

NODE_IDS = ("a", "b", "c", "d")


@st.composite
def prices(draw: st.DrawFn) -> TouPrices:
    if draw(st.booleans()):
        return DEFAULT_TOU
    hours = sorted(draw(st.sets(st.integers(1, 23), max_size=3)))
    values = draw(st.lists(st.sampled_from([0.05, 0.12, 0.2, 0.35, 0.6]), min_size=len(hours) + 1,
                           max_size=len(hours) + 1))
    return TouPrices(tuple(PriceSegment(float(h), p) for h, p in zip([0, *hours], values, strict=True)))


@st.composite
def stations(draw: st.DrawFn) -> Station | None:
    if draw(st.integers(0, 4)) == 0:
        return None
    chargers = draw(st.integers(0, 2))
    power = draw(st.sampled_from([11.0, 25.0, 50.0, 100.0, 150.0]))
    return Station(chargers, power, draw(prices()))


@st.composite
def networks(draw: st.DrawFn, step_minutes: float) -> Network:
    n = draw(st.integers(3, 4))
    ids = NODE_IDS[:n]
    pairs = [(i, j) for i in ids for j in ids if i != j]
    chosen = set(draw(st.sets(st.sampled_from(pairs), min_size=n - 1, max_size=len(pairs))))
    if draw(st.integers(0, 3)) > 0:  # a directed cycle makes it strongly connected
        chosen |= {(ids[i], ids[(i + 1) % n]) for i in range(n)}
    km_per_step = float(draw(st.sampled_from([4, 6, 9])))
    speed = km_per_step * 60.0 / step_minutes
    edges = []
    for tail, head in sorted(chosen):
        steps = draw(st.integers(1, 3))
        frac = draw(st.sampled_from([0.35, 0.6, 0.85, 1.0]))
        length = round(km_per_step * (steps - 1 + frac), 3)
        edges.append(Edge(tail, head, max(length, 0.5), speed))
    nodes = tuple(Node(i, draw(stations())) for i in ids)
    return Network(nodes, tuple(edges), "tiny")


@st.composite
def vehicles(draw: st.DrawFn) -> Vehicle:
    return Vehicle(
        capacity_kwh=float(draw(st.sampled_from([10, 12, 13, 14, 16]))),
        reserve_fraction=draw(st.sampled_from([0.0, 0.1, 0.2])),
        max_power_kw=draw(st.sampled_from([40.0, 60.0, 120.0])),
        cv_knee_fraction=draw(st.sampled_from([0.5, 0.7, 0.85])),
        cv_end_power_kw=draw(st.sampled_from([5.0, 15.0])),
        consumption_kwh_per_km=draw(st.sampled_from([0.08, 0.12, 0.2])),
        degradation_a=draw(st.sampled_from([0.0, 2e-4, 1e-3])),
    )


def _destination(ids: list[str], near: str) -> st.SearchStrategy[str]:
    """Mostly another node than `near` (a car already at its destination is a trivial case)."""
    others = [i for i in ids if i != near]
    return st.sampled_from([*others, *others, *others, near])


@st.composite
def cars(draw: st.DrawFn, network: Network, index: int, step_minutes: float) -> Car:
    veh = draw(vehicles())
    ids = [n.id for n in network.nodes]
    low = draw(st.integers(0, 7)) == 0  # sometimes below the reserve or nearly empty
    energy = float(draw(st.integers(0, 3) if low else st.integers(4, int(veh.capacity_kwh))))
    if draw(st.booleans()):
        energy = min(veh.capacity_kwh, energy + 0.7)  # not a whole number of levels
    kinds = [Position.AT_NODE, Position.AT_NODE, Position.ON_EDGE]
    if any(n.station is not None for n in network.nodes):
        kinds.append(Position.CHARGING)
    kind = draw(st.sampled_from(kinds))
    floor = draw(st.sampled_from([None, None, None, 4.0, 8.0, veh.capacity_kwh]))  # full: may exceed lmax*q
    waited = draw(st.sampled_from([0, 0, 1, 3]))
    if kind is Position.ON_EDGE and network.edges:
        e = draw(st.sampled_from(network.edges))
        progress = round(e.length_km * draw(st.sampled_from([0.0, 0.3, 0.7, 0.95])), 3)
        state = CarState(Position.ON_EDGE, energy, edge=(e.tail, e.head), progress_km=progress)
        dest = draw(_destination(ids, e.head))
        return Car(f"car{index}", dest, state, veh, origin=e.tail, min_arrival_energy_kwh=floor,
                   waited_steps=waited)
    if kind is Position.CHARGING:
        node = draw(st.sampled_from([n.id for n in network.nodes if n.station is not None]))
    else:
        node = draw(st.sampled_from(ids))
    dest = draw(_destination(ids, node))
    dep = draw(st.sampled_from([0.0, 0.0, 0.0, step_minutes * 0.5, step_minutes, step_minutes * 2.2]))
    pos = Position.CHARGING if kind is Position.CHARGING else Position.AT_NODE
    return Car(f"car{index}", dest, CarState(pos, energy, node=node), veh, origin=node,
               earliest_departure_min=dep, min_arrival_energy_kwh=floor, waited_steps=waited)


@st.composite
def weights(draw: st.DrawFn) -> CostWeights:
    if draw(st.booleans()):
        return CostWeights()
    return CostWeights(
        value_of_time_driving=draw(st.sampled_from([0.0, 5.0, 20.0])),
        value_of_time_charging=draw(st.sampled_from([0.0, 5.0, 20.0])),
        waiting_quadratic=draw(st.sampled_from([0.0, 0.1, 1.0])),
        congestion_quadratic=draw(st.sampled_from([0.0, 0.05, 1.0])),
        station_deviation=draw(st.sampled_from([0.0, 0.1, 2.0])),
        preferred_utilisation=draw(st.sampled_from([0.0, 0.5, 1.0])),
    )


@st.composite
def tiny_problems(draw: st.DrawFn, max_cars: int = 3, max_horizon: int = 6) -> Problem:
    """A brute-force-sized Problem (see the module docstring)."""
    step = float(draw(st.sampled_from([5, 10, 15])))
    net = draw(networks(step))
    n_cars = draw(st.sampled_from([c for c in (1, 2, 2, 3, 3) if c <= max_cars]))
    car_list = tuple(draw(cars(net, i, step)) for i in range(n_cars))
    horizon = draw(st.sampled_from([h for h in (2, 3, 4, 4, 5, 5, 6, 6) if h <= max_horizon]))
    return Problem(net, car_list, horizon=horizon, step_minutes=step,
                   start_hour=float(draw(st.sampled_from([0.0, 6.75, 15.5, 20.9]))), energy_step_kwh=2.0,
                   weights=draw(weights()))
