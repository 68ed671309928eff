"""Selfish baselines: every car plans alone, then stations serve first come, first served.

1. Each car's own plan on the free network, ignoring all other cars, in one of two senses:
   - `fastest` (the baseline of issue 3, `solve_selfish`): the least time to the destination, every
     driving, charging or waiting step one step of time, a trip the horizon cannot finish by its
     least remaining time; electricity and battery wear only break ties;
   - `cheapest` (`solve_selfish_cheapest`, a stronger baseline): its own share of the aggregate
     objective (value of time driving and charging, electricity, degradation, cost-to-go at the
     horizon, one car's share of congestion w_cong per driving step and the first waiting
     increment); no station price (it does not know who else will be there).
2. The plans are then played out together: each car performs its planned moves in order (drive an
   edge, charge d levels, wait); a car that wants to charge when every plug is busy queues (waits,
   which costs) and is served first come, first served (a car already charging keeps its plug, then
   the longest queued, then car order). Its later moves shift in time; at the horizon it pays the
   cost-to-go from where it really is. The result is a feasible plan (capacity respected), priced by
   the same aggregate objective as every solver.
"""

from __future__ import annotations

import time

import numpy as np

from solver_core.discretise import CarSetup, Discretisation
from solver_core.lagrange.assemble import car_paths
from solver_core.lagrange.core import K_ARRIVE, K_CHARGE, K_DRIVE, K_END, K_WAIT, Engine, SimResult
from solver_core.lagrange.waited import best_move
from solver_core.plan import assemble_schedule
from solver_core.problem import Problem
from solver_core.schedule import Schedule, Status, TerminationCondition
from solver_core.solvers.common import split_cars
from solver_core.vehicle import Vehicle

#: Dollars of electricity and wear that weigh as much as one hour in the `fastest` plans (tie-breaks).
TIE_PER_HOUR = 1e-4


class TimeOnlyDiscretisation(Discretisation):
    """The same levels, steps and cars, priced in hours of time: a driving or charging step costs Ts,
    electricity and wear TIE_PER_HOUR of their dollars (so they only break ties), no congestion."""

    def __init__(self, problem: Problem) -> None:
        super().__init__(problem)
        self.price = self.price * TIE_PER_HOUR
        self.mean_price = self.mean_price * TIE_PER_HOUR

    @property
    def drive_step_cost(self) -> float:
        return self.ts_h

    @property
    def drive_unit(self) -> float:
        return self.ts_h

    @property
    def charge_time_cost(self) -> float:
        return self.ts_h

    def degradation_cost(self, vehicle: Vehicle, kwh: np.ndarray | float) -> np.ndarray:
        return TIE_PER_HOUR * super().degradation_cost(vehicle, kwh)


def lone_moves(eng: Engine, *, congestion: float, waiting: float) -> list[list[tuple[int, int]]]:
    """Each car's planned moves [(kind, arg)] from its lone best response, a driving step priced
    `congestion` on top of its own cost and a waiting step `waiting`."""
    eng.mu[:] = congestion
    eng.lam[:] = 0.0
    for p in eng.pi:
        p[:] = waiting
    eng.backward()
    sim = eng.simulate(capacity=False, record=True)
    moves: list[list[tuple[int, int, int]]] = [[] for _ in range(eng.n_cars)]
    for cars, ks, kinds, args, _, _ in sim.decisions:
        for c, k, kd, a in zip(cars.tolist(), ks.tolist(), kinds.tolist(), args.tolist(), strict=True):
            moves[c].append((k, kd, a))
    return [[(kd, a) for _, kd, a in sorted(m)] for m in moves]


def play_fcfs(eng: Engine, plans: list[list[tuple[int, int]]], lone: Engine | None = None) -> SimResult:
    """Play each car's moves [(kind, arg)] out with first-come-first-served queues at stations (the
    moves must be valid from the car's start: see `replayable`). A car whose moves run out before
    it arrives (a previous tick's plan) goes on by its lone best response from `lone`'s value
    tensors and prices (an engine over the same cars after `lone_moves`), or waits without one."""
    H = eng.H
    n = eng.n_cars
    plans = [list(m) for m in plans]
    if lone is not None:
        lone_dc = lone.drive_costs(lone.mu)
        lone_lam = lone.charge_prices()
    node = eng.start_node.tolist()
    level = eng.start_level.tolist()
    tnext = eng.start_step.tolist()
    done = [False] * n
    for c in np.flatnonzero((eng.entry_edge >= 0) & (eng.entry_steps > H)):
        done[c] = True
    pos = [0] * n
    queued_since: list[int | None] = [None] * n
    charging_prev: list[int] = [-1] * n  # node charged at in the previous step
    dec: list[tuple[int, int, int, int, int, int]] = []
    chargers = eng.disc.chargers
    for k in range(H + 1):
        active = [c for c in range(n) if not done[c] and tnext[c] == k]
        requests: dict[int, list[int]] = {}
        for c in active:
            at_dest = node[c] == eng.dest[c] and level[c] >= eng.arr[c]
            if at_dest:
                dec.append((c, k, K_ARRIVE, 0, node[c], level[c]))
                done[c] = True
                continue
            if k == H:
                dec.append((c, k, K_END, 0, node[c], level[c]))
                done[c] = True
                continue
            if pos[c] >= len(plans[c]):  # only a previous tick's plan runs out before the horizon
                if lone is None:
                    plans[c].append((K_WAIT, 0))
                else:
                    V = lone.blocks[lone.block_of[c]].V
                    pi = float(lone.pi[lone.block_of[c]][lone.group_of[c]])
                    plans[c].append(best_move(lone, c, k, node[c], level[c], V, V, pi, lone_dc, lone_lam, None))
            kind, arg = plans[c][pos[c]]
            if kind == K_CHARGE:
                if queued_since[c] is None:
                    queued_since[c] = k
                requests.setdefault(node[c], []).append(c)
                continue
            if kind == K_END:
                dec.append((c, k, K_END, 0, node[c], level[c]))
                done[c] = True
                continue
            if kind == K_ARRIVE:  # cannot happen before reaching the destination; guard
                dec.append((c, k, K_END, 0, node[c], level[c]))
                done[c] = True
                continue
            pos[c] += 1
            charging_prev[c] = -1
            if kind == K_WAIT:
                dec.append((c, k, K_WAIT, 0, node[c], level[c]))
                tnext[c] = k + 1
            else:  # drive
                e = arg
                blk = eng.blocks[eng.block_of[c]]
                dec.append((c, k, K_DRIVE, e, node[c], level[c]))
                level[c] -= int(blk.cons[e])
                node[c] = int(eng.head[e])
                tnext[c] = k + int(eng.tau[e])
                if tnext[c] > H:
                    done[c] = True
        for st, cars in requests.items():
            cars.sort(key=lambda c, st=st: (charging_prev[c] != st, queued_since[c], c))
            cap = int(chargers[st])
            for i, c in enumerate(cars):
                if i < cap:
                    d = plans[c][pos[c]][1]
                    dec.append((c, k, K_CHARGE, d, st, level[c]))
                    level[c] += d
                    pos[c] += 1
                    charging_prev[c] = st
                    queued_since[c] = None
                else:
                    dec.append((c, k, K_WAIT, 0, st, level[c]))
                    charging_prev[c] = -1
                tnext[c] = k + 1
    arr = np.array(dec, dtype=np.int64).reshape(-1, 6)
    decisions = [tuple(arr[:, i].copy() for i in range(6))]
    return SimResult(sep=np.zeros(n), v=np.zeros((eng.E, H)), U=np.zeros((eng.st_all.size, H), dtype=np.int64),
                     W=np.zeros(n, dtype=np.int64), cost=float("nan"), decisions=decisions)


def replayable(eng: Engine, c: int, moves: list[tuple[int, int]]) -> bool:
    """Whether car `c` can perform `moves` from its start whatever the delays: every drive leaves the
    car's node and keeps the level at or above the reserve, every charge is at a chargeable station
    within the gain table, and every state on the way can still reach the destination (a queue may
    stop the plan there at the horizon)."""
    blk = eng.blocks[eng.block_of[c]]
    g = eng.group_of[c]
    node, level = int(eng.start_node[c]), int(eng.start_level[c])
    for kind, arg in moves:
        if kind == K_DRIVE:
            if not 0 <= arg < eng.E or int(eng.tail[arg]) != node or level - int(blk.cons[arg]) < blk.lmin:
                return False
            node, level = int(eng.head[arg]), level - int(blk.cons[arg])
        elif kind == K_CHARGE:
            if eng.ch_row[node] < 0 or not 1 <= arg <= int(blk.gain[node, level]):
                return False
            level += arg
        elif kind in (K_ARRIVE, K_END):
            break
        elif kind != K_WAIT:
            return False
        if not np.isfinite(blk.vctg[node, level, g]):
            return False
    return True


def selfish_plan(disc: Discretisation, setups: list[CarSetup], *, fastest: bool = False) -> tuple[Engine, SimResult]:
    """The engine (float64 values: exact ties, so the baseline is reproducible) and the realised
    decisions of the selfish baseline (only `decisions` of the result is filled): each car's lone
    fastest plan (`fastest`) or its lone cheapest one."""
    eng = Engine(disc, setups, dtype=np.float64)
    if not fastest:
        return eng, plans_on(eng, {})[0]
    timed = TimeOnlyDiscretisation(disc.problem)
    lone = Engine(timed, [timed.cars[s.index] for s in setups], dtype=np.float64)
    return eng, play_fcfs(eng, lone_moves(lone, congestion=0.0, waiting=timed.ts_h))


def start_plans(disc: Discretisation, setups: list[CarSetup],
                keep: dict[int, list[tuple[int, int]]]) -> tuple[SimResult, SimResult | None, int]:
    """`plans_on` a float64 engine of its own, freed as they return: a solve that had held the engine
    (748 MB of tensors at 1000 Chicago-Sketch cars) made its slices on pages never used before, 1.5 s
    for 392 MB against 0.15-0.21 s on pages freed a moment before."""
    return plans_on(Engine(disc, setups, dtype=np.float64), keep)


def plans_on(eng: Engine, keep: dict[int, list[tuple[int, int]]]) -> tuple[SimResult, SimResult | None, int]:
    """On `eng` (float64 values: exact ties), the cheapest selfish plan, and (when `keep` is not
    empty) the same except that each car c of `keep` follows `keep[c]` (its previous tick's remaining
    moves) where those are still `replayable`, with the number of cars that did."""
    moves = lone_moves(eng, congestion=eng.w_cong, waiting=eng.w_wait)
    selfish = play_fcfs(eng, moves)
    if not keep:
        return selfish, None, 0
    kept = 0
    for c, m in keep.items():
        if replayable(eng, c, m):
            moves[c] = m
            kept += 1
    return selfish, play_fcfs(eng, moves, lone=eng), kept


def solve_selfish(problem: Problem, *, time_limit: float = 60.0) -> Schedule:
    """Each car's lone fastest plan, played out with first-come-first-served station queues."""
    return _solve(problem, fastest=True)


def solve_selfish_cheapest(problem: Problem, *, time_limit: float = 60.0) -> Schedule:
    """Each car's lone cheapest plan (its own share of the objective), first come first served."""
    return _solve(problem, fastest=False)


def _solve(problem: Problem, *, fastest: bool) -> Schedule:
    t0 = time.perf_counter()
    disc = Discretisation(problem)
    setups, unserved = split_cars(disc)
    sense = "fastest" if fastest else "cheapest"
    name = "selfish" if fastest else "selfish-cheapest"
    notes = [f"{name}: each car's lone {sense} plan, first-come-first-served queues at stations"]
    status = Status(TerminationCondition.FEASIBLE, "baseline: feasible, no optimality claim for the fleet")
    if not setups:
        return assemble_schedule(disc, [], unserved, solver=name, status=status, objective=None, bound=None,
                                 wall_seconds=time.perf_counter() - t0, notes=notes)
    eng, sim = selfish_plan(disc, setups, fastest=fastest)
    paths = car_paths(eng, sim)
    sched = assemble_schedule(disc, paths, unserved, solver=name, status=status, objective=None, bound=None,
                              wall_seconds=time.perf_counter() - t0, notes=notes)
    queued = sum(1 for p in sched.cars for s in p.timeline if s.mode.value == "waiting")
    sched.notes.append(f"{queued} car-steps waiting in the realised plan")
    sched.wall_seconds = time.perf_counter() - t0
    return sched
