"""Each car's time-node-energy graph: states (step, node, level), arcs = what it can do in a step.

A plan is a path from the car's source to its sink; every solver built on this graph (exact MILP,
Lagrangian decomposition, selfish baseline) prices the same arcs. Arc costs hold the separable
terms (value of time, electricity, degradation, terminal cost-to-go and the linear part of the
quadratic terms); the coupled parts (station use, congestion beyond one car, waiting beyond its
linear part) are added by the solver that couples the cars.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order

from solver_core.costtogo import cost_to_go
from solver_core.discretise import CarSetup, Discretisation


class ArcKind(IntEnum):
    DRIVE = 0
    CHARGE = 1
    WAIT = 2
    ARRIVE = 3  # at the destination with enough energy: into the free absorbing mode
    END = 4  # at step H, not arrived: pays the cost-to-go


@dataclass
class CarGraph:
    """Arcs of one car's graph (pruned to states on some source-to-sink path)."""

    setup: CarSetup
    n_states: int
    source: int
    sink: int
    state_level: np.ndarray
    tail: np.ndarray
    head: np.ndarray
    kind: np.ndarray
    k: np.ndarray  # step at which the arc starts
    steps: np.ndarray  # steps of the horizon it covers
    node: np.ndarray  # node of a charge / wait / arrive / end arc, else -1
    edge: np.ndarray  # edge of a drive arc, else -1
    dlevel: np.ndarray  # level change (charge > 0, drive < 0 on arrival)
    cost: np.ndarray
    step_groups: list[np.ndarray] | None = field(default=None, repr=False, compare=False)  # dp.py's cache

    @property
    def n_arcs(self) -> int:
        return int(self.tail.size)


class _ArcBuffer:
    def __init__(self) -> None:
        self.cols: dict[str, list[np.ndarray]] = {
            name: [] for name in ("tail", "head", "kind", "k", "steps", "node", "edge", "dlevel", "cost")
        }

    def add(self, tail: np.ndarray, head: np.ndarray, kind: ArcKind, k: np.ndarray, steps: np.ndarray | int,
            node: np.ndarray | int, edge: np.ndarray | int, dlevel: np.ndarray | int,
            cost: np.ndarray | float) -> None:
        m = tail.size
        if m == 0:
            return
        vals = dict(tail=tail, head=head, kind=np.full(m, int(kind)), k=k,
                    steps=np.broadcast_to(steps, (m,)), node=np.broadcast_to(node, (m,)),
                    edge=np.broadcast_to(edge, (m,)), dlevel=np.broadcast_to(dlevel, (m,)),
                    cost=np.broadcast_to(cost, (m,)))
        for name, v in vals.items():
            self.cols[name].append(np.asarray(v))

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for name, parts in self.cols.items():
            dtype = float if name == "cost" else np.int64
            out[name] = np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype=dtype)
        return out


def build_car_graph(disc: Discretisation, setup: CarSetup, *, wait_arc_cost: float | None = None) -> CarGraph:
    """All plans of one car within the horizon, as a DAG (see module docstring).

    `wait_arc_cost` is the linear cost put on each waiting arc; by default the first increment of
    the quadratic waiting term, w_wait * (2 * waited_steps + 1).
    """
    assert setup.unserved is None
    t = setup.tables
    car = setup.car
    H = disc.horizon
    N = len(disc.network.nodes)
    L1 = t.lmax + 1
    layer = N * L1
    n_dense = (H + 1) * layer
    entry_state = n_dense
    sink = n_dense + 1
    w = disc.weights
    if wait_arc_cost is None:
        wait_arc_cost = w.waiting_quadratic * (2 * car.waited_steps + 1)
    values = cost_to_go(disc, car.vehicle, setup.dest, setup.arrival_level)
    drive_unit = disc.drive_unit
    buf = _ArcBuffer()

    dest, floor = setup.dest, setup.arrival_level
    ks, levels = np.arange(H), np.arange(t.lmin, L1)
    # Node moves, for every (step, node, level) at once.
    kk, nn, ll = (a.ravel() for a in np.meshgrid(ks, np.arange(N), levels, indexing="ij"))
    base = kk * layer + nn * L1 + ll
    at_dest = nn == dest
    free = ~at_dest | (ll < floor)  # at its destination with enough energy a car only arrives
    buf.add(base[free], base[free] + layer, ArcKind.WAIT, kk[free], 1, nn[free], -1, 0, wait_arc_cost)
    gain = t.gain[nn, ll]
    for d in range(1, int(t.gain.max(initial=0)) + 1):
        sel = free & (gain >= d)
        buf.add(base[sel], base[sel] + layer + d, ArcKind.CHARGE, kk[sel], 1, nn[sel], -1, d,
                disc.charge_cost(car.vehicle, nn[sel], kk[sel], d))
    sel = at_dest & (ll >= floor)
    buf.add(base[sel], np.full(int(sel.sum()), sink), ArcKind.ARRIVE, kk[sel], 0, nn[sel], -1, 0, 0.0)
    # Drives, for every (step, edge, level) at once; those ending past H pay the cost-to-go.
    kk, ee, ll = (a.ravel() for a in np.meshgrid(ks, np.arange(len(disc.network.edges)), levels, indexing="ij"))
    c, tau, tail_n, head_n = t.consumption[ee], disc.edge_steps[ee], disc.edge_tail[ee], disc.edge_head[ee]
    sel = (ll - c >= t.lmin) & ((tail_n != dest) | (ll < floor))
    kk, ee, ll, c, tau, head_n = kk[sel], ee[sel], ll[sel], c[sel], tau[sel], head_n[sel]
    tail = kk * layer + tail_n[sel] * L1 + ll
    inside = kk + tau <= H
    i = inside
    buf.add(tail[i], (kk[i] + tau[i]) * layer + head_n[i] * L1 + ll[i] - c[i], ArcKind.DRIVE, kk[i], tau[i], -1,
            ee[i], -c[i], drive_unit * tau[i])
    v = values[head_n[~inside], ll[~inside] - c[~inside]]
    o = np.flatnonzero(~inside)[np.isfinite(v)]
    buf.add(tail[o], np.full(o.size, sink), ArcKind.DRIVE, kk[o], H - kk[o], -1, ee[o], -c[o],
            drive_unit * tau[o] + values[head_n[o], ll[o] - c[o]])
    # Step H: arrive, or pay the cost-to-go.
    last = H * layer + np.arange(N)[:, None] * L1 + np.arange(L1)[None, :]
    nn, lv = np.nonzero(np.isfinite(values))
    ended = np.where((nn == dest) & (lv >= setup.arrival_level), ArcKind.ARRIVE, ArcKind.END)
    for kind in (ArcKind.ARRIVE, ArcKind.END):
        sel = ended == kind
        buf.add(last[nn[sel], lv[sel]], np.full(int(sel.sum()), sink), kind, np.full(int(sel.sum()), H), 0,
                nn[sel], -1, 0, values[nn[sel], lv[sel]])
    # Source: the car's start (after any pending steps), or the forced rest of its current edge.
    start_step = min(setup.start_step, H)
    start_state = start_step * layer + setup.start_node * L1 + setup.start_level
    if setup.entry_edge is not None:
        e = setup.entry_edge
        if setup.entry_steps <= H:
            buf.add(np.array([entry_state]), np.array([start_state]), ArcKind.DRIVE, np.array([0]),
                    setup.entry_steps, -1, e, -setup.entry_levels, drive_unit * setup.entry_steps)
        else:
            v = values[setup.start_node, setup.start_level]
            buf.add(np.array([entry_state]), np.array([sink]), ArcKind.DRIVE, np.array([0]), H, -1, e,
                    -setup.entry_levels, drive_unit * setup.entry_steps + v)
        source = entry_state
    else:
        source = start_state
    arcs = buf.arrays()
    return _prune(setup, arcs, n_dense + 2, source, sink, L1, setup.initial_level)


def _prune(setup: CarSetup, arcs: dict[str, np.ndarray], n_states: int, source: int, sink: int, L1: int,
           entry_level: int) -> CarGraph:
    """Keep the arcs on some source-to-sink path (forward and backward reachability)."""
    tail, head = arcs["tail"], arcs["head"]
    fwd = coo_matrix((np.ones(tail.size), (tail, head)), shape=(n_states, n_states)).tocsr()
    reach = np.zeros(n_states, dtype=bool)
    reach[breadth_first_order(fwd, source, directed=True, return_predecessors=False)] = True
    back = np.zeros(n_states, dtype=bool)
    back[breadth_first_order(fwd.T.tocsr(), sink, directed=True, return_predecessors=False)] = True
    level = np.arange(n_states) % L1
    level[n_states - 2] = entry_level
    level[n_states - 1] = -1
    dense = CarGraph(setup=setup, n_states=n_states, source=source, sink=sink, state_level=level,
                     **{name: arcs[name] for name in ("tail", "head", "kind", "k", "steps", "node", "edge", "dlevel",
                                                      "cost")})
    return restrict(dense, reach[tail] & back[head])


def restrict(g: CarGraph, keep: np.ndarray) -> CarGraph:
    """The graph with only the `keep` arcs, its states renumbered densely (order preserved)."""
    states = np.unique(np.concatenate([g.tail[keep], g.head[keep], [g.source, g.sink]]))
    remap = np.full(g.n_states, -1, dtype=np.int64)
    remap[states] = np.arange(states.size)
    return CarGraph(
        setup=g.setup, n_states=int(states.size), source=int(remap[g.source]), sink=int(remap[g.sink]),
        state_level=g.state_level[states], tail=remap[g.tail[keep]], head=remap[g.head[keep]],
        kind=g.kind[keep], k=g.k[keep], steps=g.steps[keep], node=g.node[keep], edge=g.edge[keep],
        dlevel=g.dlevel[keep], cost=g.cost[keep],
    )
