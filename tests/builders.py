"""Small problems built by hand for tests (hand-checkable costs)."""

from __future__ import annotations

from solver_core.costs import CostWeights
from solver_core.network import Edge, Network, Node, Station
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.vehicle import Vehicle


def line_network(chargers: tuple[int, ...] = (0, 0), length_km: float = 50.0, speed_kmh: float = 100.0) -> Network:
    """Nodes n0 -> n1 -> ... in a line (one-way), edge lengths equal; chargers per node (0: no station)."""
    nodes = tuple(Node(f"n{i}", Station(c, 50.0) if c > 0 else None) for i, c in enumerate(chargers))
    edges = tuple(Edge(f"n{i}", f"n{i + 1}", length_km, speed_kmh) for i in range(len(chargers) - 1))
    return Network(nodes, edges, "line")


def at_node(car_id: str, node: str, dest: str, energy: float, vehicle: Vehicle | None = None, **kw: object) -> Car:
    return Car(car_id, dest, CarState(Position.AT_NODE, energy, node=node), vehicle or Vehicle(), origin=node,
               **kw)  # type: ignore[arg-type]


def problem(network: Network, cars: list[Car], horizon: int = 12, **kw: object) -> Problem:
    return Problem(network, tuple(cars), horizon=horizon, **kw)  # type: ignore[arg-type]


NO_COUPLING = CostWeights(waiting_quadratic=0.1, congestion_quadratic=0.0, station_deviation=0.0)
