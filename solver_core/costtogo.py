"""Terminal cost-to-go: the best single-car cost from (node, level) to the destination on the free
network (no other cars, no waiting), by Dijkstra over node x energy level.

It prices a trip the horizon cannot finish, which makes the receding-horizon loop well posed for
trips of any length. Charging beyond the horizon is priced at each station's mean daily price.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from solver_core.discretise import CarSetup, Discretisation, VehicleTables
from solver_core.vehicle import Vehicle


def cost_to_go(disc: Discretisation, vehicle: Vehicle, dest: int, arrival_level: int) -> np.ndarray:
    """V[n, l] in dollars (inf where the destination cannot be reached)."""
    key = (vehicle, dest, arrival_level)
    values = disc.cost_to_go_cache.get(key)
    if values is None:
        values = _solve(disc, vehicle, disc.tables(vehicle), dest, arrival_level)
        disc.cost_to_go_cache[key] = values
    return values


def _solve(disc: Discretisation, vehicle: Vehicle, t: VehicleTables, dest: int, arrival_level: int) -> np.ndarray:
    n_nodes = len(disc.network.nodes)
    l1 = t.lmax + 1
    n_states = n_nodes * l1
    target = n_states
    levels = np.arange(l1)
    tails: list[np.ndarray] = []
    heads: list[np.ndarray] = []
    costs: list[np.ndarray] = []
    drive_unit = disc.drive_unit
    for e in range(len(disc.network.edges)):
        i, j, c = disc.edge_tail[e], disc.edge_head[e], t.consumption[e]
        ls = levels[(levels - c >= t.lmin) & (levels >= t.lmin)]
        if i == dest:  # a car at its destination leaves only to fetch energy it lacks
            ls = ls[ls < arrival_level]
        tails.append(i * l1 + ls)
        heads.append(j * l1 + ls - c)
        costs.append(np.full(ls.size, drive_unit * disc.edge_steps[e]))
    for n in range(n_nodes):
        g = t.gain[n]
        for d in range(1, int(g.max(initial=0)) + 1):
            ls = levels[(g >= d) & (levels >= t.lmin)]
            if n == dest:
                ls = ls[ls < arrival_level]
            if ls.size == 0:
                continue
            kwh = d * disc.q
            step = disc.charge_time_cost + disc.mean_price[n] * kwh + float(disc.degradation_cost(vehicle, kwh))
            tails.append(n * l1 + ls)
            heads.append(n * l1 + ls + d)
            costs.append(np.full(ls.size, step))
    arrive = dest * l1 + np.arange(arrival_level, l1)
    tails.append(arrive)
    heads.append(np.full(arrive.size, target))
    costs.append(np.full(arrive.size, 1e-12))  # zero-cost arcs vanish in sparse graphs
    tail = np.concatenate(tails)
    head = np.concatenate(heads)
    cost = np.concatenate(costs)
    # Reverse graph: distances from the target to every state are costs-to-go.
    graph = coo_matrix((cost, (head, tail)), shape=(n_states + 1, n_states + 1)).tocsr()
    dist = dijkstra(graph, directed=True, indices=target)
    values = dist[:n_states].reshape(n_nodes, l1)
    values[:, : t.lmin] = np.inf
    values[dest, arrival_level:] = 0.0
    return values


def unreachable_reason(disc: Discretisation, setup: CarSetup) -> str | None:
    """Why the car cannot reach its destination at all, or None if it can (ignoring the horizon)."""
    v = cost_to_go(disc, setup.car.vehicle, setup.dest, setup.arrival_level)
    if np.isfinite(v[setup.start_node, setup.start_level]):
        return None
    net = disc.network
    origin = net.nodes[setup.start_node].id
    dest = net.nodes[setup.dest].id
    veh = setup.car.vehicle
    usable_km = (veh.capacity_kwh - veh.reserve_kwh) / veh.consumption_kwh_per_km
    if np.isfinite(v[setup.start_node, setup.tables.lmax]):
        return (f"not enough energy ({setup.car.state.energy_kwh:.1f} kWh) to reach a usable station "
                f"or the destination {dest!r} from {origin!r}")
    return (f"destination {dest!r} unreachable from {origin!r}: every route has a stretch between usable "
            f"stations longer than the car's range ({usable_km:.0f} km from full to reserve) or no route exists")
