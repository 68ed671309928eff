"""Price iterations on the stronger relaxation, where each car's waiting is priced per path.

The price iterations of `solvers/scalable.py` price a car's waiting by one multiplier per destination
group, so their dual is the bound of the relaxation in which a car may mix a plan that waits long
with one that does not and pay the convex waiting cost at the average: at 1000 Irish cars it levels
off near 36.6k while the relaxation with waiting exact per plan certifies 38.85k. Here the car's
sub-problem is the waited-steps DP (`Engine.waited_values`: waiting exact up to `cap` waited steps,
each further one at the cap's increment), so steps on the congestion and station prices (mu, lam)
climb towards that stronger bound: a proximal bundle method (`lagrange.bundle`; Irish 1000 cars at 5
waited steps: 37.64k after 20 iterations, where Polyak steps are after 40), or Polyak steps. Column
generation reaches the same bound in fewer iterations but its master LP takes seconds at 500 cars
and more; one iteration here is one waited-steps DP and one compiled walk of every car (0.15 s at
1000 Irish cars at 8 waited steps, 4 ms of it the walks).
A waiting step from the last slice costs a multiplier per group (`TAIL_PRICES`), moved after each
iteration from the cap's increment towards what the best responses' long waits call for; each
car's value is lowered by what that price can overcharge its true waiting, so the bound holds at
any tail price, and a dear tail prices long waits near their true cost without more slices.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from solver_core.lagrange.bundle import ProximalBundle
from solver_core.lagrange.core import INF, K_WAIT, Engine
from solver_core.lagrange.improve import evaluate
from solver_core.lagrange.memory import fresh_memory
from solver_core.lagrange.waited import waited_rows

if TYPE_CHECKING:  # primal imports poolmip, which imports colgen, which imports this module
    from solver_core.lagrange.primal import CutPlans

#: The first step's fraction of each block's Polyak step: the target is a plan's cost, well above the
#: bound this relaxation reaches, and longer steps zigzag (Irish 1000 cars / 5 s, seeds 1-2: bounds
#: 37.30k / 35.87k with 0.125, 37.00k / 35.72k with 0.25). The bundle method's first step is this
#: step (its first 5 from the same start at Irish 1000 cars: 37.01k with 0.125, 36.83k with 0.5).
FIRST_THETA = 0.125
#: iterations without a better bound before the step is halved
STALL = 3
#: Whether a waiting step in the last slice (from `cap` waited steps on) is priced per group by a
#: multiplier of its own (`Engine.waited_values(tail=)`, moved by `tail_step` after each iteration)
#: instead of at the cap's increment: long waits are then priced near their true cost without more
#: slices. Irish 1000 cars at 8 waited steps, iterations 15 / 18 / 21 from the same start: 38.04k /
#: 38.06k / 38.15k against 37.90k / 37.91k / 37.98k (20 s: 38.38k against 38.18k; 16 waited steps
#: without them reach 38.69k); at 10 waited steps 38.13k / 38.16k against 38.04k / 38.06k. Irish
#: 2000 cars at 16 waited steps, 30 iterations: 84.19k against 84.09k (the cap binds less there).
TAIL_PRICES = True
#: The share of the way to the price its cars' plans call for that a tail price moves each iteration.
#: Stepped with the bundle instead (as a third block of prices), the first steps were too long (the
#: first subgradient is small: few cars wait past the cap at the start) and the bound sank at 10
#: waited steps (36.97k after 14 iterations against 38.13k); 0.25 and 0.5 gave the same bounds.
TAIL_DAMP = 0.5


#: The memory of the last solve's slices, kept for the next one in this process (the RHC loop's next
#: tick): the first touch of fresh memory costs 0.17-0.33 s for 0.5 GB on this VM in small pages
#: (`memory.fresh_memory`; 1.2-1.5 s in huge pages), filling touched memory again 0.06-0.1 s. It is
#: wiped in a forked search child, so filling it after the fork copies no shared page (it had cost
#: 0.39 s for 276 MB). The spare is at most WAITED_MAX_BYTES of
#: `solvers/scalable.py` (the cap keeps the slices within it), held on top of whatever else a later
#: solve allocates, until `release_slices`. A solve that finds it in use (another thread's) allocates
#: its own. `release_slices` waits for the lock: not to be called from inside `strong_prices`.
_spare: list[np.ndarray | None] = [None]
_spare_lock = threading.Lock()


@contextmanager
def slice_stacks(eng: Engine, cap: int) -> Iterator[list[np.ndarray]]:
    """cap + 1 value tensors per block, filled with INF (their level padding must be INF), carved out
    of the spare memory where it is large enough, else out of fresh memory that becomes the spare."""
    shapes = [(cap + 1, *blk.V.shape) for blk in eng.blocks]
    sizes = [int(np.prod(shape)) for shape in shapes]
    mine = _spare_lock.acquire(blocking=False)
    try:
        flat = _spare[0] if mine else None
        if not _holds(flat, eng, cap):
            if mine:
                _spare[0] = flat = None  # freed before the new one is allocated
            flat = fresh_memory(sum(sizes), eng.dtype, wipe_on_fork=True, populate=True)  # no child reads it
            if mine:
                _spare[0] = flat
        stacks, at = [], 0
        for shape, size in zip(shapes, sizes, strict=True):
            stack = flat[at: at + size].reshape(shape)
            stack.fill(INF)
            stacks.append(stack)
            at += size
        yield stacks
    finally:
        if mine:
            _spare_lock.release()


def touch_slices(eng: Engine, cap: int) -> None:
    """The spare slice memory made to hold cap + 1 slices of every block of `eng` now (touched, INF),
    so that a `slice_stacks` of them later pays no first touch."""
    with slice_stacks(eng, cap):
        pass


def _holds(flat: np.ndarray | None, eng: Engine, cap: int) -> bool:
    """Whether the memory `flat` can hold the cap + 1 slices of every block of `eng` (`slice_stacks`)."""
    return flat is not None and flat.dtype == eng.dtype and flat.size * flat.itemsize >= (cap + 1) * eng.tensor_bytes


def spare_fits(eng: Engine, cap: int) -> bool:
    """Whether `slice_stacks(eng, cap)` started now would use the spare memory (it is all or nothing:
    a spare too small or of another dtype is dropped and every slice allocated fresh)."""
    return not _spare_lock.locked() and _holds(_spare[0], eng, cap)


def release_slices() -> None:
    """Free the spare slice memory (`slice_stacks`)."""
    with _spare_lock:
        _spare[0] = None


@dataclass
class StrongResult:
    lower: float  # best bound found (-inf if none)
    prices: tuple[np.ndarray, np.ndarray] | None  # (mu, lam) of `lower`
    iterations: int
    history: list[float] = field(default_factory=list)  # every iteration's bound, in order


def best_responses(eng: Engine, stacks: list[np.ndarray], *, reference: bool = False,
                   tail: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge counts v (E, H), station counts U (stations, H) and decision rows (by car) of every car's
    cheapest plan along the waited-steps value tensors of each block, `stacks[b][s]` for s waited
    steps (capacity ignored: the relaxation's own best responses; `waited.waited_rows`; `tail` as
    there)."""
    rows = waited_rows(eng, stacks, np.arange(eng.n_cars), reference=reference, tail=tail)
    sim = evaluate(eng, rows, np.arange(eng.n_cars))
    return sim.v, sim.U, rows


def tail_step(eng: Engine, cap: int, tails: list[np.ndarray], rows: np.ndarray) -> list[np.ndarray]:
    """Each group's tail price (`tails[b]` per group of block b) moved TAIL_DAMP of the way to the
    price at which its cars' continuous deficit maximisers (`Engine.tail_deficits`) take as many waits
    from slice cap as their best responses `rows` do, the most its share of the bound can be were
    those plans kept; never below the cap's increment, where no value rises."""
    w = eng.w_wait
    floor = w * (2 * cap + 1)
    s0, left = eng.tail_entry(cap)
    waits = np.bincount(rows[rows[:, 2] == K_WAIT, 0], minlength=eng.n_cars)
    taken = np.maximum(0.0, eng.w0 + waits - s0)  # waits from slice cap
    dearest = floor + 2.0 * w * float((s0 + left).max(initial=0.0))  # every maximiser at its most
    moved = []
    for tail, cs in zip(tails, eng._cars_of_block, strict=True):
        g = eng.group_of[cs]
        want = np.bincount(g, weights=taken[cs], minlength=tail.size)
        lo, hi = np.full(tail.size, floor), np.full(tail.size, dearest)
        for _ in range(40):  # bisection: the maximisers' waits rise with the price
            mid = 0.5 * (lo + hi)
            got = np.bincount(g, weights=np.clip(mid[g] / (2.0 * w) - s0[cs], 0.0, left[cs]), minlength=tail.size)
            short = got < want
            lo, hi = np.where(short, mid, lo), np.where(short, hi, mid)
        moved.append(np.maximum(floor, tail + TAIL_DAMP * (hi - tail)))
    return moved


def strong_prices(eng: Engine, center: tuple[np.ndarray, np.ndarray], deadline: float, target: Callable[[], float],
                  *, cap: int, first_estimate: float = 0.0, max_iterations: int = 1000,
                  on_plans: Callable[[np.ndarray], object] | None = None,
                  on_bound: Callable[[float, tuple[np.ndarray, np.ndarray]], bool] | None = None,
                  on_slices: Callable[[list[np.ndarray]], object] | None = None,
                  method: str = "bundle", cut_plans: CutPlans | None = None,
                  threads: Callable[[], int] | None = None) -> StrongResult:
    """Steps of a proximal bundle method (`lagrange.bundle`; with `method="polyak"` Polyak subgradient
    steps) on (mu, lam) from `center`, the first towards `target()` (the best plan's cost, read at
    each step; the bundle method uses only the first), with each car priced by the waited-steps DP
    up to `cap` waited steps, until no iteration fits before `deadline` (judged by the last ones'
    time; none is started unless `first_estimate`, the first with its tensors' allocation, fits).
    Leaves the engine's (mu, lam) at the best bound's prices when one was found (its value tensors are
    not those of any price: run `backward` before reading them). `on_plans` is shown each iteration's
    best responses (decision rows of every car), e.g. to collect them as columns; `on_bound` each
    better bound and its prices as they are found, and it stops the iterations by returning True;
    `on_slices` each iteration's value tensors (`stacks[b][s]`, at the prices of the engine then),
    e.g. for a plan within capacity along them (`waited.capacity_walk`), and it stops the iterations
    by returning True. `cut_plans`, with the bundle method, is kept holding the best responses of the
    cuts the bundle holds and the last step's cut weights (`lagrange.primal`: the plans they favour,
    rounded within capacity). `threads()`, read before each iteration: the threads of its waited-steps
    DP (`Engine.waited_values`; default 1).
    """
    if method not in ("bundle", "polyak"):
        raise ValueError(f"method must be 'bundle' or 'polyak', not {method!r}")
    best = StrongResult(-np.inf, None, 0)
    eng.mu, eng.lam = center[0].copy(), center[1].copy()
    if time.perf_counter() + first_estimate > deadline:
        return best
    # the slices are allocated once, outside the iterations' timing
    with slice_stacks(eng, cap) as stacks:
        return _iterate(eng, deadline, target, stacks, best, max_iterations, on_plans, on_bound, on_slices,
                        method, cut_plans, threads)


def _iterate(eng: Engine, deadline: float, target: Callable[[], float], stacks: list[np.ndarray], best: StrongResult,
             max_iterations: int,
             on_plans: Callable[[np.ndarray], object] | None,
             on_bound: Callable[[float, tuple[np.ndarray, np.ndarray]], bool] | None,
             on_slices: Callable[[list[np.ndarray]], object] | None, method: str,
             cut_plans: CutPlans | None = None, threads: Callable[[], int] | None = None) -> StrongResult:
    """`strong_prices`' iterations, along the waited-steps slices `stacks`."""
    cap = stacks[0].shape[0] - 1
    theta, stall = FIRST_THETA, 0
    # the next iteration's expected seconds: the last ones' own time (a running mean) and the mean time
    # of the callbacks per iteration, apart: a rare slow callback (the late hand-over's 0.2 s at 1000
    # Irish cars) in the running mean had stopped the iterations early for the next few
    own_iter, called_s = 0.0, 0.0
    bundle: ProximalBundle | None = None
    # the tail prices, per block and group, from the cap's increment
    tails = ([np.full(blk.G, eng.w_wait * (2 * cap + 1)) for blk in eng.blocks]
             if TAIL_PRICES and eng.w_wait > 0 else None)
    while (best.iterations < max_iterations
           and (started := time.perf_counter()) + own_iter + called_s / max(1, best.iterations) <= deadline):
        waited = eng.waited_values(cap, deadline=deadline, into=stacks, tail=tails,
                                   threads=1 if threads is None else threads())
        if waited is None:
            break  # the DP would end past the deadline
        values = waited[0]
        minima, v_star, u_star = eng.coupling_minima()
        lower = eng.lower_bound(values, minima)
        best.iterations += 1
        best.history.append(lower)
        if lower > best.lower:
            best.lower, best.prices, stall = lower, (eng.mu.copy(), eng.lam.copy()), 0
            if on_bound is not None and on_bound(lower, best.prices):
                break
        elif method == "polyak":
            stall += 1
            if stall >= STALL:
                theta, stall = 0.5 * theta, 0
        v, u, rows = best_responses(eng, stacks, tail=tails)
        calling = time.perf_counter()
        if on_plans is not None:
            on_plans(rows)
        if cut_plans is not None and method == "bundle":
            cut_plans.record(0 if bundle is None else bundle.added, rows)  # the number of the cut it adds
        stop = on_slices is not None and on_slices(stacks) is True
        called = time.perf_counter() - calling
        called_s += called
        if stop:
            break  # e.g. a plan made along them reached the target gap
        g_mu = v - v_star if eng.w_cong > 0 else np.zeros_like(eng.mu)
        g_lam = (u - u_star).astype(float)
        n_mu, n_lam = float((g_mu**2).sum()), float((g_lam**2).sum())
        if n_mu + n_lam <= 0:
            break  # the best responses are the copies' minimisers: this bound is the relaxation's best
        if tails is not None:
            tails = tail_step(eng, cap, tails, rows)
        gap = max(target() - lower, 1e-9)
        if method == "bundle":
            if bundle is None:
                bundle = ProximalBundle.start([eng.mu, eng.lam], lower, [g_mu, g_lam], FIRST_THETA * gap)
            else:
                bundle.observe(lower, [g_mu, g_lam])
            eng.mu, eng.lam = bundle.trial()
            if cut_plans is not None:
                cut_plans.weigh(bundle.weighted(), bundle.ids)
            if bundle.predicted <= 1e-9 * max(1.0, abs(bundle.value)):
                break  # the model sees no rise left: the centre is the relaxation's best bound
        else:
            # each block its own Polyak step: the congestion subgradient is several times the station
            # one (Irish 1000 cars: |g_mu|^2 12-37k, |g_lam|^2 2.6-4.3k over 8 iterations), and one
            # shared step left the station prices, which decide who waits, crawling
            if n_mu > 0:
                eng.mu = eng.mu + (theta * gap / n_mu) * g_mu
            if n_lam > 0:
                eng.lam = eng.lam + (theta * gap / n_lam) * g_lam
        own = time.perf_counter() - started - called
        own_iter = own if best.iterations == 1 else 0.5 * (own_iter + own)
    if best.prices is not None:
        eng.mu, eng.lam = best.prices[0].copy(), best.prices[1].copy()
    return best
