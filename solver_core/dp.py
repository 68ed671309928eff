"""Dynamic programming on a car's graph (a DAG ordered by arc start step), vectorised per step."""

from __future__ import annotations

import numpy as np

from solver_core.timegraph import CarGraph


def _groups(graph: CarGraph) -> list[np.ndarray]:
    """Arc indices grouped by start step, in increasing step order (cached on the graph)."""
    if graph.step_groups is None:
        order = np.argsort(graph.k, kind="stable")
        cuts = np.flatnonzero(np.diff(graph.k[order])) + 1
        graph.step_groups = np.split(order, cuts)
    return graph.step_groups


def forward(graph: CarGraph, cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cheapest cost from the source to every state, and the arc reaching it (-1: none)."""
    dist = np.full(graph.n_states, np.inf)
    pred = np.full(graph.n_states, -1, dtype=np.int64)
    dist[graph.source] = 0.0
    for grp in _groups(graph):
        cand = dist[graph.tail[grp]] + cost[grp]
        heads = graph.head[grp]
        # best arc per head within the group, then compare with what the head already has
        order = np.lexsort((cand, heads))
        h_sorted = heads[order]
        first = np.ones(order.size, dtype=bool)
        first[1:] = h_sorted[1:] != h_sorted[:-1]
        best = order[first]
        h, c = heads[best], cand[best]
        better = c < dist[h]
        dist[h[better]] = c[better]
        pred[h[better]] = grp[best[better]]
    return dist, pred


def backward(graph: CarGraph, cost: np.ndarray) -> np.ndarray:
    """Cheapest cost from every state to the sink."""
    dist = np.full(graph.n_states, np.inf)
    dist[graph.sink] = 0.0
    for grp in reversed(_groups(graph)):
        cand = dist[graph.head[grp]] + cost[grp]
        np.minimum.at(dist, graph.tail[grp], cand)
    return dist


def shortest_path(graph: CarGraph, cost: np.ndarray) -> tuple[float, np.ndarray]:
    """Cost and arcs (in order) of the cheapest source-to-sink path; (inf, []) if none."""
    dist, pred = forward(graph, cost)
    if not np.isfinite(dist[graph.sink]):
        return float("inf"), np.zeros(0, dtype=np.int64)
    arcs: list[int] = []
    s = graph.sink
    while s != graph.source:
        a = int(pred[s])
        arcs.append(a)
        s = int(graph.tail[a])
    return float(dist[graph.sink]), np.array(arcs[::-1], dtype=np.int64)
