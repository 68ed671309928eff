"""The local search alone, from the selfish start or from a plan of the price iterations: the plan
cost it reaches, for waiting prices.

The scalable solver's plan comes from its local search (`solver_core.solvers.scalable.local_search`: one
sweep of destination batches, then sweeps of station batches and destination batches in turn, ruin
and recreate once they converge), each batch of cars re-planned by a small DP with a waiting step
priced at the true increment w(2W+1) as if each car had waited `WAIT_AHEAD` steps more than it has
(`solver_core.lagrange.improve`). This script runs that search in one process, handed no generated
plans (so no MIP rounds) and with no price iterations beside it, for half of `--seconds` and for all
of it, for each `--wait-ahead` value, and prints a table: the plan cost reached in each, and the
waiting car-steps of the longer one. Values are run in turn for each seed, so a machine that drifts
affects them alike.

With `--walk-after K ...` the search also starts from the plan within capacity that the stronger
price iterations' slices give after K of them (`waited.capacity_walk`, at `--walk-cap` waited
steps, from prices set from the selfish plan: the solver starts them from its ordinary iterations'
instead); the table gives the seconds those K iterations took (not the last DP and the walk). That
plan is dearer than the selfish one's first sweep, but the search from it ends cheaper
(docs/scalable.md).

    .venv/bin/python bench/search.py --networks irish --cars 1000 --seconds 4 --seeds 1 2 3 --wait-ahead 0 6
    .venv/bin/python bench/search.py --cars 1000 --seconds 3 --seeds 1 --wait-ahead 6 --walk-after 5 9 16
    .venv/bin/python bench/search.py --cars 1000 --seconds 4 --seeds 1 2 --wait-ahead 6 --walk-after 6 12 --walk-cap 4

With `--ruins S`, ruin and recreate then runs S seconds from the plan of the whole search, once with
its ruins at long waits (`waited.long_wait_ruin`, the solver's) and once with random ruins only, and
a second table gives the cost each reaches (docs/scalable.md):

    .venv/bin/python bench/search.py --networks irish sioux_falls --cars 1000 --seconds 4 --wait-ahead 6 --ruins 3
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import solver_core.lagrange.improve as improve_module  # noqa: E402
from solver_core.discretise import Discretisation  # noqa: E402
from solver_core.lagrange.core import Engine, SimResult  # noqa: E402
from solver_core.lagrange.improve import evaluate, never, plan_rows  # noqa: E402
from solver_core.lagrange.kernels import warm_up  # noqa: E402
from solver_core.lagrange.strong import slice_stacks, strong_prices  # noqa: E402
from solver_core.lagrange.waited import capacity_walk, ruin_recreate  # noqa: E402
from solver_core.scenarios import SCENARIOS  # noqa: E402
from solver_core.solvers.common import split_cars  # noqa: E402
from solver_core.solvers.scalable import init_prices_from, local_search  # noqa: E402
from solver_core.solvers.selfish import start_plans  # noqa: E402

#: waited steps of the stronger iterations behind the walk (what the solver tracked at 1000 Irish cars)
WALK_CAP = 8


def search(eng: Engine, start: SimResult, seconds: float) -> SimResult:
    """The solver's local search from `start` for `seconds` (the plan it ends with, priced)."""
    out = local_search(eng, start, time.perf_counter() + seconds, never, last=True)
    return evaluate(eng, out.rows, np.arange(eng.n_cars))


def walk_start(eng: Engine, selfish: SimResult, iterations: int, cap: int = WALK_CAP) -> tuple[SimResult, float]:
    """The plan within capacity of the stronger price iterations' slices after `iterations` of them
    from prices set from the selfish plan (the solver starts them from its ordinary iterations'), at
    the prices of their best bound, priced, and the seconds the iterations took."""
    init_prices_from(eng, selfish)
    started = time.perf_counter()
    strong_prices(eng, (eng.mu.copy(), eng.lam.copy()), started + 600.0, lambda: selfish.cost,
                  cap=cap, max_iterations=iterations)
    seconds = time.perf_counter() - started
    with slice_stacks(eng, cap) as stacks:  # at the prices of their best bound
        eng.waited_values(cap, into=stacks)
        rows = capacity_walk(eng, stacks)
    return evaluate(eng, rows, np.arange(eng.n_cars)), seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--networks", nargs="+", default=["irish"], choices=sorted(SCENARIOS))
    ap.add_argument("--cars", nargs="+", type=int, default=[1000])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--seconds", type=float, default=4.0, help="search time per run")
    ap.add_argument("--wait-ahead", nargs="+", type=float, default=[0.0, improve_module.WAIT_AHEAD],
                    help="waited steps ahead the waiting price is taken at (0: the next wait's increment)")
    ap.add_argument("--walk-after", nargs="*", type=int, default=[],
                    help="also start from the stronger price iterations' plan after this many of them")
    ap.add_argument("--walk-cap", type=int, default=WALK_CAP,
                    help="waited steps of the stronger iterations behind the walk")
    ap.add_argument("--ruins", type=float, default=0.0,
                    help="then this many seconds of ruin and recreate, at long waits and at random")
    args = ap.parse_args(argv)
    warm_up()
    print(f"| network | cars | seed | wait ahead | start | start cost | cost in {args.seconds / 2:g} s "
          f"| cost in {args.seconds:g} s | waiting car-steps |")
    print("|---|---|---|---|---|---|---|---|---|")
    default = improve_module.WAIT_AHEAD
    ruined: list[str] = []
    try:
        for network in args.networks:
            for n in args.cars:
                for seed in args.seeds:
                    p = SCENARIOS[network](n, seed)
                    disc = Discretisation(p)
                    setups, _ = split_cars(disc)
                    eng = Engine(disc, setups)
                    selfish, _, _ = start_plans(disc, setups, {})
                    first = evaluate(eng, plan_rows(selfish), np.arange(eng.n_cars))
                    starts = [("selfish", first)]
                    for k in args.walk_after:
                        plan, took = walk_start(eng, first, k, args.walk_cap)
                        starts.append((f"walk after {k} ({took:.1f} s)", plan))
                    for label, start in starts:
                        for ahead in args.wait_ahead:
                            improve_module.WAIT_AHEAD = ahead
                            half = search(eng, start, args.seconds / 2)
                            whole = search(eng, start, args.seconds)
                            print(f"| {network} | {eng.n_cars} | {seed} | {ahead:g} | {label} | {start.cost:.0f} | "
                                  f"{half.cost:.0f} | {whole.cost:.0f} | {int(whole.W.sum())} |", flush=True)
                            if args.ruins > 0:
                                ruined.append(ruins_row(eng, whole, args.ruins, f"| {network} | {eng.n_cars} | "
                                                        f"{seed} | {ahead:g} | {label} |"))
    finally:
        improve_module.WAIT_AHEAD = default
    if ruined:
        print(f"\n| network | cars | seed | wait ahead | start | searched | {args.ruins:g} s of ruins at long waits "
              f"(moves) | {args.ruins:g} s of random ruins (moves) |")
        print("|---|---|---|---|---|---|---|---|")
        print("\n".join(ruined))
    return 0


def ruins_row(eng: Engine, plan: SimResult, seconds: float, head: str) -> str:
    """A table row: the cost ruin and recreate reaches from `plan` in `seconds` with its ruins at long
    waits and with random ruins only (the same seed), and the moves each accepted."""
    cells = []
    for targeted in (True, False):
        found, moves = ruin_recreate(eng, plan, time.perf_counter() + seconds, seed=1, targeted=targeted)
        cells.append(f"{found.cost:.0f} ({moves})")
    return f"{head} {plan.cost:.0f} | {cells[0]} | {cells[1]} |"


if __name__ == "__main__":
    raise SystemExit(main())
