"""Scalable solver: Lagrangian decomposition over cars with a certified gap (docs/model.md semantics).

0. Start from the better of the selfish (cheapest sense) realised plan (solver_core.solvers.selfish)
   and, on a warm start, the previous tick's plan replayed where still valid; so the result is never
   worse than that selfish plan.
1. Relax the coupling (station capacity and deviation, congestion, waiting) with copy variables and
   multipliers (see `solver_core.lagrange.core`). Each car's best response is a shortest path in its
   time-node-energy graph; cars sharing (vehicle, destination, arrival level) share one float32
   value tensor, computed by a backward DP over the time layers (a compiled kernel).
2. Dual value = sum of best responses + copy sub-problem minima (less a float32 rounding margin): a
   valid lower bound at any prices. Prices move by a proximal bundle method on the stronger
   relaxation where each car's waiting is priced per path (`solver_core.lagrange.strong`,
   `solver_core.lagrange.bundle`), on a cold start from the selfish plan's marginal costs and its
   queues' chained prices (`queue_prices`); on a warm start first by Polyak subgradient steps with
   one waiting price per destination group. On either start, where the stronger iterations do not
   fit the budget, the Polyak steps alone move them.
3. Primal: capacity-aware forward simulations under the prices now and then, then a local search
   (`solver_core.lagrange.improve`) that re-plans small batches of cars against the others' real
   marginal costs and keeps only improvements, with rounds of small MIPs choosing among the plans
   the stronger price iterations generate, one station's cars at a time
   (`solver_core.lagrange.poolmip`), while those save more per second; once it converges, ruin and recreate
   (`solver_core.lagrange.waited`) with waiting priced per path until the budget ends. Every plan
   respects capacity; the best is kept. Where fork is available the search runs in a child process
   (the second core) while this process moves the prices: for the whole budget from the start plan,
   or, on a cold start whose first LAUNCH_AFTER stronger iterations end early in the budget, from
   the walk within capacity along their slices at their best prices (a far better start).
4. Warm start: prices and plans of the previous tick, shifted by the steps the state advanced.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from solver_core.collector import collector_paused
from solver_core.deadline import DeadlineExceeded, Feed, Forked, LatestValue, can_fork
from solver_core.discretise import Discretisation
from solver_core.lagrange.assemble import car_paths
from solver_core.lagrange.colgen import columns_of, master_of, waited_lower
from solver_core.lagrange.core import K_WAIT, Engine, SimResult
from solver_core.lagrange.improve import StepClock, evaluate, improve, moves_by_car, plan_rows
from solver_core.lagrange.kernels import warm_up
from solver_core.lagrange.poolmip import MipSearch, PlanPool
from solver_core.lagrange.primal import CutPlans, heaviest_moves, rounded_within_capacity_at
from solver_core.lagrange.relink import Relinked, choose_between, within_capacity
from solver_core.lagrange.strong import spare_fits, strong_prices, touch_slices
from solver_core.lagrange.waited import capacity_walk, capacity_walk_at, ruin_recreate
from solver_core.plan import assemble_schedule
from solver_core.problem import Problem
from solver_core.schedule import Schedule, Status, TerminationCondition
from solver_core.solvers.common import split_cars
from solver_core.solvers.selfish import play_fcfs, start_plans

#: After the stronger iterations, the bound at their best prices with up to FINAL_EXTRA_CAP more waited
#: steps (one waited-steps DP, about one iteration's time): a wait past their cap is priced below its
#: true cost there. Irish 1000 cars at 8 waited steps, after 8 / 14 / 20 iterations: +24 / +76 / +110
#: (seed 1) and +30 / +63 / +90 (seed 2) with 12, where 16 and 24 gave no more (tail prices at 12: less).
FINAL_EXTRA_CAP = 4
#: Share of the time left after the selfish start that goes to the local search (the rest: prices).
SEARCH_SHARE = 0.6
#: Part of the search share spent before the price iterations (the rest after them).
FIRST_SEARCH_SHARE = 0.5
#: Cars re-planned together by the local search (smaller: better plans, more passes).
SEARCH_BATCH = 8
#: Sweeps of destination batches before the search alternates station batches and destination
#: batches. Three were better than destination batches alone (Irish, 5 s at 1000 / 15 s at 2000 cars,
#: seeds 1-2: 41.13k / 39.44k / 93.18k / 90.00k against 41.24k / 39.64k / 94.61k / 91.39k); one lets
#: the station sweeps start sooner, which save more per second (a station sweep 650-1000 a second at
#: 1000 Irish cars, the second and third destination sweeps far less): with it and the MIP rounds,
#: run alternately with three and none, plans 41016-41110 / 40284-40285 / 40806-40865 against
#: 41520-41551 / 40057 / 41713 (seeds 1-3, twice each).
SEARCH_SWEEPS = 1
#: The first round of MIPs over generated plans (`poolmip`) gets this share of the last sweeps' time;
#: later ones run while they save more per second than the sweeps, as long as the sweeps took.
MIP_TRIAL = 0.5
#: A pool this many times as large as at the last round of MIPs is tried anew (plans came since).
MIP_RETRY_GROWTH = 2.0
#: ... and no round of MIPs is tried before the sweeps save at most this share of what the first
#: station and destination sweeps saved per second: while they still save much more than a round can
#: (Irish 1000 cars, seed 1: sweeps 580 then 165 a second, a round from an early pool 39 a second).
MIP_TRIAL_SLOWDOWN = 1.0 / 3.0
#: Once the sweeps have converged, ruin and recreate (`waited.ruin_recreate`) runs at least this long
#: (or as long as the last round of MIPs took) before plans that came are pooled, and a round of MIPs
#: over them follows only where the last one saved as much per second or the pool has grown
#: MIP_RETRY_GROWTH times: it had yielded to every plan that came, every 0.2 s at 1000 Irish cars, and
#: made no move in 20 s solves, where its ruins at long waits save 50-90 a second.
LNS_STRETCH = 0.5
#: Part of the price share given to price iterations on the relaxation with waiting priced per path
#: (`lagrange.strong`); the first part goes to the price iterations with a shared waiting price,
#: which are 5-25 times cheaper and reach the target alone on light loads (Irish 10 / 100 cars: 1.0
#: / 1.7 % in 0.06 / 0.24 s; 1.9 / 1.8 % in 2.2 / 1.9 s with all of the share to the stronger ones),
#: but level off well below on heavy ones. Seed 1 of Irish 500 / 1000 / 2000 cars, seed 2 of 1000 /
#: 2000, Sioux Falls 1000 / 2000: gaps 2.99 / 8.37 / 11.27 / 8.38 / 11.09 / 2.95 / 10.15 % with
#: 0.95, 3.01 / 8.18 / 11.43 / 8.33 / 10.87 / 3.15 / 11.09 % with 0.85 (with one run each, the
#: differences are within the runs' spread). Column generation (`lagrange.colgen`) climbs to the
#: same bound in fewer iterations, but its master LP takes seconds from a few hundred cars, and in
#: 5-6 s it gave lower bounds at every size measured (Sioux Falls congested, 60 / 100 / 100 / 200
#: cars: 805.9 / 1082.4 / 2208.4 / 3874.5 against 808.7 / 1086.7 / 2253.0 / 4203.1 with price
#: iterations of one shared step).
STRONG_SHARE = 0.95
#: How they move the prices: a proximal bundle method ("bundle", `lagrange.bundle`) or Polyak steps
#: ("polyak"). Irish 1000 cars / 5 s, seeds 1-3: 7.66 / 6.98 / 9.07 % against 8.76 / 7.68 / 9.39 %;
#: Irish 2000 / 15 s 9.08 % against 10.21 %; Sioux Falls 2000 / 15 s 8.38 % against 8.59 % (one run each).
STRONG_METHOD = "bundle"
#: Waited steps they track exactly: the most, from STRONG_MIN_CAP to STRONG_MAX_CAP, with which
#: STRONG_ITERATIONS of them fit in their window (a longer cap prices long waits exactly and lifts the
#: bound they level off at, but each iteration costs cap + 1 backward passes), fewer only where
#: WAITED_MAX_BYTES would not hold cap + 1 value tensors. Fixed caps, seed 1: Irish 1000 cars / 5 s
#: 8.3 % with 8, 9.1 % with 12; Irish 2000 / 15 s 12.2 % with 7, 11.1 % with 12; Sioux Falls 2000 /
#: 15 s 14.0 % with 8, 11.5 % with 12, 10.7 % with 16. Not raised where it gives fewer: with tail
#: prices and the bound taken again with FINAL_EXTRA_CAP more waited steps a lower cap's iterations
#: bound as high (docs/scalable.md). 24 iterations, not 16, with WAITED_MAX_BYTES at 1.6 GB (2026-12-22,
#: tenth session, in turn, cold): Irish 1000 cars / 5 s, seeds 1-3 twice, 12-13 waited steps and
#: 21-24 iterations against 15 and 19-21 (where 1 GB had held the cap), stated 2.26-2.89 % (median
#: 2.63 %) against 2.64-3.15 % (3.08 %); Irish 2000 / 15 s 24 waited steps against 15, 2.31 / 2.72 %
#: against 2.81 / 3.28 % (bounds +596 / +838). With 16 iterations and 1.6 GB the 5 s solves took
#: 20-21 waited steps and 14-15 iterations: 3.26-4.01 %.
STRONG_MIN_CAP = 4
STRONG_MAX_CAP = 24
STRONG_ITERATIONS = 24
#: They run only where this many fit in their window, their tensors' allocation included (else one
#: waited-steps DP at the best prices): Chicago-Sketch at 1000 cars / 5 s, where memory allows 3
#: waited steps (4 tensors of 245 MB), stated 2.4 % while they ran there (how many was not recorded)
#: and 2.0 % with this rule.
STRONG_MIN_ITERATIONS = 8
#: Memory their value tensors may take; below two waited steps the stronger bound is one waited-steps
#: DP at the best prices, from two tensors (Chicago-Sketch at 1000 cars: 245 MB a tensor, whose first
#: touch costs about 0.5 s on this VM). 1.6 GB holds 24 waited steps at 2000 Irish cars (25 tensors
#: of 60 MB); the machine has 24 GB.
WAITED_MAX_BYTES = 1.6e9
#: Waited steps of that single DP, and the fewest of the warm start's bound at the previous prices.
WAITED_BOUND_CAP = 4
#: The warm start's bound at the previous prices tracks the waited steps the stronger iterations would
#: (4 above the incumbent's longest wait) where its DP takes at most this share of the time left
#: (`bench/warm_bound.py`, the next tick at 1000 cars, the same prices, 4 against 12 waited steps:
#: Irish 37735 / 36106 / 37073 against 38975 / 37643 / 37930, seeds 1-3, 0.09-0.13 s more; Sioux
#: Falls 39738 / 39184 / 38851 against 40477 / 40461 / 39744; Chicago-Sketch equal, its waits short and
#: its DP 0.47-0.74 s at 4, 1.1-1.7 s at 12: a larger share would take that for nothing).
WARM_CAP_SHARE = 0.1
#: Where none above WAITED_BOUND_CAP fits that share, the bound at WAITED_BOUND_CAP is taken if it
#: takes at most this share of the time left.
WARM_BOUND_SHARE = 0.25
#: Up to this many cars the last INTEGER_SHARE of the stronger iterations' window chooses one of the
#: plans they generated per car (a MIP over them, the incumbent and the selfish plan as they start;
#: beyond a few hundred cars HiGHS finds no usable choice in seconds).
MIP_MAX_CARS = 300
INTEGER_SHARE = 0.3
#: First Polyak step factor (halved after 3 iterations without a better bound).
FIRST_STEP = 1.0
#: Capacity-aware primal simulations run every this many price iterations (the search does better).
PRIMAL_EVERY = 4
#: Seconds kept for what follows the search's deadline: the search child's plan coming back (it may
#: overrun by CHILD_GRACE of the window before it is killed), its paths, `assemble_schedule` and the
#: state for the next tick's warm start. Measured after the deadline: 0.15 s at 917 Irish cars, 0.35 s
#: at 1830 (2026-12-17), and up to about three times that in slow spells (history in docs/scalable.md).
#: A fixed part ...
FINISH_S_FIXED = 0.2
#: ... and this many times the finish's own per-car work timed on the start plan (`_finish_probe`):
#: the machine's speed varies by the minute, and that work is what must fit. Solves of 1000 Irish cars
#: in a forked child (as the benchmark runs them; AMD EPYC, 2026-12-18): probe 0.20-0.46 s, the finish
#: 0.30-0.61 s from the deadline, not in step with it (0.22 s probed, 0.53 s taken). With 3 times the
#: probe they ended at 3.85-4.52 s of 5; with 2 times at 4.20-4.89 s, and at up to 5.32 s in a slow
#: spell (where 3 times ended the session's start's solves at 4.58-4.98 s; in a later one two of 12
#: solves, with 3 times, ended at 5.18 / 5.21 s): kept at 3.
FINISH_PROBE_RATIO = 3.0
#: Cars whose schedule the probe assembles (scaled to all cars): a sample, so the probe stays cheap.
FINISH_PROBE_CARS = 100
#: ... but at most this share of the budget (one slow moment multiplied).
FINISH_PROBE_SHARE = 0.3
#: With the search in a child process: it stops this share of the budget before the deadline (to
#: send its plan back), and its plan is awaited up to this share after it; then the child is killed
#: and the last plan it posted is taken (`POST_EVERY`), so an overrun costs at most this much wall time.
CHILD_MARGIN = 0.02
CHILD_GRACE = 0.03
#: The search child posts its best plan to shared memory at most once per this share of the budget.
POST_EVERY = 0.05
#: Path relinking (`lagrange.relink`) on a warm start, with the search in a child process: this
#: process walks the cars within capacity along its first stronger iteration's slices, at the
#: previous tick's prices (`waited.capacity_walk`, 0.07-0.18 s at 917 Irish cars), and hands the walk
#: over; the child, which started from the replayed plan, searches from the walk for RELINK_SEARCH of
#: its time then left (not under RELINK_MIN_SECONDS), then chooses between that plan and its own car
#: by car (a MIP) with the rest. Irish 1000 cars, 5 s, the next tick (`bench/scale.py`'s: one step
#: on, 2 % more cars), 13 pairs over seeds 1-6 in four runs: plans 197 cheaper on average
#: (10 of 13 cheaper, from -496 to +184; e.g. seeds 1-6 in one run: 40897 / 40170 / 40852 / 41418 /
#: 41542 / 40987 against 41237 / 40082 / 40668 / 41670 / 41493 / 41162), but the time to reach the
#: cold solve's gap no shorter (median 0.90 of the cold time against 0.86: the search from the replay
#: waits while the second plan is searched). Relinking only after a first round of sweeps from the
#: replay gained nothing (41064 on average against 41052 without, 40978 at once), it then has too
#: little time left. Not with this walk on a cold start (there the second plan comes later, from
#: better prices, as it does on a warm start after this one: LATE_SHARES): there the search from the selfish plan
#: has not converged when the walk is ready (after 1.9-2.5 s of the child's 4 s) and every second of
#: it counts; relinking from a walk at 30 / 40 % of the child's window gave plans 100-350 dearer
#: (seeds 1-3, twice), though, from the same plans searched alone on one core, the choice between the
#: two saved 125-355; the choice with the walk itself, unsearched, at 65 / 75 % of the window was no
#: better than none (within the runs' noise, and once the child overran its deadline).
RELINK_SEARCH = 0.55
#: On a cold start the search child is launched from the capacity walk along the stronger price
#: iterations' slices (at their best bound's prices) after LAUNCH_AFTER of them, or at the first one
#: to end past LAUNCH_SHARE of the time left after the start plans, whichever comes first; at once,
#: from the selfish plan, where LAUNCH_AFTER of them would not end by then (or LAUNCH_AFTER is 0).
#: The search alone from such a walk ends far cheaper than from the selfish plan in half the time
#: (`bench/search.py --walk-after 12 --walk-cap 8`, seed 1: 2000 Irish cars 89799 in 6 s against
#: 91066 in 12 s, Sioux Falls 103018 against 103554). Solves of 15 s, 2000 cars, seeds 1-2 against
#: the launch at once: Irish 89650 / 87162 against 90588 / 87394 (after 12, at the best prices;
#: 90418 / 87288 at the last iteration's prices), Sioux Falls 103078 / 108640 against 104065 /
#: 109516; seed 1 after 8 / 16: Irish 90515 / 89601, Sioux Falls 103594 / 102856. At 1000 Irish
#: cars in 5 s the launch at 40 % came after 5-9 iterations and the plans were no cheaper (-150 to
#: +390, seeds 1-3 twice): there LAUNCH_AFTER of them do not fit and the search starts at once. At
#: 40 % the 2000 Irish cars' solve in a fresh process (each of `bench/scale.py`'s) was on the edge
#: of fitting (started at once in 1 of 2; the benchmark's three gained nothing, 90539); at 50 % it launched
#: in 3 of 3, plans 89666-89766 against 90540-90783 at once. On a machine running 1.6 times slower
#: (Sioux Falls launched 3.8-4.4 s in instead of 2.4-2.6) the 2000 Irish cars' 16 iterations did not
#: fit in half the time in 1 of 2 solves, and the search started at once as before.
#: The search from a walk needs seconds to converge (at 1000 Irish cars it still gains from 3 to 6 s),
#: so the launch is delayed only where at least LAUNCH_MIN_SEARCH seconds would be left after its
#: latest time: never in a 5 s solve, whose search starts at once (and may meet the target within a
#: second there, as before the launch).
LAUNCH_AFTER = 16
LAUNCH_SHARE = 0.5
LAUNCH_MIN_SEARCH = 4.0
#: With the search in a child, once each of these shares of the time left after the start plans
#: has passed (judged after each stronger iteration), this process makes a plan within capacity of
#: the bundle's primal (`bundle_primal_plan`: played out with queues, or rounded at its best prices,
#: the cheaper) and hands it to the child, which searches from it and chooses between the two plans
#: (`relink`). Measured with the rounding alone, before the played-out plan: the search from the selfish
#: plan or an early walk converges to plans the price iterations' later prices beat: 15 s at 2000
#: cars, seeds 1-2, in turn (docs/scalable.md): Sioux Falls 99567 / 104286 rounded at 0.6 against
#: 99878 / 105551 with every car walked at those prices instead and 102701 / 108135 without; Irish
#: 88626 / 86220 against 89401 / 86389 and 89431 / 86601; 1000 Irish cars in 5 s -267 / +142 / -184
#: on average (seeds 1-3, three runs against two), within the runs' spread. At 0.5 / 0.7 / 0.6 and
#: 0.8 no better over two runs. On a warm start too, after the relinking with the first slices' walk
#: (the next tick, 15 s, target 0, two pairs each): 2000 Irish cars -178 / -202, 2000 Sioux Falls cars
#: -48 / -168; 1000 Irish cars in 5 s +26 on average over six pairs. At 0.7 since the chained queue
#: prices and the caps for 24 iterations (2026-12-22, tenth session, in turn, cold): Irish 2000 / 15 s
#: at the 2 % target in all three solves of seed 1 (13.1-13.3 s; 2.16-2.23 % at 0.6), seed 2 2.39-2.42 %
#: against 2.44-2.48 %; Irish 1000 / 5 s within the spread (median 2.59 % against 2.69 %, seeds 1-3
#: twice).
LATE_SHARES: tuple[float, ...] = (0.7,)
#: On a cold start with two cores or more, the search child is launched only once this share of the
#: time left after the start plans has passed (judged after each stronger iteration), from the
#: bundle's primal plan (`bundle_primal_plan`, as the late hand-over's), and until then the stronger
#: iterations' waited-steps DP runs on two threads (`lagrange.pipeline`: 1.65 times faster at 1000
#: Irish cars); 0: the search child from the start, as LAUNCH_AFTER says, and the DP on one thread
#: (so also up to MIP_MAX_CARS cars, where the stronger iterations end early for their plans' MIP).
#: At 1000 Irish cars in 5 s the search from the selfish plan ended dearer than the bundle's plans
#: played out in 9 of 9 solves (2026-12-22): its time there is worth more to the price iterations.
PIPELINED_LAUNCH_SHARE = 0.7
#: The waited-steps DP's time on two threads, as a share of its time on one (`_strong_cap`'s estimate).
PIPELINED_DP_TIME = 0.6
RELINK_MIN_SECONDS = 0.5
#: The choice between the two plans is skipped where the dearer costs more than this share above the
#: cheaper (the cheaper is searched on): at 2000 cars its MIP took 1.46-1.65 s of the 5.5 s left after
#: the late rounding. Over this session's solves it found a cheaper combination with the plans
#: 0.24-0.96 % apart (-0.2 to -143; -197 between two searched roundings 0.7 % apart at 2000 Sioux
#: Falls cars), nothing in eight others 0.43-3.8 % apart (1.01 % and 3.8 % among them).
RELINK_APART = 0.01
#: The choice's MIP ends this share of that time (at least 0.1 s) before the search's deadline (set to
#: end there, it overran by up to 0.15 s of 2.6 at 1000 Irish cars; with this margin it ended 0.01-0.05
#: s past its own deadline, before the search's).
RELINK_MARGIN = 0.1
#: Room in the searching child's feed, in plans of the largest size a plan can have (each car
#: deciding at every step, as int32); real plans are a fraction of that, and what does not fit is
#: dropped (with a note).
FEED_PLANS = 48
#: The bundle's plans played out with queues (`_PlayedOut`) at most once per this many times their own
#: time (about a tenth of the price iterations' time); 0: never.
PLAYED_OUT_SPACING = 9.0
#: The waited steps at which `queue_prices` prices the step a plug-step spares each queueing car (at
#: most its own): the selfish plan's queues wait far longer than a coordinated plan's cars do (its
#: own waits, 20-30 steps at a one-plug station, priced the station's plug-steps at 80-150 where the
#: stronger iterations take them to 0-11). Irish 1000 cars, 12 waited steps, seeds 1-3, best bound
#: after 5 / 10 / 15 iterations: +61 / +141 / +152, +68 / +93 / +153, +114 / +370 / +189 over the
#: mean-wait prices before; every car at 1 or 3 waited steps no better (docs/scalable.md, "Chained
#: queue prices").
QUEUE_WAITS = 2


@dataclass
class WarmStart:
    """Prices from a previous solve, keyed so they survive a changed car set.

    `mu[(tail, head)]` and `lam[station]` are arrays over the previous problem's steps; `pi` maps
    (vehicle, destination id, arrival level) to the waiting price; `moves[car id]` is the car's plan
    as [(step, kind, arg)] (kinds of `lagrange.core`). `shift` steps are dropped from the front when
    applied (the state advanced that many steps along the plan); a car whose remaining moves are no
    longer valid from its observed state (telemetry moved it) starts from its selfish plan instead.
    """

    mu: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    lam: dict[str, np.ndarray] = field(default_factory=dict)
    pi: dict[tuple[object, str, int], float] = field(default_factory=dict)
    shift: int = 0
    moves: dict[str, list[tuple[int, int, int]]] = field(default_factory=dict)

    def shifted(self, steps: int) -> WarmStart:
        return WarmStart(self.mu, self.lam, self.pi, self.shift + steps, self.moves)

    def remaining_moves(self, car_id: str) -> list[tuple[int, int]] | None:
        """The car's moves [(kind, arg)] from the current step on, or None if it had no plan."""
        m = self.moves.get(car_id)
        return None if m is None else [(kind, arg) for k, kind, arg in m if k >= self.shift]


def _shift(arr: np.ndarray, shift: int, H: int, fill: float) -> np.ndarray:
    out = np.full(H, fill)
    src = arr[shift:]
    n = min(H, src.size)
    out[:n] = src[:n]
    if n < H and src.size:
        out[n:] = src[-1] if n else fill
    return out


def _apply_warm(eng: Engine, ws: WarmStart) -> None:
    net = eng.disc.network
    H = eng.H
    for e, edge in enumerate(net.edges):
        arr = ws.mu.get((edge.tail, edge.head))
        if arr is not None:
            eng.mu[e] = _shift(arr, ws.shift, H, eng.w_cong)
    for r, n in enumerate(eng.st_all):
        arr = ws.lam.get(net.nodes[n].id)
        if arr is not None:
            eng.lam[r] = _shift(arr, ws.shift, H, 0.0)
    for b, blk in enumerate(eng.blocks):
        for g, (dest, arr_level) in enumerate(blk.keys):
            p = ws.pi.get((blk.vehicle, net.nodes[dest].id, arr_level))
            if p is not None:
                eng.pi[b][g] = p


def _export_warm(eng: Engine, sim: SimResult) -> WarmStart:
    net = eng.disc.network
    mu = {(e.tail, e.head): eng.mu[i].copy() for i, e in enumerate(net.edges)}
    lam = {net.nodes[n].id: eng.lam[r].copy() for r, n in enumerate(eng.st_all)}
    pi = {}
    for b, blk in enumerate(eng.blocks):
        for g, (dest, arr_level) in enumerate(blk.keys):
            pi[(blk.vehicle, net.nodes[dest].id, arr_level)] = float(eng.pi[b][g])
    by_car = moves_by_car(eng.n_cars, plan_rows(sim))
    moves = {s.car.id: by_car[c] for c, s in enumerate(eng.setups)}
    return WarmStart(mu, lam, pi, 0, moves)


@dataclass
class _Best:
    sim: SimResult | None = None
    upper: float = np.inf
    lower: float = -np.inf
    iterations: int = 0
    prices: tuple[np.ndarray, np.ndarray, list[np.ndarray]] | None = None  # (mu, lam, pi) of `lower`
    #: [the search's best cost, the best bound, the best plan's cost]: what the search's stop rule
    #: (`_enough`) reads; in shared memory while the search runs in a child process
    shared: Any = field(default_factory=lambda: [np.inf, -np.inf, np.inf])

    def target(self) -> float:
        """The cheapest plan cost known here or in the searching child (the Polyak target and the gap)."""
        return min(self.upper, self.shared[0])

    def set_lower(self, lower: float, prices: tuple[np.ndarray, np.ndarray, list[np.ndarray]]) -> None:
        self.lower, self.prices = lower, prices
        self.shared[1] = lower


def init_prices_from(eng: Engine, sim: SimResult) -> None:
    """Prices that make the plan `sim` look locally consistent: congestion at the marginal cost of the
    observed flows, stations at +-C by the side of rho*S they are on (and above it when full), plus,
    where a full station has cars waiting, what a plug-step there spares its queue (`queue_prices`)."""
    if eng.w_cong > 0:
        eng.mu = eng.w_cong * np.maximum(2.0 * sim.v, 1.0)
    if eng.st_all.size:
        target = eng.rho * eng.S_all[:, None]
        eng.lam = np.where(target < sim.U, eng.C, np.where(target > sim.U, -eng.C, 0.0)) + queue_prices(eng, sim)


def queue_prices(eng: Engine, sim: SimResult) -> np.ndarray:
    """Per (station, step), shaped as `eng.lam`: what a plug-step more would spare the queue behind it
    in the plan `sim`. Through a busy period of a station (full, and cars waiting there), one car more
    charging at step t lets every car still queueing there after t (its last wait at that station in
    t..the period's end) start a step sooner: each saves its last waiting step, w(2W - 1), priced at
    min(W, QUEUE_WAITS) waited steps (a coordinated plan's waits, not the uncoordinated queue's), and
    on a station of S plugs one car in S of them is in that plug's chain. 0 outside busy periods.
    The stronger price iterations' station prices, the block of prices that converges slowest, start
    nearer where they end (docs/scalable.md, "Chained queue prices")."""
    n_rows = eng.st_all.size
    out = np.zeros((n_rows, eng.H))
    if eng.w_wait <= 0 or not n_rows or not sim.decisions:
        return out
    rows = plan_rows(sim)
    car, k, kind, node = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 4]
    row = eng.st_row[node]
    at = (kind == K_WAIT) & (row >= 0)
    car, k, row = car[at], k[at], row[at]
    count = np.zeros_like(out)
    np.add.at(count, (row, k), 1.0)
    busy = (eng.S_all[:, None] <= sim.U) & (count > 0)
    # each car's last wait at each station, where that step is busy: it queued there until then
    order = np.lexsort((k, row, car))
    car, row, k = car[order], row[order], k[order]
    is_last = np.ones(car.size, dtype=bool)
    is_last[:-1] = (car[1:] != car[:-1]) | (row[1:] != row[:-1])
    last_car, last_row, last_k = car[is_last], row[is_last], k[is_last]
    queued = busy[last_row, last_k]
    waited = np.minimum(eng.w0 + sim.W, QUEUE_WAITS)[last_car[queued]]
    spared = np.zeros_like(out)
    np.add.at(spared, (last_row[queued], last_k[queued]), eng.w_wait * (2.0 * waited - 1.0))
    # summed from each busy step to its period's end: the sums from t on, less those after the end
    after = np.cumsum(spared[:, ::-1], axis=1)[:, ::-1]
    after = np.concatenate([after, np.zeros((n_rows, 1))], axis=1)
    steps = np.arange(eng.H)
    idle_after = np.where(~busy, steps[None, :], eng.H)  # the first step from t on that is not busy
    end = np.minimum.accumulate(idle_after[:, ::-1], axis=1)[:, ::-1]
    chained = after[:, :-1] - np.take_along_axis(after, end, axis=1)
    out[busy] = (chained / eng.S_all[:, None])[busy]
    return out


def _step(eng: Engine, br: SimResult, vs: np.ndarray, us: np.ndarray, wst: np.ndarray, gap_abs: float,
          theta: float) -> None:
    """One Polyak subgradient step on (mu, lam, pi)."""
    g_mu = (br.v - vs) if eng.w_cong > 0 else np.zeros_like(eng.mu)
    g_lam = (br.U - us).astype(float)
    g_pi = []
    for b in range(len(eng.blocks)):
        cs = eng._cars_of_block[b]
        diff = (br.W[cs] - wst[cs]).astype(float) if eng.w_wait > 0 else np.zeros(cs.size)
        g_pi.append(np.bincount(eng.group_of[cs], weights=diff, minlength=eng.blocks[b].G))
    norm2 = float((g_mu**2).sum() + (g_lam**2).sum() + sum(float((x**2).sum()) for x in g_pi))
    if norm2 <= 0:
        return
    t = theta * max(gap_abs, 1e-9) / norm2
    if eng.w_cong > 0:
        eng.mu = eng.mu + t * g_mu
    eng.lam = eng.lam + t * g_lam
    if eng.w_wait > 0:
        for b in range(len(eng.blocks)):
            eng.pi[b] = eng.pi[b] + t * g_pi[b]


def _offer(best: _Best, sim: SimResult) -> None:
    """Keep `sim` if it is the cheapest plan so far."""
    if sim.cost < best.upper:
        best.upper, best.sim = sim.cost, sim
        best.shared[2] = sim.cost


def _gap(best: _Best) -> float:
    upper = best.target()
    return max(0.0, upper - best.lower) / max(1.0, abs(upper))


@dataclass
class _Dual:
    """The price iterations' state across the calls of `_dual_loop`: step size and stall count, the
    running time per iteration, and the step the last evaluation prepared but did not take (the
    value tensors of those prices stay in the engine until then: the search uses sub-engines)."""

    init_prices: bool = False  # cold start: the next step sets prices from the incumbent
    #: stronger iterations ran (`_bound_refinement`): no cheaper ones follow them, as their bound was far
    #: below (34.9k against 38.3k at 1000 Irish cars) and their passes, bound by memory bandwidth as the
    #: search is, would only slow the search on the other core
    superseded: bool = False
    theta: float = 1.0
    stall: int = 0
    per_iter: float = 0.0
    per_backward: float = 0.0  # of the backward pass alone
    #: the price iterations' own best value and its prices (the certified bound may be higher: the
    #: waited-steps DP's); their step size and stall count follow this one
    lower: float = -np.inf
    prices: tuple[np.ndarray, np.ndarray, list[np.ndarray]] | None = None
    pending: tuple[float, bool, np.ndarray, np.ndarray, np.ndarray] | None = None  # lower, improved, v*, U*, W*


def _take_step(eng: Engine, best: _Best, dual: _Dual) -> None:
    assert dual.pending is not None and best.sim is not None
    lower, improved, vs, us, wst = dual.pending
    dual.pending = None
    if dual.init_prices:
        init_prices_from(eng, best.sim)
        dual.init_prices = False
        return
    dual.stall = 0 if improved else dual.stall + 1
    if dual.stall >= 3:
        dual.theta, dual.stall = 0.5 * dual.theta, 0
    _step(eng, eng.simulate(capacity=False), vs, us, wst, best.target() - lower, dual.theta)


def _dual_loop(eng: Engine, best: _Best, dual: _Dual, deadline: float, target_gap: float,
               max_iterations: int) -> None:
    """Price iterations, each a step from the last prices, a backward pass, the dual value (a bound)
    and now and then two capacity-aware primal simulations; until `target_gap`, until the next one
    would pass `deadline`, or `max_iterations` in all; none once stronger ones ran (`_Dual.superseded`)."""
    while not dual.superseded and best.iterations < max_iterations and _gap(best) > target_gap:
        t = time.perf_counter()
        if t + dual.per_iter > deadline:
            return
        if dual.pending is not None:
            _take_step(eng, best, dual)
        tb = time.perf_counter()
        eng.backward()
        tb = time.perf_counter() - tb
        dual.per_backward = tb if dual.per_backward == 0.0 else 0.5 * (dual.per_backward + tb)
        sub, vs, us, wst = eng.sub_values()
        lower = eng.lower_bound(eng.car_values(), sub)
        improved = not np.isfinite(dual.lower) or lower > dual.lower + 1e-9 * max(1.0, abs(dual.lower))
        if improved:
            dual.lower, dual.prices = lower, (eng.mu.copy(), eng.lam.copy(), [p.copy() for p in eng.pi])
            if lower > best.lower:
                best.set_lower(lower, dual.prices)
        if best.iterations % PRIMAL_EVERY == 0:
            for true_wait in (False, True):  # two cheap primal variants per price vector, keep the best
                _offer(best, eng.simulate(capacity=True, record=True, true_wait=true_wait))
        best.iterations += 1
        dual.pending = (lower, improved, vs, us, wst)
        now = time.perf_counter()
        dual.per_iter = now - t if dual.per_iter == 0.0 else 0.5 * (dual.per_iter + now - t)


def _scratch_fresh(eng: Engine) -> int:
    """Tensors `colgen.waited_lower` would allocate now: none where the kept slice memory holds one."""
    return 0 if spare_fits(eng, 0) else 1


def _waited_cost(eng: Engine, dual: _Dual, fresh_tensors: int, cap: int = WAITED_BOUND_CAP) -> float:
    """Expected seconds of the waited-steps DP: its backward passes (`Engine.waited_passes`: the slices
    above the waits cars start with skip their first steps) and the allocation of `fresh_tensors` value
    tensors (at the rate measured when the engine's own were made: the first touch of fresh memory can
    cost more than a pass over it), with a margin (a waited pass also reads the next slice)."""
    fresh = eng.fresh_s_per_byte * eng.tensor_bytes
    return 1.2 * (eng.waited_passes(cap) * dual.per_backward + fresh_tensors * fresh)


def _strong_cap(eng: Engine, dual: _Dual, window: float, plan: SimResult | None, dp_time: float = 1.0) -> int:
    """Waited steps the stronger price iterations track: the most, up to STRONG_MAX_CAP and to 4 more
    than any car waits in `plan` (the incumbent), with which STRONG_ITERATIONS of them and the first
    touch of their cap + 1 value tensors fit in `window` (their DP at `dp_time` of its one-thread
    time), but not below STRONG_MIN_CAP for time; fewer (below 2: none) only where the tensors would
    pass WAITED_MAX_BYTES."""
    cap = _cap_top(eng, plan)
    while cap > STRONG_MIN_CAP and (STRONG_ITERATIONS * dp_time * _strong_cost(eng, dual, cap, fresh=False)
                                    + _strong_cost(eng, dual, cap) > window):
        cap -= 1
    return cap


def _cap_wanted(eng: Engine, plan: SimResult | None) -> int:
    """The most waited steps worth tracking: 4 above the longest wait in `plan` (the incumbent; without
    one STRONG_MAX_CAP), within STRONG_MIN_CAP to STRONG_MAX_CAP."""
    longest = STRONG_MAX_CAP if plan is None else int((eng.w0 + plan.W).max(initial=0)) + 4
    return min(STRONG_MAX_CAP, max(STRONG_MIN_CAP, longest))


def _cap_top(eng: Engine, plan: SimResult | None) -> int:
    """`_cap_wanted`, but no more than WAITED_MAX_BYTES holds (cap + 1 value tensors)."""
    return min(_cap_wanted(eng, plan), int(WAITED_MAX_BYTES // max(1, eng.tensor_bytes)) - 1)


def _final_cap(eng: Engine, cap: int, plan: SimResult | None) -> int:
    """Waited steps of the bound taken after the stronger iterations at `cap`: FINAL_EXTRA_CAP more,
    but no more than `_cap_top`."""
    return max(cap, min(cap + FINAL_EXTRA_CAP, _cap_top(eng, plan)))


def _strong_cost(eng: Engine, dual: _Dual, cap: int, *, fresh: bool = True) -> float:
    """Expected seconds of one stronger price iteration: the waited-steps DP (with, when `fresh`, the
    allocation of its cap + 1 tensors unless the last solve's spare memory holds them all) and the
    walks of every car (compiled, as a price iteration's)."""
    allocated = cap + 1 if fresh and not spare_fits(eng, cap) else 0
    return _waited_cost(eng, dual, allocated, cap) + max(0.0, dual.per_iter - dual.per_backward)


def _warm_waited_bound(eng: Engine, best: _Best, dual: _Dual, deadline: float, target_gap: float,
                       notes: list[str]) -> None:
    """On a warm start the previous tick's prices are good from the start: the bound with waiting
    priced per path is taken at them at once (`_warm_cap`: where it fits a share of the time left), so
    a warm solve can stop as soon as its plan is within the target."""
    if _gap(best) <= target_gap:
        return
    fresh = _scratch_fresh(eng)
    cap = _warm_cap(eng, dual, fresh, best.sim, deadline - time.perf_counter())
    if cap is None:
        return
    lower = waited_lower(eng, cap, deadline)
    eng.backward()  # the engine's own tensors again (the pending step's walk reads them)
    if lower is None:
        notes.append("warm start: waiting priced per path at the previous prices abandoned (it would end past "
                     "the deadline)")
        return
    notes.append(f"warm start: waiting priced per path at the previous prices (exact to {cap} waited steps): "
                 f"bound {lower:.2f} (price iterations {dual.lower:.2f})")
    if lower > best.lower:
        best.set_lower(lower, (eng.mu.copy(), eng.lam.copy(), [p.copy() for p in eng.pi]))


def _warm_cap(eng: Engine, dual: _Dual, fresh_tensors: int, plan: SimResult | None, left: float) -> int | None:
    """Waited steps of the warm start's bound with `left` seconds to go: `_cap_wanted` (its memory is
    two tensors at any cap, `colgen.waited_lower`, so WAITED_MAX_BYTES does not bind), fewer where its
    DP would take more than WARM_CAP_SHARE of them; WAITED_BOUND_CAP where none above it fits, if its
    DP takes at most WARM_BOUND_SHARE (else None)."""
    cap = max(WAITED_BOUND_CAP, _cap_wanted(eng, plan))
    while cap > WAITED_BOUND_CAP and _waited_cost(eng, dual, fresh_tensors, cap) > WARM_CAP_SHARE * left:
        cap -= 1
    return cap if _waited_cost(eng, dual, fresh_tensors, cap) <= WARM_BOUND_SHARE * left else None


def _bound_refinement(eng: Engine, best: _Best, dual: _Dual, selfish: SimResult, dual_end: float,
                      share: float, target_gap: float, max_iterations: int, notes: list[str],
                      post: Callable[[np.ndarray], object] | None = None,
                      on_slices: Callable[[list[np.ndarray]], object] | None = None,
                      on_mode: Callable[[str, float], object] | None = None, cold: bool = False,
                      cut_plans: CutPlans | None = None, threads: Callable[[], int] | None = None,
                      dp_time: float = 1.0) -> None:
    """The price iterations until `dual_end` (`share` seconds of the budget are theirs), the last
    STRONG_SHARE of them (on a `cold` start all of them, as the cheaper ones' prices are not where
    the stronger ones start) given to price iterations on the relaxation with waiting priced per path
    where STRONG_MIN_ITERATIONS of those fit (up to MIP_MAX_CARS cars the last INTEGER_SHARE of that
    window chooses one of the plans they generated per car, a MIP), else to one waited-steps DP at the
    best prices where that fits (only its own time is taken from the price iterations), else to
    nothing. `post` is shown the plans of every stronger price iteration (the search's MIPs choose
    among them), `on_slices` their value tensors (`strong_prices`). `selfish`: the selfish plan priced
    on `eng`. On a `cold` start the stronger iterations start from its start prices, its queue prices
    included (on a warm one from the best bound's, the previous tick's). The cap and whether the
    stronger iterations fit are judged on STRONG_SHARE of `share` on either start. Where stronger
    iterations ran, no cheaper ones follow (`_Dual.superseded`). `threads()`: their waited-steps DP's
    threads (`strong_prices`); `dp_time`: its expected time over that window as a share of its time
    on one thread (the cap's estimate)."""
    window = STRONG_SHARE * share
    scratch_fresh = _scratch_fresh(eng)  # no first touch where the spare holds the second tensor
    waited_cost = _waited_cost(eng, dual, scratch_fresh)
    cap = _strong_cap(eng, dual, window, best.sim, dp_time)
    strong_cost, each = _strong_cost(eng, dual, cap), _strong_cost(eng, dual, cap, fresh=False)
    fits = STRONG_MIN_ITERATIONS * each + strong_cost <= window
    mode = "strong" if cap >= 2 and fits else "waited" if waited_cost <= window else ""
    if mode == "waited" and scratch_fresh:
        # its second tensor touched now, in the price iterations' time, not at the end where a first
        # touch slower than measured would make it end past the deadline
        touch_slices(eng, 0)
        waited_cost = _waited_cost(eng, dual, 0)
    if on_mode is not None:
        on_mode(mode, each)
    reserve = window if mode == "strong" else waited_cost if mode == "waited" else 0.0
    first_lower = dual.lower
    if not (cold and mode == "strong"):
        # a cold start's stronger iterations start from the selfish plan's prices, not from theirs
        # (below): there the cheaper iterations would only take time from them
        _dual_loop(eng, best, dual, dual_end - reserve, target_gap, max_iterations)
    if mode == "waited" and dual.lower <= first_lower:
        # still at the starting prices, where no car waits and pricing waiting per path gains nothing
        _dual_loop(eng, best, dual, dual_end, target_gap, max_iterations)
        return
    if mode != "strong" and _gap(best) > target_gap:  # say why the stronger bound was not sought
        notes.append("no price iterations with waiting priced per path: " + (
            f"3 value tensors would take {3 * eng.tensor_bytes / 1e9:.1f} GB"
            if cap < 2 else
            f"{STRONG_MIN_ITERATIONS} of them (about {each:.2f} s each at "
            f"{cap} waited steps, {strong_cost:.2f} s the first) would not fit the {window:.2f} s window"))
    if not mode or _gap(best) <= target_gap or best.sim is None or dual.prices is None:
        return
    center = (dual.prices[0].copy(), dual.prices[1].copy())
    if mode == "strong":
        if cold:
            # not the price iterations' best: theirs price waiting by one price per group, and their
            # station prices stay near +-C, far from what queues call for (5 s at 1000 Irish cars,
            # seeds 1-3: bounds +190 / +213 / +252 on average); the selfish plan's queues are where
            # the demand for plugs shows uncoordinated. The engine's prices go back to the dual's below
            init_prices_from(eng, selfish)
            center = (eng.mu.copy(), eng.lam.copy())
        else:
            # from the prices of the best bound so far: the previous tick's, where its waited-steps
            # bound may be above anything the price iterations here have reached since
            assert best.prices is not None
            center = (best.prices[0].copy(), best.prices[1].copy())
        master = master_of(eng, [plan_rows(best.sim), plan_rows(selfish)]) if eng.n_cars <= MIP_MAX_CARS else None
        integer_s = INTEGER_SHARE * (dual_end - time.perf_counter()) if master is not None else 0.0

        def collect(rows: np.ndarray) -> None:
            if master is not None:
                master.add(columns_of(eng, rows, np.arange(eng.n_cars)))
            if post is not None:
                post(rows)

        def on_bound(lower: float, prices: tuple[np.ndarray, np.ndarray]) -> bool:
            """Publish a better bound at once (the search child's stop rule reads it); stop at the target."""
            if lower > best.lower:
                best.set_lower(lower, (prices[0].copy(), prices[1].copy(), [p.copy() for p in eng.pi]))
            return _gap(best) <= target_gap

        final_cap = _final_cap(eng, cap, best.sim)
        final_cost = _waited_cost(eng, dual, 0, final_cap) if final_cap > cap else 0.0  # in the slices' memory
        st = strong_prices(eng, center, dual_end - integer_s - final_cost, best.target, cap=cap,
                           first_estimate=strong_cost, max_iterations=max(0, max_iterations - best.iterations),
                           on_plans=collect, on_bound=on_bound, on_slices=on_slices, method=STRONG_METHOD,
                           cut_plans=cut_plans, threads=threads)
        best.iterations += st.iterations  # `max_iterations` counts the price iterations of both kinds
        dual.superseded = st.iterations > 0
        # (each better bound is already the best one where it beat it: `on_bound`)
        notes.append(f"price iterations with waiting priced per path (exact to {cap} waited steps): "
                     f"{st.iterations}, bound {st.lower:.2f} (price iterations {dual.lower:.2f})")
        if master is not None and st.iterations and _gap(best) > target_gap:
            chosen_rows = master.best_integer(dual_end - time.perf_counter())
            if chosen_rows is not None:
                chosen = evaluate(eng, chosen_rows, np.arange(eng.n_cars))
                if (chosen.U - eng.S_all[:, None]).max(initial=0) <= 0:  # within capacity by construction
                    notes.append(f"best choice of their {len(master.columns)} plans: {chosen.cost:.2f} "
                                 f"(plan so far {best.target():.2f})")
                    _offer(best, chosen)
        if final_cap > cap and st.prices is not None and _gap(best) > target_gap:
            eng.mu, eng.lam = st.prices[0].copy(), st.prices[1].copy()
            # overwrites the engine's tensors: the next price iteration recomputes them (no pending step)
            final = waited_lower(eng, final_cap, dual_end)
            notes.append(f"their best prices with waiting exact to {final_cap} waited steps: " + (
                "abandoned (it would end past the deadline)" if final is None else f"bound {final:.2f}"))
            if final is not None and final > best.lower:
                best.set_lower(final, (st.prices[0].copy(), st.prices[1].copy(), [p.copy() for p in eng.pi]))
    else:
        eng.mu, eng.lam = center
        # overwrites the engine's tensors: the next price iteration recomputes them (no pending step)
        waited = waited_lower(eng, WAITED_BOUND_CAP, dual_end)
        notes.append("waiting priced per path at the best prices: " + (
            "abandoned (it would end past the deadline)" if waited is None
            else f"bound {waited:.2f} (price iterations {dual.lower:.2f})"))
        if waited is not None and waited > best.lower:
            best.set_lower(waited, (center[0].copy(), center[1].copy(), [p.copy() for p in eng.pi]))
    # the price iterations go on from their best prices (the engine's value tensors are the DP's)
    eng.mu, eng.lam = dual.prices[0].copy(), dual.prices[1].copy()
    # the pending step is dropped (its walk would read the value tensors the DP overwrote), but not a
    # cold start's first one, which only sets the incumbent's start prices: where the cheaper
    # iterations run again, their next pass is then not at the first bound's prices once more
    if not dual.init_prices:
        dual.pending = None


def _enough(target_gap: float, shared: Any, latest: LatestValue | None = None,
            every: float = 0.0) -> Callable[[SimResult], bool]:
    """The search's stop rule (`_Best.shared`): it publishes each better cost in `shared[0]` (and,
    with `latest`, the plan's decision rows, at most once per `every` seconds) and stops once that or
    the best plan (`shared[2]`) is within `target_gap` of the best bound (`shared[1]`)."""
    posted = [np.inf, -np.inf]  # cost and time of the last post

    def enough(plan: SimResult) -> bool:
        cost = plan.cost
        shared[0] = min(shared[0], cost)
        now = time.perf_counter()
        if latest is not None and cost < posted[0] and now - posted[1] >= every:
            latest.post(plan_rows(plan))
            posted[0], posted[1] = cost, now
        return target_gap >= 1 or min(cost, shared[2]) <= shared[1] / (1.0 - target_gap)
    return enough


def _rows_bytes(eng: Engine) -> int:
    """Room for one plan's decision rows, pickled: a car decides at most once per step, plus its end."""
    return eng.n_cars * (eng.H + 2) * 6 * 8 + 4096


@dataclass
class SearchOutcome:
    """What the local search (`local_search`) returns: the plan's decision rows, group re-plans, MIP
    choices and ruin-and-recreate moves accepted, plans in its pool, and what relinking did (None:
    no second plan came in time)."""

    rows: np.ndarray
    replans: int
    mip_choices: int
    lns_moves: int
    pooled: int
    relinked: Relinked | None = None


def local_search(eng: Engine, start: SimResult, until: float, enough: Callable[[SimResult], bool], *,
            last: bool, plans: Callable[[], list[np.ndarray]] | None = None,
            ready: Callable[[], bool] | None = None, second: Callable[[], list[np.ndarray]] | None = None,
            second_ready: Callable[[], bool] | None = None) -> SearchOutcome:
    """The local search from `start` until `until`: SEARCH_SWEEPS sweeps of destination batches, and
    where `last`, sweeps of station batches and of destination batches while they gain, with rounds
    of MIPs over the plans the stronger price iterations generated (`poolmip`; `plans()` returns those
    that came since it was last called, `ready()` says whether some have) while those save more per
    second than the sweeps, then ruin and recreate with the time left, which gives way to a round of
    MIPs whenever plans come. Each second start (a plan within capacity from `second()`, whenever
    `second_ready()`; of several that came together the latest) is searched for RELINK_SEARCH of the
    time then left, and the plan is then the best choice between the two searched plans car by car
    (`relink`); a `second()` that returns nothing ends the second starts."""
    engines: dict[tuple[int, ...], Engine] = {}  # the groups' own engines, kept across the calls
    pool = PlanPool(eng)
    mips = MipSearch(eng, pool)
    n_mip = 0
    relinked: Relinked | None = None

    backlog: deque[np.ndarray] = deque()  # plans taken from `plans`, not yet in the pool
    per_plan = 0.0  # seconds the last plan took to add (12 ms at 1000 Irish cars, 25 ms at 2000)

    def fed() -> int:
        """Plans from `plans` added to the pool while time is left (the rest wait for the next
        call: a child adding a dozen plans at 2000 cars as its time ran out missed its deadline);
        returns how many of their per-car plans were new."""
        nonlocal per_plan
        if plans is not None:
            backlog.extend(plans())
        new = 0
        while backlog and time.perf_counter() + per_plan < until:
            started = time.perf_counter()
            new += pool.add(backlog.popleft().astype(np.int64))
            per_plan = time.perf_counter() - started
        return new

    def mip_round(plan: SimResult, window: float) -> tuple[SimResult, float]:
        """A round of MIPs for at most `window` seconds (at least one MIP's time limit): the plan and
        the cost it saved per second."""
        nonlocal n_mip
        started = time.perf_counter()
        found, chosen = mips.round(plan, min(until, started + max(window, mips.mip_seconds)), enough)
        n_mip += chosen
        return found, (plan.cost - found.cost) / max(time.perf_counter() - started, 1e-9)

    second_open = second is not None  # False once a take found nothing (a readiness that lied)

    def second_due() -> bool:
        return second_open and second_ready is not None and second_ready()

    def relink(plan: SimResult) -> SimResult:
        """The search from the second plan, then the best choice between its plan and `plan`."""
        nonlocal relinked, second_open
        assert second is not None
        came = second()[-1:]  # the latest, where several came
        second_open = bool(came)
        left = until - time.perf_counter()
        if not came or left < RELINK_MIN_SECONDS or enough(plan):
            return plan
        other = evaluate(eng, came[0].astype(np.int64), np.arange(eng.n_cars))
        # the plan searched so far is judged again as the bound rises meanwhile (only the second search's
        # plans were, and then the choice's MIP ran whatever their gap: warm solves at 1000 Irish cars
        # whose plans had met their target went on to 3.7-4.4 s of their 5)
        branch = local_search(eng, other, time.perf_counter() + RELINK_SEARCH * left,
                              lambda found: enough(found) or enough(plan), last=True)
        searched = evaluate(eng, branch.rows, np.arange(eng.n_cars))
        if enough(plan) or enough(searched):  # the target met: the cheaper, with no choice between them
            return min(plan, searched, key=lambda found: found.cost)
        cheaper, dearer = sorted((plan.cost, searched.cost))
        if dearer > (1.0 + RELINK_APART) * cheaper:  # too far apart to combine: the cheaper, searched on
            relinked = Relinked(plan.cost, searched.cost, None, apart=True)
            return min(plan, searched, key=lambda found: found.cost)
        # HiGHS may overrun its time limit by a little, and the choice is priced after it
        found, relinked = choose_between(eng, plan, plan_rows(plan), branch.rows,
                                         until - max(0.1, RELINK_MARGIN * left))
        return found

    replans = StepClock()  # the last group re-plan's time, across the calls
    searched, n_acc = improve(eng, start, until, batch=SEARCH_BATCH, enough=enough, max_sweeps=SEARCH_SWEEPS,
                              engines=engines, clock=replans)
    mip_rate = 0.0  # cost saved per second by the last MIP round
    tried_at = 0  # the pool's size at the last round (0: untried; a pool half as large again is tried anew)
    first_rate = None  # cost the first station and destination sweeps saved per second
    while last and not enough(searched) and time.perf_counter() < until:
        if second_due():
            searched = relink(searched)
            continue
        fed()
        started, entered = time.perf_counter(), searched.cost
        for by_station in (True, False):  # a second plan that comes ends the sweep
            searched, more = improve(eng, searched, until, batch=SEARCH_BATCH,
                                     enough=lambda plan: enough(plan) or second_due(), max_sweeps=1,
                                     by_station=by_station, engines=engines, clock=replans)
            n_acc += more
        sweeps_s = time.perf_counter() - started
        sweeps_rate = (entered - searched.cost) / max(sweeps_s, 1e-9)
        first_rate = sweeps_rate if first_rate is None else first_rate
        trial = _mip_trial_due(pool.size, tried_at, sweeps_rate, first_rate)
        if pool.size and (trial or mip_rate >= sweeps_rate) and not enough(searched):
            # for as long as the sweeps took (a trial: MIP_TRIAL of that)
            tried_at = pool.size if trial else tried_at
            searched, mip_rate = mip_round(searched, sweeps_s * (MIP_TRIAL if trial else 1.0))
        if sweeps_rate <= 0.0:
            break  # the sweeps converged: ruin and recreate and rounds of MIPs from here (below)
    n_lns = 0
    if not last:
        return SearchOutcome(plan_rows(searched), n_acc, n_mip, n_lns, pool.size, relinked)
    pending = ready if ready is not None else (lambda: False)
    moves = 0
    # the last move's time, across the calls; until one is timed, a group re-plan's (the first call's
    # first move had started whatever the time left: 0.02 s before the deadline at Chicago-Sketch)
    moves_clock = StepClock(replans.last)
    mip_at = tried_at  # the pool's size at the last round of MIPs
    stretch = LNS_STRETCH
    while not enough(searched) and time.perf_counter() < until:
        # ruin and recreate for at least `stretch`, then until plans come (or the second plan); a round
        # of MIPs over them where the last one saved as much per second or the pool has grown since
        started, before = time.perf_counter(), searched.cost
        yield_at = started + stretch
        searched, gained = ruin_recreate(eng, searched, until, seed=eng.n_cars + moves,
                                         enough=lambda plan, until_yield=yield_at: (
                                             enough(plan) or second_due()
                                             or (time.perf_counter() >= until_yield and pending())),
                                         clock=moves_clock)
        n_lns += gained
        moves += 1
        lns_rate = (before - searched.cost) / max(time.perf_counter() - started, 1e-9)  # saved per second
        if second_due():
            searched = relink(searched)
            continue
        if not (pending() or backlog):
            break  # the deadline, the target, or no car left to move
        fed()
        if pool.size and (mip_rate >= lns_rate or pool.size >= MIP_RETRY_GROWTH * mip_at):
            mip_started, mip_at = time.perf_counter(), pool.size
            searched, mip_rate = mip_round(searched, until - mip_started)
            stretch = max(LNS_STRETCH, time.perf_counter() - mip_started)
    return SearchOutcome(plan_rows(searched), n_acc, n_mip, n_lns, pool.size, relinked)


def _cores() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _mip_trial_due(pool_size: int, tried_at: int, sweeps_rate: float, first_rate: float) -> bool:
    """Whether the local search tries a round of MIPs over the generated plans now: a pool of plans
    MIP_RETRY_GROWTH times as large as at the last round (any pool before the first), once the sweeps
    save at most MIP_TRIAL_SLOWDOWN of what the first sweeps saved per second (`sweeps_rate` against
    `first_rate`)."""
    return pool_size > 0 and pool_size >= MIP_RETRY_GROWTH * tried_at and sweeps_rate <= MIP_TRIAL_SLOWDOWN * first_rate


def solve_scalable_state(problem: Problem, *, time_limit: float = 60.0, warm_start: WarmStart | None = None,
                         target_gap: float = 0.02, max_iterations: int = 500, search_share: float = SEARCH_SHARE,
                         parallel: bool | None = None) -> tuple[Schedule, WarmStart]:
    """`solve_scalable`, also returning its prices and plans for a warm start of the next tick.
    `parallel` (default: where fork is available) runs the local search in a forked child while this
    process runs the price iterations, each for the whole budget; `search_share` splits the budget
    between them otherwise. BLAS runs on one thread meanwhile: the two processes have a core each,
    and OpenBLAS's second thread, spinning against the other process, made the bundle step's small
    QP 46 ms instead of 5.6 ms (Sioux Falls, 2000 cars). The limit is process-wide (OpenBLAS has
    one setting): other threads' BLAS calls run on one thread too while a solve runs, and of two
    overlapping solves in threads the first to end restores it under the second. The cyclic garbage
    collector is paused meanwhile (`collector_paused`, in the search child too): its full collections
    scanned the whole heap for 0.15-0.19 s, at 1000 Irish cars early in the solve, at 1000
    Chicago-Sketch cars in its finish, and found little to free."""
    with threadpool_limits(limits=1, user_api="blas"), collector_paused():
        return _solve_scalable_state(problem, time_limit, warm_start, target_gap, max_iterations, search_share,
                                     parallel)


def _finish_probe(eng: Engine, selfish: SimResult, disc: Discretisation) -> float:
    """Seconds the finish's per-car work takes on this machine now: the start plan's paths, and the
    schedule of FINISH_PROBE_CARS of them, scaled to every car (the warm-start export is smaller)."""
    t = time.perf_counter()
    paths = car_paths(eng, selfish)
    t_paths = time.perf_counter() - t
    sample = paths[:FINISH_PROBE_CARS]
    t = time.perf_counter()
    assemble_schedule(disc, sample, [], solver="scalable", status=Status(TerminationCondition.FEASIBLE, "probe"),
                      objective=None, bound=None, wall_seconds=0.0)
    return t_paths + (time.perf_counter() - t) * len(paths) / max(1, len(sample))


def _finish_reserve(probe_seconds: float, time_limit: float) -> float:
    """Seconds kept after the search's deadline: FINISH_S_FIXED + FINISH_PROBE_RATIO times the finish's
    work timed now (`_finish_probe`), up to FINISH_PROBE_SHARE of `time_limit`."""
    return min(FINISH_S_FIXED + FINISH_PROBE_RATIO * probe_seconds, FINISH_PROBE_SHARE * time_limit)


@dataclass
class _PlayedOut:
    """The bundle's heaviest plans played out with first-come-first-served queues (`heaviest_moves`,
    `selfish.play_fcfs`), offered as the plan after a stronger iteration, at most once per
    PLAYED_OUT_SPACING times its own time (0.02-0.1 s at 1000-2000 cars): once the prices converge
    that plan is near the relaxation's primal (at 2000 Sioux Falls cars within the 2 % target where the
    search's was not). `plans` are the bundle's cut plans the stronger iterations keep
    (`strong_prices(cut_plans=)`)."""

    plans: CutPlans = field(default_factory=CutPlans)
    due: float = 0.0  # perf_counter seconds before which none is played
    played: int = 0
    taken: int = 0  # how many were cheaper than any plan so far, the search child's included
    cheapest: float = np.inf

    def offer(self, eng: Engine, best: _Best) -> None:
        """The played-out plan offered as the plan (`_offer`), where it is due."""
        started = time.perf_counter()
        if PLAYED_OUT_SPACING <= 0 or started < self.due:
            return
        found = played_out_plan(eng, self.plans)
        if found is None:
            return
        _, plan = found
        self.played += 1
        if within_capacity(eng, plan):  # by construction it is; never offered if not
            self.cheapest = min(self.cheapest, plan.cost)
            self.taken += plan.cost < best.target()  # the search child's plan counted too
            _offer(best, plan)
        self.due = time.perf_counter() + PLAYED_OUT_SPACING * (time.perf_counter() - started)

    def note(self, notes: list[str]) -> None:
        """One line added to the schedule's `notes`, if any was played."""
        if self.played:
            notes.append(f"the bundle's plans played out with queues {self.played} times, the cheapest "
                         f"{self.cheapest:.2f}, {self.taken} times cheaper than any plan so far")


def played_out_plan(eng: Engine, cut_plans: CutPlans) -> tuple[np.ndarray, SimResult] | None:
    """(decision rows, their cost and counts) of each car's heaviest plan played out with
    first-come-first-served queues (`heaviest_moves`, `selfish.play_fcfs`); None where no cut weights
    are held."""
    moves = heaviest_moves(eng.n_cars, cut_plans)
    if moves is None:
        return None
    rows = plan_rows(play_fcfs(eng, moves))
    return rows, evaluate(eng, rows, np.arange(eng.n_cars))


def bundle_primal_plan(eng: Engine, stacks: list[np.ndarray], prices: tuple[np.ndarray, np.ndarray],
                       cut_plans: CutPlans) -> tuple[np.ndarray, SimResult, str]:
    """(decision rows, their cost and counts, what they are) of the cheaper of two plans within
    capacity from the bundle's primal (`lagrange.primal`): each car's heaviest plan played out with
    first-come-first-served queues (`heaviest_moves`, `selfish.play_fcfs`), and the heaviest plans
    with the cars over capacity walked again along the slices at `prices` (`rounded_within_capacity_at`;
    where no cut weights are held, every car walked). Played out, at 1000 Irish cars after 25-27
    stronger iterations (seeds 1-3): 39804 / 38419 / 39066, against 40327 / 39121 / 39482 rounded, and
    searched for 1.5 s 39406 / 38112 / 38555 against 39813 / 38397 / 38744 (docs/scalable.md)."""
    cars = np.arange(eng.n_cars)
    rounded_rows = rounded_within_capacity_at(eng, stacks, prices, cut_plans)
    rounded = evaluate(eng, rounded_rows, cars)
    found = played_out_plan(eng, cut_plans)
    if found is None:  # no cut weights: the walk stood in for the rounding
        return rounded_rows, rounded, f"every car walked within capacity ({rounded.cost:.2f})"
    queued_rows, queued = found
    if queued.cost <= rounded.cost and within_capacity(eng, queued):
        return queued_rows, queued, f"the bundle's plans played out with queues ({queued.cost:.2f}; rounded " \
            f"within capacity {rounded.cost:.2f})"
    return rounded_rows, rounded, f"the bundle's plans rounded within capacity ({rounded.cost:.2f}; played out " \
        f"with queues {queued.cost:.2f})"


def _solve_scalable_state(problem: Problem, time_limit: float, warm_start: WarmStart | None, target_gap: float,
                          max_iterations: int, search_share: float, parallel: bool | None
                          ) -> tuple[Schedule, WarmStart]:
    t0 = time.perf_counter()
    disc = Discretisation(problem)
    setups, unserved = split_cars(disc)
    notes = [f"Lagrangian decomposition over {len(setups)} cars, energy step {problem.energy_step_kwh} kWh"]
    if not setups:
        sched = assemble_schedule(disc, [], unserved, solver="scalable",
                                  status=Status(TerminationCondition.OPTIMAL, "no car to plan"), objective=None,
                                  bound=None, wall_seconds=time.perf_counter() - t0, notes=notes)
        return sched, WarmStart()
    # its value tensors wiped in the search child, which never reads them: the first backward pass
    # after the fork had copied every page of them (0.22 s at 1000 Chicago-Sketch cars, 1.4 s where
    # the new pages were slow to make)
    eng = Engine(disc, setups, wipe_on_fork=True)
    notes.append(f"{sum(b.real for b in eng.blocks)} (vehicle, destination) groups in {len(eng.blocks)} vehicle types")
    best = _Best()
    keep = {}
    if warm_start is not None:
        for c, s in enumerate(setups):
            m = warm_start.remaining_moves(s.car.id)
            if m is not None:
                keep[c] = m
    warm_up()  # the kernels loaded first: a process's first solve must not take their loading for slowness
    selfish, warm_plan, kept = start_plans(disc, setups, keep)
    deadline = t0 + max(0.1, time_limit - _finish_reserve(_finish_probe(eng, selfish, disc), time_limit))
    selfish_priced = evaluate(eng, plan_rows(selfish), np.arange(eng.n_cars))  # play_fcfs records moves only
    _offer(best, selfish_priced)
    selfish_cost = best.upper
    if warm_plan is not None:
        replay = evaluate(eng, plan_rows(warm_plan), np.arange(eng.n_cars))
        _offer(best, replay)
        notes.append(f"warm start: {kept} of {len(setups)} cars replay their previous plan, "
                     f"{replay.cost - selfish_cost:+.2f} vs all selfish: "
                     + ("the start" if replay.cost < selfish_cost else "not used"))
    if warm_start is not None:
        _apply_warm(eng, warm_start)
        notes.append(f"warm start: prices shifted by {warm_start.shift} steps")
    dual = _Dual(init_prices=warm_start is None, theta=FIRST_STEP)
    # a first bound at the starting prices (a warm start's are good: the search may stop at once)
    _dual_loop(eng, best, dual, deadline, target_gap, 1)
    if warm_start is not None:
        _warm_waited_bound(eng, best, dual, deadline, target_gap, notes)
    remaining = max(0.0, deadline - time.perf_counter())
    if remaining == 0.0:
        notes.append("no time left for the search and the price iterations after the start plans")
    if parallel is None:
        parallel = can_fork()
    # the search's (re-plans, MIP choices, ruin-and-recreate moves, pooled plans); None: they went
    # with a child that gave no final answer
    counts: tuple[int, int, int, int] | None
    if parallel and remaining > 0 and _gap(best) > target_gap and best.sim is not None:
        # the search in a child process on the other core, the prices here, each for the whole budget
        best.shared = mp.get_context("fork").Array("d", best.shared, lock=False)
        start, shared = best.sim, best.shared
        latest = LatestValue(_rows_bytes(eng))
        feed = Feed(FEED_PLANS * _rows_bytes(eng) // 2)  # the stronger iterations' plans, as int32
        # plans within capacity for relinking, as int32
        walks = Feed((1 + len(LATE_SHARES)) * (_rows_bytes(eng) // 2 + 4096))
        relinks = warm_start is not None
        # the search child launched late, the DP on two threads until then (a cold start, two cores)
        # (not where the stronger iterations' plans go to a MIP here, MIP_MAX_CARS: it would take the
        # child's time, and the child would start after it)
        pipelined = not relinks and PIPELINED_LAUNCH_SHARE > 0 and _cores() >= 2 and eng.n_cars > MIP_MAX_CARS
        # the late plans: handed to the child, or where it is not launched yet (pipelined) its start
        late_due = sorted(time.perf_counter() + share * remaining
                          for share in ((PIPELINED_LAUNCH_SHARE,) if pipelined else LATE_SHARES))
        # the bundle's primal (`lagrange.primal`), for them and for the plans played out with queues
        played_out = _PlayedOut()
        cut_plans = played_out.plans
        child: Forked | None = None

        def launch(start: SimResult) -> None:
            """The search child forked now, from `start`, for the rest of the budget."""
            nonlocal child
            child = Forked(lambda: local_search(eng, start, deadline - CHILD_MARGIN * remaining,
                                           _enough(target_gap, shared, latest, POST_EVERY * remaining), last=True,
                                           plans=feed.take, ready=feed.ready,
                                           second=walks.take if relinks or LATE_SHARES else None,
                                           second_ready=walks.ready))

        # a cold start's search starts from the capacity walk along the stronger iterations' slices
        # once their prices are good (LAUNCH_AFTER of them), where those fit early in the budget;
        # until then the price iterations run alone (and faster: the child's passes share the caches)
        if relinks or LAUNCH_AFTER <= 0:
            launch(start)
        walked = not relinks
        launch_at = time.perf_counter() + LAUNCH_SHARE * remaining
        strong_seen = 0

        def slices_done(stacks: list[np.ndarray]) -> bool:
            """After each stronger iteration, the cars walked within capacity along its slices: on a
            warm start the first slices' walk handed to the child (relinking), on a cold start the
            child launched from a walk at the best prices once it is due; on either, later
            (LATE_SHARES), a plan of the bundle's primal within capacity (`bundle_primal_plan`) handed
            to it (relinking), or where `pipelined` the child launched from it then
            (PIPELINED_LAUNCH_SHARE); now and then the bundle's plans played out with queues offered as a
            plan (`_PlayedOut`). Returns whether the gap is at the target (the iterations stop)."""
            nonlocal walked, strong_seen
            strong_seen += 1
            if not walked:
                walked = True
                walks.post(capacity_walk(eng, stacks).astype(np.int32))
            prices = best.prices[:2] if best.prices is not None else (eng.mu, eng.lam)
            if late_due and (child is not None or pipelined) and time.perf_counter() >= late_due[0]:
                while late_due and time.perf_counter() >= late_due[0]:
                    late_due.pop(0)
                # it plays the plans out too, and offers the cheaper: no offer of its own this time
                late_rows, late, what = bundle_primal_plan(eng, stacks, prices, cut_plans)
                fits = within_capacity(eng, late)  # by construction it does; never searched from if not
                if fits:
                    _offer(best, late)
                if child is None:
                    launch(late if fits else start)
                    notes.append(f"the local search launched {time.perf_counter() - t0:.2f} s into the solve, "
                                 f"after {strong_seen} stronger iterations on two threads, from {what}")
                elif fits:
                    walks.post(late_rows.astype(np.int32))
                    notes.append(f"{what} handed to the search {time.perf_counter() - t0:.2f} s "
                                 f"into the solve, after {strong_seen} stronger iterations")
            else:
                played_out.offer(eng, best)
            if pipelined or child is not None or (strong_seen < LAUNCH_AFTER and time.perf_counter() < launch_at):
                return _gap(best) <= target_gap
            walked_plan = evaluate(eng, capacity_walk_at(eng, stacks, prices), np.arange(eng.n_cars))
            if not within_capacity(eng, walked_plan):  # by construction it is; never searched from if not
                launch(start)
                return _gap(best) <= target_gap
            _offer(best, walked_plan)
            launch(walked_plan)
            notes.append(f"the local search launched {time.perf_counter() - t0:.2f} s into the solve, after "
                         f"{strong_seen} stronger iterations, from their capacity walk ({walked_plan.cost:.2f})")
            return _gap(best) <= target_gap

        def mode_chosen(mode: str, each: float) -> None:
            """The child starts at once without stronger iterations (no slices to walk along) or where
            LAUNCH_AFTER of them, at `each` seconds, would end past the launch's latest time, or where
            the search would have less than LAUNCH_MIN_SEARCH seconds after that time."""
            if pipelined and mode == "strong":
                return  # launched from the bundle's primal plan (`slices_done`)
            late = time.perf_counter() + LAUNCH_AFTER * each > launch_at
            if child is None and (mode != "strong" or late or deadline - launch_at < LAUNCH_MIN_SEARCH):
                launch(start)

        dropped = 0  # plans the feed had no room for

        def post(rows: np.ndarray) -> None:
            nonlocal dropped
            dropped += not feed.post(rows.astype(np.int32))

        try:
            _bound_refinement(eng, best, dual, selfish_priced, deadline, remaining, target_gap,
                              max_iterations, notes, post=post, on_slices=slices_done, on_mode=mode_chosen,
                              cold=warm_start is None, cut_plans=cut_plans,
                              threads=lambda: 2 if pipelined and child is None else 1,
                              dp_time=1.0 - PIPELINED_LAUNCH_SHARE * (1.0 - PIPELINED_DP_TIME) if pipelined else 1.0)
            if child is None:  # the stronger iterations ended before the launch (target reached, or no time)
                launch(start if best.sim is None else best.sim)
            _dual_loop(eng, best, dual, deadline, target_gap, max_iterations)
        except BaseException:
            if child is not None:
                child.close()  # not left running (it is not daemonic) when the price iterations fail
            feed.close()
            walks.close()
            raise
        if dropped:
            notes.append(f"{dropped} stronger iterations' plans did not fit the search's feed (FEED_PLANS)")
        played_out.note(notes)
        assert child is not None
        try:
            outcome = child.result(deadline - time.perf_counter() + CHILD_GRACE * remaining)
            counts = (outcome.replans, outcome.mip_choices, outcome.lns_moves, outcome.pooled)
            if outcome.relinked is not None:
                notes.append(outcome.relinked.describe())
            _offer(best, evaluate(eng, outcome.rows, np.arange(eng.n_cars)))
        except (DeadlineExceeded, RuntimeError) as exc:
            counts = None
            posted = latest.value()
            if posted is None:
                notes.append(f"the local search's process gave no plan ({str(exc).splitlines()[0]}): "
                             "the plan is the price iterations' best")
            else:
                found = evaluate(eng, posted, np.arange(eng.n_cars))
                _offer(best, found)
                notes.append(f"the local search's process gave no final plan ({str(exc).splitlines()[0]}): "
                             f"its last posted plan ({found.cost:.2f}) is taken")
        finally:
            feed.close()  # the child has ended (answered or killed)
            walks.close()
        best.shared = [np.inf, best.lower, best.upper]  # a lost child's costs are no plan here
    else:
        # one process: a first share of the search before the prices (a good plan makes a good
        # Polyak target), the price iterations and the stronger bound, the rest of the search
        generated: list[np.ndarray] = []  # the stronger iterations' plans, for the search's MIPs

        def taken() -> list[np.ndarray]:
            out = generated[:]
            generated.clear()
            return out

        def search(until: float, *, last: bool = False) -> tuple[int, int, int, int]:
            if _gap(best) <= target_gap or best.sim is None:
                return 0, 0, 0, 0
            out = local_search(eng, best.sim, until, _enough(target_gap, best.shared), last=last, plans=taken)
            _offer(best, evaluate(eng, out.rows, np.arange(eng.n_cars)))
            return out.replans, out.mip_choices, out.lns_moves, out.pooled

        first, _, _, _ = search(time.perf_counter() + FIRST_SEARCH_SHARE * search_share * remaining)
        dual_end = deadline - (1.0 - FIRST_SEARCH_SHARE) * search_share * remaining
        played_out = _PlayedOut()

        def played(stacks: list[np.ndarray]) -> bool:
            """After each stronger iteration, now and then the bundle's plans played out with queues
            offered as the plan (`_PlayedOut`); whether the gap is at the target (they stop)."""
            played_out.offer(eng, best)
            return _gap(best) <= target_gap

        _bound_refinement(eng, best, dual, selfish_priced, dual_end, (1.0 - search_share) * remaining,
                          target_gap, max_iterations, notes, post=lambda rows: generated.append(rows.copy()),
                          on_slices=played, cold=warm_start is None, cut_plans=played_out.plans)
        played_out.note(notes)
        more, mip_accepted, lns_accepted, pooled = search(deadline, last=True)
        counts = (first + more, mip_accepted, lns_accepted, pooled)
        _dual_loop(eng, best, dual, deadline, target_gap, max_iterations)  # time the search left over
    gap = _gap(best)
    if counts is None:
        search_note = "counts unknown (its process gave no final answer)"
    else:
        replans, choices, moves, pooled = counts
        search_note = (f"accepted {replans} group re-plans, {choices} choices among {pooled} generated plans, "
                       f"{moves} ruin-and-recreate moves")
    notes.append(f"plan {best.upper - selfish_cost:+.2f} vs the selfish plan (cheapest sense); local search "
                 f"{search_note}")
    assert best.sim is not None
    if best.prices is not None:  # hand on the prices of the best bound, not the last step's
        eng.mu, eng.lam, eng.pi = best.prices
    paths = car_paths(eng, best.sim)
    wall = time.perf_counter() - t0
    if gap <= 1e-9:
        term = TerminationCondition.OPTIMAL
    elif gap <= target_gap:
        term = TerminationCondition.TARGET_GAP
    elif best.iterations >= max_iterations and time.perf_counter() < deadline - 0.05 * max(0.1, time_limit):
        term = TerminationCondition.ITERATION_LIMIT  # prices at their cap, search done, budget left
    else:
        term = TerminationCondition.TIME_LIMIT
    msg = (f"gap {gap:.4%} after {best.iterations} price iterations"
           + ("" if gap <= target_gap else f" (target {target_gap:.2%} not reached)"))
    notes.append(msg)
    sched = assemble_schedule(disc, paths, unserved, solver="scalable", status=Status(term, msg),
                              objective=None, bound=best.lower, wall_seconds=wall, notes=notes)
    if sched.objective is not None and abs(sched.objective - best.upper) > 1e-6 * max(1.0, abs(best.upper)):
        raise AssertionError(f"scalable: simulated cost {best.upper} != assembled cost {sched.objective}")
    state = _export_warm(eng, best.sim)  # in the wall time: 0.04-0.08 s at 1000-2000 cars
    sched.wall_seconds = time.perf_counter() - t0
    return sched, state


def engine_from_state(problem: Problem, state: WarmStart) -> tuple[Engine, np.ndarray]:
    """The engine of `problem` at the prices of a solve's exported `state`, and that solve's plan (its
    moves replayed) as decision rows: to go on from where the solve stopped (`bench/certify.py`)."""
    disc = Discretisation(problem)
    setups, _ = split_cars(disc)
    keep = {c: m for c, s in enumerate(setups) if (m := state.remaining_moves(s.car.id)) is not None}
    selfish, replayed, _ = start_plans(disc, setups, keep)
    eng = Engine(disc, setups)
    _apply_warm(eng, state)
    return eng, plan_rows(replayed if replayed is not None else selfish)


def solve_scalable(problem: Problem, *, time_limit: float = 60.0, warm_start: WarmStart | None = None,
                   target_gap: float = 0.02) -> Schedule:
    """A feasible schedule with a certified lower bound (gap = (objective - bound) / objective).

    Stops at `target_gap` or when the next iteration would pass `time_limit` (best plan so far).
    """
    return solve_scalable_state(problem, time_limit=time_limit, warm_start=warm_start, target_gap=target_gap)[0]
