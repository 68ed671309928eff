"""Re-plans with waiting priced per path: the last stage of the local search (ruin and recreate).

The group re-plans of `improve` price a waiting step at one constant, which misleads where queues
are long and the quadratic waiting cost decides who waits: a car that waits 6 steps pays 3.6, two
cars that wait 3 pay 1.8. Here a few cars that meet at one station are taken out and put back one
at a time, each against all the others' true marginal costs by a DP over (step, node, level,
waited steps), so its own waiting costs exactly w((W0+W)^2 - W0^2) up to `WAIT_CAP` waited steps;
the result is kept only if the true aggregate cost falls. Each car put back costs up to WAIT_CAP+1
small backward passes, so this runs only once the group search has converged (small or lightly
loaded problems).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from solver_core.lagrange.core import K_ARRIVE, K_CHARGE, K_DRIVE, K_END, K_WAIT, Engine, SimResult
from solver_core.lagrange.improve import (
    StepClock,
    at_stations,
    combined,
    evaluate,
    never,
    others_of,
    plan_rows,
    set_marginal_prices,
)
from solver_core.lagrange.kernels import waited_walk

#: Waited steps tracked exactly; beyond it each further step is priced at the cap's increment.
WAIT_CAP = 16


def best_move(eng: Engine, c: int, k: int, node: int, level: int, here: np.ndarray, after_wait: np.ndarray,
              wait_cost: float, dc: np.ndarray, lam_ch: np.ndarray, used: np.ndarray | None) -> tuple[int, int]:
    """Car c's cheapest move at (k, node, level) by the value tensors `here` (after a drive or a
    charge) and `after_wait` (after a wait costing `wait_cost`), drives priced `dc`, charges by the
    engine's charge costs plus `lam_ch`; with `used`, only where a plug is left at step k."""
    blk = eng.blocks[eng.block_of[c]]
    g, P, H = int(eng.group_of[c]), blk.P, eng.H
    best_v = wait_cost + float(after_wait[k + 1, node, P + level, g])
    best = (K_WAIT, 0)
    for e in eng.out_pad[node]:
        if e < 0:
            break
        lv = level - int(blk.cons[e])
        if lv < blk.lmin:
            continue
        t = min(k + int(eng.tau[e]), H)
        v = float(dc[e, k]) + float(here[t, int(eng.head[e]), P + lv, g])
        if v < best_v:
            best_v, best = v, (K_DRIVE, int(e))
    r = int(eng.ch_row[node])
    if r >= 0 and (used is None or used[eng.st_row[node], k] < eng.disc.chargers[node]):
        for d in range(1, int(blk.gain[node, level]) + 1):
            v = float(blk.cc[r, k, d] + lam_ch[r, k]) + float(here[k + 1, node, P + level + d, g])
            if v < best_v:
                best_v, best = v, (K_CHARGE, d)
    if not np.isfinite(best_v):
        raise RuntimeError("a car has no finite move (model inconsistency)")
    return best


def walk_waited(sub: Engine, c: int, slices: np.ndarray, used: np.ndarray | None,
                dc: np.ndarray | None = None, lam_ch: np.ndarray | None = None,
                tail: np.ndarray | None = None) -> np.ndarray:
    """Decision rows of car c along the waited-steps value tensors of its block (`slices[s]` for s
    waited steps), charging only where `used[station row, k]` leaves a plug (anywhere: None);
    `dc` and `lam_ch` are the engine's priced drive and charge costs when already at hand; `tail`, the
    price per group of a waiting step from slice cap (the slices' own), else its true increment."""
    H = sub.H
    dc = sub.drive_costs(sub.mu) if dc is None else dc
    lam_ch = sub.charge_prices() if lam_ch is None else lam_ch
    blk = sub.blocks[sub.block_of[c]]
    node, level, k = int(sub.start_node[c]), int(sub.start_level[c]), int(sub.start_step[c])
    waited = int(sub.w0[c])
    cap = len(slices) - 1
    rows: list[tuple[int, int, int, int, int, int]] = []
    if sub.entry_edge[c] >= 0 and sub.entry_steps[c] > H:
        return np.zeros((0, 6), dtype=np.int64)  # the whole horizon on its first edge: nothing to decide
    while True:
        if node == sub.dest[c] and level >= sub.arr[c]:
            rows.append((c, k, K_ARRIVE, 0, node, level))
            break
        if k >= H:
            rows.append((c, k, K_END, 0, node, level))
            break
        s = min(waited, cap)
        wait_cost = (float(tail[sub.group_of[c]]) if tail is not None and waited >= cap
                     else sub.w_wait * (2 * waited + 1))
        kind, arg = best_move(sub, c, k, node, level, slices[s], slices[min(s + 1, cap)], wait_cost, dc, lam_ch,
                              used)
        rows.append((c, k, kind, arg, node, level))
        if kind == K_WAIT:
            waited += 1
            k += 1
        elif kind == K_CHARGE:
            if used is not None:
                used[sub.st_row[node], k] += 1
            level += arg
            k += 1
        else:
            level -= int(blk.cons[arg])
            k += int(sub.tau[arg])
            node = int(sub.head[arg])
            if k > H:  # still on the edge at the horizon: its terminal cost is priced by `evaluate`
                break
    return np.array(rows, dtype=np.int64).reshape(-1, 6)


def waited_rows(eng: Engine, stacks: list[np.ndarray], cars: np.ndarray, *, reference: bool = False,
                tail: list[np.ndarray] | None = None) -> np.ndarray:
    """Decision rows (by car) of `cars` along their blocks' waited-steps value tensors, `stacks[b][s]`
    for s waited steps, capacity ignored: `walk_waited` for each, by the compiled kernel
    (`kernels.waited_walk`; `reference`: by `walk_waited` itself, the kernel's cross-check). `tail[b]`:
    the slices' price per group of a waiting step from slice cap (`Engine.waited_values`)."""
    dc, lam_ch = eng.drive_costs(eng.mu), eng.charge_prices()
    # the tail prices as the slices charged them (rounded to their dtype), so the walks' argmin is theirs
    charged = None if tail is None else [t.astype(eng.dtype).astype(float) for t in tail]
    if reference:
        parts = [walk_waited(eng, c, stacks[eng.block_of[c]], None, dc, lam_ch,
                             None if charged is None else charged[eng.block_of[c]]) for c in cars.tolist()]
    else:
        parts = []
        skip = (eng.entry_edge >= 0) & (eng.entry_steps > eng.H)  # the whole horizon on the first edge
        for b, blk in enumerate(eng.blocks):
            mine = cars[eng.block_of[cars] == b]
            buf = np.empty((mine.size * (eng.H + 2), 6), dtype=np.int64)  # at most a row a step, and the end
            n = waited_walk(stacks[b], blk.P, mine, eng.group_of, eng.start_node, eng.start_level, eng.start_step,
                            eng.w0, eng.dest, eng.arr, skip[mine], float(eng.w_wait), eng.out_pad, blk.cons,
                            blk.lmin, eng.tau, eng.head, dc, eng.ch_row, blk.gain, blk.cc, lam_ch, eng.H,
                            np.zeros(0) if charged is None else charged[b], buf)
            parts.append(buf[:n])
    rows = np.concatenate(parts) if parts else np.zeros((0, 6), dtype=np.int64)
    return rows[np.argsort(rows[:, 0], kind="stable")]


def capacity_walk(eng: Engine, stacks: list[np.ndarray]) -> np.ndarray:
    """A plan within capacity from the waited-steps slices `stacks` at the engine's prices: the cars
    walked one after another in order of their start step, each charging only where those before it
    left a plug, waiting at its true increment. Dearer than the search's plans, but the search from
    it reaches cheaper ones than from the selfish plan (`bench/search.py --walk-after`)."""
    dc, lam_ch = eng.drive_costs(eng.mu), eng.charge_prices()
    used = np.zeros((eng.st_all.size, eng.H), dtype=np.int64)
    parts = [walk_waited(eng, c, stacks[eng.block_of[c]], used, dc, lam_ch)
             for c in np.argsort(eng.start_step, kind="stable").tolist()]
    return np.concatenate(parts) if parts else np.zeros((0, 6), dtype=np.int64)


def walk_at(eng: Engine, stacks: list[np.ndarray], prices: tuple[np.ndarray, np.ndarray],
            walk: Callable[[Engine, list[np.ndarray]], np.ndarray]) -> np.ndarray:
    """`walk(eng, stacks)` along slices at the prices (mu, lam) `prices`, computed into `stacks` (their
    contents are overwritten; the engine's own prices are left as they were)."""
    held = eng.mu, eng.lam
    eng.mu, eng.lam = prices[0].copy(), prices[1].copy()
    try:
        eng.waited_values(stacks[0].shape[0] - 1, into=stacks)
        return walk(eng, stacks)
    finally:
        eng.mu, eng.lam = held


def capacity_walk_at(eng: Engine, stacks: list[np.ndarray], prices: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """`capacity_walk` along slices at the prices (mu, lam) `prices` (`walk_at`)."""
    return walk_at(eng, stacks, prices, capacity_walk)


def _reinsert(eng: Engine, cur: SimResult, rows: np.ndarray, order: np.ndarray,
              cap: int) -> tuple[SimResult, np.ndarray]:
    """`cur` with the cars of `order` removed and put back one by one, each by its waited DP against
    everyone else (the cars put back before it included)."""
    mine = np.isin(rows[:, 0], order)
    others = others_of(cur, evaluate(eng, rows[mine], order, cost=False))
    kept = [rows[~mine]]
    for c in order:
        car = np.array([c])
        sub = Engine(eng.disc, [eng.setups[c]])
        set_marginal_prices(eng, sub, others)
        waited = sub.waited_values(cap)
        assert waited is not None  # no deadline given
        new_rows = walk_waited(sub, 0, waited[1][0], others.U.copy())
        new_rows[:, 0] = c
        others = combined(eng, others, evaluate(eng, new_rows, car, cost=False))
        kept.append(new_rows)
    return others, np.concatenate(kept)


def long_wait_ruin(eng: Engine, rows: np.ndarray, W: np.ndarray, rng: np.random.Generator,
                   max_cars: int) -> np.ndarray | None:
    """A ruin that can shorten a long wait: a car drawn with odds its squared waiting steps (what the
    quadratic waiting cost weighs), then 1 to `max_cars` - 1 of the cars that charge at the station
    where it waits most while it waits there; the long waiter is put back first (it may take their
    plugs, and they queue or go elsewhere). None where the drawn car holds no one up."""
    waited = (eng.w0 + W).astype(float) ** 2
    if max_cars < 2 or not waited.sum() > 0:  # no room for a holder, or no one waits
        return None
    a = int(rng.choice(eng.n_cars, p=waited / waited.sum()))
    waits = rows[(rows[:, 0] == a) & (rows[:, 2] == K_WAIT)]
    if waits.size == 0:  # waited only before the horizon (W0)
        return None
    nodes, counts = np.unique(waits[:, 4], return_counts=True)
    station = nodes[np.argmax(counts)]
    steps = waits[waits[:, 4] == station, 1]
    holding = rows[(rows[:, 2] == K_CHARGE) & (rows[:, 4] == station) & np.isin(rows[:, 1], steps)]
    holders = np.unique(holding[holding[:, 0] != a, 0])
    if holders.size == 0:
        return None
    pick = rng.choice(holders, size=int(rng.integers(1, min(max_cars - 1, holders.size) + 1)), replace=False)
    return np.concatenate([[a], rng.permutation(pick)]).astype(np.int64)


def ruin_recreate(eng: Engine, plan: SimResult, deadline: float, *, seed: int = 0, max_cars: int = 4,
                  enough: Callable[[SimResult], bool] = never, clock: StepClock | None = None,
                  targeted: bool = True) -> tuple[SimResult, int]:
    """Large-neighbourhood search: take 1 to `max_cars` cars and put them back one by one by their
    waited DP, keep the result if the true aggregate cost falls and every station stays within
    capacity; until `deadline` (no move is started that would end past it, judged by the last one's
    time) or `enough(plan)` (shown the current plan before each move) says stop; `clock`: the last
    move's time, kept across calls. Returns (plan, accepted moves). The cars are, where `targeted`,
    a long waiter and cars that hold the plugs it waits for (`long_wait_ruin`), else (and where that
    finds none) cars that charge or wait at one station, drawn at random and put back in a random
    order (seeded). From a 4 s search at 1000 cars, 3 s (`bench/search.py --ruins 3`, seeds 1-3):
    Irish 95 / 175 / 85 saved against 20 / 45 / 23 by random ruins alone, Sioux Falls 133 / 99 / 74
    against 74 / 73 / 48."""
    rng = np.random.default_rng(seed)
    rows = plan_rows(plan)
    cur = evaluate(eng, rows, np.arange(eng.n_cars))
    cap_ok = eng.S_all[:, None]
    accepted = 0
    clock = StepClock() if clock is None else clock
    while clock.fits(deadline) and not enough(cur):
        started = time.perf_counter()
        order = long_wait_ruin(eng, rows, cur.W, rng, max_cars) if targeted else None
        if order is None:
            at_station = at_stations(eng, rows)
            if not at_station.any():
                break
            st = rng.choice(np.unique(rows[at_station, 4]))
            users = np.unique(rows[at_station & (rows[:, 4] == st), 0])
            pick = rng.choice(users, size=int(rng.integers(1, min(max_cars, users.size) + 1)), replace=False)
            order = rng.permutation(pick)
        cap = min(WAIT_CAP, int(cur.W.max(initial=0) + eng.w0.max(initial=0)) + 4)
        cand, cand_rows = _reinsert(eng, cur, rows, order, cap)
        if cand.cost < cur.cost - 1e-9 * max(1.0, abs(cur.cost)) and (cand.U - cap_ok).max(initial=0) <= 0:
            rows = cand_rows
            cand.decisions = [tuple(rows.T.copy())]
            cur = cand
            accepted += 1
        clock.last = time.perf_counter() - started
    return cur, accepted
