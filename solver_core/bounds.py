"""A quick feasible plan (sequential best responses) and a per-car lower bound, used to prune
every arc that no optimal plan can use. The pruning is exact: see `prune_by_bounds`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver_core.discretise import Discretisation
from solver_core.dp import backward, forward, shortest_path
from solver_core.plan import CarPath, assemble_schedule
from solver_core.schedule import Status, TerminationCondition
from solver_core.timegraph import ArcKind, CarGraph, restrict


def lower_bound_costs(disc: Discretisation, graph: CarGraph) -> np.ndarray:
    """Arc costs such that objective >= station_constant + sum over cars of their path's cost.

    Arc costs already hold the linear parts of the quadratic terms (v^2 >= v, (b+W)^2 - b^2 >=
    (2b+1)W at integers); the station term f(U) = |U - rho S| is convex on integers, so
    f(U) >= f(0) - U * (f(0) - f(1)): each charging step lowers it by at most C*(f(0) - f(1))+.
    """
    w = disc.weights
    target = w.preferred_utilisation * disc.chargers
    credit = w.station_deviation * np.maximum(0.0, target - np.abs(1.0 - target))
    c = graph.cost.copy()
    ch = graph.kind == ArcKind.CHARGE
    c[ch] -= credit[graph.node[ch]]
    return c


def station_constant(disc: Discretisation) -> float:
    """C * rho * sum of chargers over stations and steps: the station term with no car charging."""
    w = disc.weights
    return float(w.station_deviation * w.preferred_utilisation * disc.chargers[disc.station_nodes].sum()
                 * disc.horizon)


def greedy_paths(disc: Discretisation, graphs: list[CarGraph]) -> list[CarPath]:
    """Cars in turn take their cheapest path among chargers the earlier cars left free."""
    used = np.zeros((len(disc.network.nodes), disc.horizon), dtype=np.int64)
    paths: list[CarPath] = []
    for g in graphs:
        cost = g.cost.copy()
        ch = np.flatnonzero(g.kind == ArcKind.CHARGE)
        full = used[g.node[ch], g.k[ch]] >= disc.chargers[g.node[ch]]
        cost[ch[full]] = np.inf
        _, arcs = shortest_path(g, cost)
        if arcs.size == 0:  # cannot happen: waiting is always possible; keep the guard explicit
            raise RuntimeError(f"car {g.setup.car.id}: no path left")
        for a in arcs:
            if g.kind[a] == ArcKind.CHARGE:
                used[g.node[a], g.k[a]] += 1
        paths.append(CarPath(g, arcs))
    return paths


@dataclass
class Bounds:
    """Pruned graphs, the greedy incumbent and its cost, and a valid lower bound."""

    graphs: list[CarGraph]
    incumbent: list[CarPath]
    upper: float
    lower: float
    arcs_before: int
    arcs_after: int


def prune_by_bounds(disc: Discretisation, graphs: list[CarGraph], tol: float = 1e-6) -> Bounds:
    """Drop arcs a with f(tail) + c(a) + g(head) > UB_c, where UB_c = UB - K - sum of the other
    cars' lower bounds. Any optimal plan P* has cost(p*_c) <= UB_c for every car, so keeps all arcs."""
    incumbent = greedy_paths(disc, graphs)
    sched = assemble_schedule(disc, incumbent, [], solver="greedy", status=Status(TerminationCondition.OPTIMAL),
                              objective=None, bound=None, wall_seconds=0.0)
    upper = sched.costs.total
    k_const = station_constant(disc)
    lb_costs = [lower_bound_costs(disc, g) for g in graphs]
    fwd = [forward(g, c)[0] for g, c in zip(graphs, lb_costs, strict=True)]
    bwd = [backward(g, c) for g, c in zip(graphs, lb_costs, strict=True)]
    lbs = np.array([f[g.sink] for f, g in zip(fwd, graphs, strict=True)])
    lower = k_const + float(lbs.sum())
    pruned: list[CarGraph] = []
    before = after = 0
    for i, g in enumerate(graphs):
        budget = upper - k_const - (lbs.sum() - lbs[i])
        through = fwd[i][g.tail] + lb_costs[i] + bwd[i][g.head]
        keep = through <= budget + tol * max(1.0, abs(upper))
        before += g.n_arcs
        pruned.append(restrict(g, keep))
        after += int(keep.sum())
    return Bounds(pruned, incumbent, upper, lower, before, after)
