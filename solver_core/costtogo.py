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


def _arcs(disc: Discretisation, vehicle: Vehicle, t: VehicleTables) -> tuple[np.ndarray, ...]:
    """Every drive and charge arc of the (node, level) graph of a vehicle type, destination-free:
    (tail state, head state, cost, node the arc leaves, level it leaves at); cached on `disc`."""
    arcs = disc.cost_to_go_arcs.get(vehicle)
    if arcs is not None:
        return arcs
    l1 = t.lmax + 1
    levels = np.arange(l1)
    # drives: edge e from level l to l - c_e, both at or above the reserve
    cons = t.consumption.astype(np.int64)
    ok = (levels[None, :] - cons[:, None] >= t.lmin) & (levels[None, :] >= t.lmin)
    e, ls = np.nonzero(ok)
    d_from = disc.edge_tail[e]
    d_tail = d_from * l1 + ls
    d_head = disc.edge_head[e] * l1 + ls - cons[e]
    d_cost = disc.drive_unit * disc.edge_steps[e].astype(float)
    # charges: d levels at node n from level l (d <= gain), at mean daily price
    dmax = int(t.gain.max(initial=0))
    n_idx, l_idx, d_idx = np.nonzero(t.gain[:, :, None] >= np.arange(1, dmax + 1)[None, None, :])
    keep = l_idx >= t.lmin
    n_idx, l_idx, d = n_idx[keep], l_idx[keep], d_idx[keep] + 1
    kwh = d * disc.q
    c_cost = disc.charge_time_cost + disc.mean_price[n_idx] * kwh + disc.degradation_cost(vehicle, kwh)
    arcs = (np.concatenate([d_tail, n_idx * l1 + l_idx]), np.concatenate([d_head, n_idx * l1 + l_idx + d]),
            np.concatenate([d_cost, c_cost]), np.concatenate([d_from, n_idx]), np.concatenate([ls, l_idx]))
    disc.cost_to_go_arcs[vehicle] = arcs
    return arcs


def _solve(disc: Discretisation, vehicle: Vehicle, t: VehicleTables, dest: int, arrival_level: int) -> np.ndarray:
    n_nodes = len(disc.network.nodes)
    l1 = t.lmax + 1
    n_states = n_nodes * l1
    target = n_states
    a_tail, a_head, a_cost, a_node, a_level = _arcs(disc, vehicle, t)
    # a car at its destination leaves (or charges) only to fetch energy it lacks
    keep = (a_node != dest) | (a_level < arrival_level)
    arrive = dest * l1 + np.arange(arrival_level, l1)
    tail = np.concatenate([a_tail[keep], arrive])
    head = np.concatenate([a_head[keep], np.full(arrive.size, target)])
    cost = np.concatenate([a_cost[keep], np.full(arrive.size, 1e-12)])  # zero-cost arcs vanish in sparse graphs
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
