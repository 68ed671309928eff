"""Turn the decisions of a simulation into `plan.CarPath`s on minimal per-car graphs (only the arcs
of the chosen path, with the same fields and costs `timegraph.build_car_graph` would give them), so
`plan.assemble_schedule` prices and reports them like every other solver's plans."""

from __future__ import annotations

import numpy as np

from solver_core.lagrange.core import K_ARRIVE, K_CHARGE, K_DRIVE, K_END, K_WAIT, Engine, SimResult
from solver_core.plan import CarPath
from solver_core.timegraph import ArcKind, CarGraph

_KIND = {K_DRIVE: ArcKind.DRIVE, K_CHARGE: ArcKind.CHARGE, K_WAIT: ArcKind.WAIT, K_ARRIVE: ArcKind.ARRIVE,
         K_END: ArcKind.END}


def car_paths(eng: Engine, sim: SimResult) -> list[CarPath]:
    """One CarPath per served car, in `eng.setups` order."""
    disc, H = eng.disc, eng.H
    if sim.decisions:
        cols = [np.concatenate([d[i] for d in sim.decisions]) for i in range(6)]
    else:
        cols = [np.zeros(0, dtype=np.int64) for _ in range(6)]
    car, k, kind, arg, node, level = cols
    order = np.lexsort((k, car))
    car, k, kind, arg, node, level = (a[order] for a in (car, k, kind, arg, node, level))
    bounds = np.searchsorted(car, np.arange(eng.n_cars + 1))
    paths: list[CarPath] = []
    for c, setup in enumerate(eng.setups):
        blk = eng.blocks[eng.block_of[c]]
        g = eng.group_of[c]
        rows: list[tuple[int, int, int, int, int, int, float]] = []  # kind, k, steps, node, edge, dlevel, cost
        levels: list[int] = []
        if setup.entry_edge is not None:
            e, es = setup.entry_edge, setup.entry_steps
            if es <= H:
                rows.append((ArcKind.DRIVE, 0, es, -1, e, -setup.entry_levels, eng.du * es))
            else:
                v = float(blk.vctg[setup.start_node, setup.start_level, g])
                rows.append((ArcKind.DRIVE, 0, H, -1, e, -setup.entry_levels, eng.du * es + v))
            levels.append(setup.initial_level)
        for i in range(bounds[c], bounds[c + 1]):
            kk, kd, a, n, lv = int(k[i]), int(kind[i]), int(arg[i]), int(node[i]), int(level[i])
            levels.append(lv)
            if kd == K_DRIVE:
                tau = int(eng.tau[a])
                c_e = int(blk.cons[a])
                if kk + tau <= H:
                    rows.append((ArcKind.DRIVE, kk, tau, -1, a, -c_e, eng.du * tau))
                else:
                    v = float(blk.vctg[eng.head[a], lv - c_e, g])
                    rows.append((ArcKind.DRIVE, kk, H - kk, -1, a, -c_e, eng.du * tau + v))
            elif kd == K_CHARGE:
                cost = float(disc.charge_cost(setup.car.vehicle, n, kk, a))
                rows.append((ArcKind.CHARGE, kk, 1, n, -1, a, cost))
            elif kd == K_WAIT:
                rows.append((ArcKind.WAIT, kk, 1, n, -1, 0, eng.w_wait * (2 * setup.car.waited_steps + 1)))
            elif kd == K_ARRIVE:
                rows.append((ArcKind.ARRIVE, kk, 0, n, -1, 0, 0.0))
            else:
                rows.append((ArcKind.END, kk, 0, n, -1, 0, float(blk.vctg[n, lv, g])))
        if not levels:
            levels.append(setup.start_level)
        m = len(rows)
        arr = np.array([r[:6] for r in rows], dtype=np.int64).reshape(m, 6)
        state_level = np.array([*levels, -1], dtype=np.int64)[: m + 1]
        graph = CarGraph(
            setup=setup, n_states=m + 1, source=0, sink=m, state_level=state_level,
            tail=np.arange(m, dtype=np.int64), head=np.arange(1, m + 1, dtype=np.int64),
            kind=arr[:, 0], k=arr[:, 1], steps=arr[:, 2], node=arr[:, 3], edge=arr[:, 4], dlevel=arr[:, 5],
            cost=np.array([r[6] for r in rows], dtype=float),
        )
        paths.append(CarPath(graph, np.arange(m, dtype=np.int64)))
    return paths
