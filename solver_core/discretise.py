"""The one discrete semantics every solver, the checker and the brute force share (docs/model.md).

Time: steps k = 0..H of Ts hours. Energy: integer levels of q = energy_step_kwh.
- A car's energy level is floor(E/q); it must stay in [lmin, lmax] = [ceil(reserve/q), floor(cap/q)].
- Driving edge e takes tau_e = ceil(length/speed/Ts) >= 1 steps and costs c_e = ceil(length*cons/q)
  levels, booked on arrival at the head node.
- One charging step at node n from level l adds d levels, 1 <= d <= g_n(l) with
  g_n(l) = floor(Ts * min(P_max(n), m - n_cv * l*q) / q), and l + d <= lmax (a charger may deliver
  less than P(E): the convex form of DESIGN.md section 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from solver_core.network import Network
from solver_core.problem import Car, Position, Problem
from solver_core.vehicle import Vehicle

if TYPE_CHECKING:  # the engine's type only: lagrange.core imports this module
    from solver_core.lagrange.core import NetworkArrays

EPS = 1e-9


def ceil_div(x: float, q: float) -> int:
    """ceil(x/q) robust to float noise (a value within 1e-9 of an integer is that integer)."""
    return int(math.ceil(x / q - EPS))


def floor_div(x: float, q: float) -> int:
    """floor(x/q) robust to float noise."""
    return int(math.floor(x / q + EPS))


@dataclass(frozen=True)
class VehicleTables:
    """Level arithmetic of one vehicle type on one network."""

    lmin: int
    lmax: int
    consumption: np.ndarray  # levels consumed per edge
    gain: np.ndarray  # (nodes, lmax+1): max levels gained in one charging step (0: cannot charge)


def vehicle_tables(network: Network, vehicle: Vehicle, q: float, ts_h: float) -> VehicleTables:
    """Compute consumption per edge and charging gain per node and level."""
    lmin = ceil_div(vehicle.reserve_kwh, q)
    lmax = floor_div(vehicle.capacity_kwh, q)
    cons = np.array([ceil_div(e.length_km * vehicle.consumption_kwh_per_km, q) for e in network.edges], dtype=np.int64)
    gain = np.zeros((len(network.nodes), lmax + 1), dtype=np.int64)
    levels = np.arange(lmax + 1)
    for i, node in enumerate(network.nodes):
        st = node.station
        if st is None or st.chargers <= 0:
            continue
        power = np.array([vehicle.charge_power(l * q, st.power_kw) for l in levels])
        g = np.floor(ts_h * power / q + EPS).astype(np.int64)
        gain[i] = np.minimum(g, lmax - levels)
    return VehicleTables(lmin=lmin, lmax=lmax, consumption=cons, gain=gain)


@dataclass(frozen=True)
class CarSetup:
    """A car's discrete start: the first node where it decides, the step, and its level there.

    For a car on an edge, `start_step` is its arrival at the edge's head and `entry_*` describe the
    forced remainder of that edge; `unserved` holds the reason when the car cannot be planned.
    """

    index: int
    car: Car
    tables: VehicleTables
    initial_level: int
    dest: int
    arrival_level: int  # lowest level allowed on arrival
    start_node: int
    start_step: int
    start_level: int
    entry_edge: int | None = None
    entry_steps: int = 0
    entry_levels: int = 0
    entry_km: float = 0.0
    unserved: str | None = None


class Discretisation:
    """Per-problem tables: edge steps, prices per station and step, per-car starts."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.network = problem.network
        self.q = problem.energy_step_kwh
        self.ts_h = problem.step_hours
        self.horizon = problem.horizon
        self.weights = problem.weights
        net = self.network
        self.edge_steps = np.array(
            [max(1, ceil_div(e.free_flow_hours, self.ts_h)) for e in net.edges], dtype=np.int64
        )
        self.edge_tail = np.array([net.node_index(e.tail) for e in net.edges], dtype=np.int64)
        self.edge_head = np.array([net.node_index(e.head) for e in net.edges], dtype=np.int64)
        self.chargers = np.array(
            [n.station.chargers if n.station is not None else 0 for n in net.nodes], dtype=np.int64
        )
        self.has_station = np.array([n.station is not None for n in net.nodes])
        hours = problem.start_hour + self.ts_h * np.arange(self.horizon)
        self.price = np.zeros((len(net.nodes), self.horizon))
        self.mean_price = np.zeros(len(net.nodes))
        for i, n in enumerate(net.nodes):
            if n.station is not None:
                self.price[i] = [n.station.prices.price_at(h) for h in hours]
                self.mean_price[i] = n.station.prices.mean_price
        self._tables: dict[Vehicle, VehicleTables] = {}
        #: cost-to-go tables by (vehicle, destination, arrival level), filled by costtogo.cost_to_go
        self.cost_to_go_cache: dict[tuple[Vehicle, int, int], np.ndarray] = {}
        #: destination-free arcs of the cost-to-go graph by vehicle, filled by costtogo._arcs
        self.cost_to_go_arcs: dict[Vehicle, tuple[np.ndarray, ...]] = {}
        #: per-vehicle arrays of the Lagrangian engine by (vehicle, dtype), filled by lagrange.core
        self.engine_arrays: dict[tuple[Vehicle, str], tuple[np.ndarray, list[np.ndarray], np.ndarray]] = {}
        #: the network's arrays of the Lagrangian engine (edge order, station rows), made by
        #: lagrange.core on first use: every engine on this discretisation shares them
        self.engine_network: NetworkArrays | None = None
        self.cars = [self._setup(i, car) for i, car in enumerate(problem.cars)]

    def tables(self, vehicle: Vehicle) -> VehicleTables:
        """Level tables for a vehicle type (cached: fleets share few types)."""
        t = self._tables.get(vehicle)
        if t is None:
            t = vehicle_tables(self.network, vehicle, self.q, self.ts_h)
            self._tables[vehicle] = t
        return t

    @property
    def drive_step_cost(self) -> float:
        """Separable cost of one driving step (value of time; congestion is coupled)."""
        return self.weights.value_of_time_driving * self.ts_h

    @property
    def drive_unit(self) -> float:
        """Cost of one driving step for a car alone: value of time plus the linear part of v^2."""
        return self.drive_step_cost + self.weights.congestion_quadratic

    def charge_cost(self, vehicle: Vehicle, node: int, k: int | np.ndarray, levels: int | np.ndarray) -> np.ndarray:
        """Separable cost of one charging step adding `levels`: time + electricity + degradation."""
        kwh = np.asarray(levels, dtype=float) * self.q
        return (
            self.charge_time_cost
            + self.price[node, k] * kwh
            + self.degradation_cost(vehicle, kwh)
        )

    @property
    def charge_time_cost(self) -> float:
        return self.weights.value_of_time_charging * self.ts_h

    def degradation_cost(self, vehicle: Vehicle, kwh: np.ndarray | float) -> np.ndarray:
        """(a P^2 + b P + c) * Ts with P = kwh / Ts the mean power of the step."""
        p = np.asarray(kwh, dtype=float) / self.ts_h
        wear = vehicle.degradation_a * p**2 + vehicle.degradation_b * p + vehicle.degradation_c
        return np.where(p > 0, wear * self.ts_h, 0.0)

    def _setup(self, index: int, car: Car) -> CarSetup:
        net = self.network
        tables = self.tables(car.vehicle)
        level0 = floor_div(car.state.energy_kwh, self.q)
        dest = net.node_index(car.destination)
        arrival_level = max(tables.lmin, ceil_div(car.arrival_floor_kwh, self.q))
        common = dict(index=index, car=car, tables=tables, initial_level=level0, dest=dest,
                      arrival_level=arrival_level)
        st = car.state
        if st.position is Position.ON_EDGE:
            assert st.edge is not None
            e = net.edge_index[tuple(st.edge)]
            edge = net.edges[e]
            rem_km = edge.length_km - st.progress_km
            steps = max(1, ceil_div(rem_km / edge.speed_kmh, self.ts_h))
            levels = ceil_div(rem_km * car.vehicle.consumption_kwh_per_km, self.q)
            head = int(self.edge_head[e])
            setup = CarSetup(**common, start_node=head, start_step=steps, start_level=level0 - levels,
                             entry_edge=e, entry_steps=steps, entry_levels=levels, entry_km=rem_km)
            if level0 - levels < tables.lmin:
                return _unserved(setup, f"energy {st.energy_kwh:.1f} kWh runs below the reserve "
                                 f"{car.vehicle.reserve_kwh:.1f} kWh before node {edge.head!r}")
            return setup
        assert st.node is not None
        node = net.node_index(st.node)
        dep = ceil_div(car.earliest_departure_min, self.problem.step_minutes) if car.earliest_departure_min else 0
        setup = CarSetup(**common, start_node=node, start_step=dep, start_level=level0)
        if level0 < tables.lmin:
            return _unserved(setup, f"initial energy {st.energy_kwh:.1f} kWh is below the reserve "
                             f"{car.vehicle.reserve_kwh:.1f} kWh")
        return setup

    @cached_property
    def station_nodes(self) -> list[int]:
        return [i for i, n in enumerate(self.network.nodes) if n.station is not None]

    @cached_property
    def fewest_steps(self) -> np.ndarray:
        """(N, N): the fewest driving steps from node a to node b (inf where b cannot be reached); no
        car can be at b earlier than that after leaving a."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        N = len(self.network.nodes)
        key = self.edge_tail * N + self.edge_head
        order = np.lexsort((self.edge_steps, key))  # parallel edges: the shortest first
        first = np.ones(order.size, dtype=bool)
        first[1:] = key[order][1:] != key[order][:-1]
        e = order[first]
        g = csr_matrix((self.edge_steps[e].astype(float), (self.edge_tail[e], self.edge_head[e])), shape=(N, N))
        return dijkstra(g, directed=True)


def _unserved(setup: CarSetup, reason: str) -> CarSetup:
    return replace(setup, unserved=reason)
