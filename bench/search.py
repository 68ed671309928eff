"""The local search alone, from the selfish start: plan cost after each sweep, for waiting prices.

The scalable solver's plan comes from this search (`solver_core.lagrange.improve`): one sweep of
destination batches, then sweeps of station batches and destination batches in turn, each batch of
cars re-planned by a small DP with a waiting step priced at the true increment w(2W+1) as if each
car had waited `WAIT_AHEAD` steps more than it has. This script runs that schedule of sweeps in one
process for `--seconds` (no price iterations beside it) for each `--wait-ahead` value, and prints a
table: the plan cost reached by the end, at the halfway point, the sweeps done and the waiting
car-steps. Values are run in turn for each seed, so a machine that drifts affects them alike.

    .venv/bin/python bench/search.py --networks irish --cars 1000 --seconds 4 --seeds 1 2 3 --wait-ahead 0 6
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
from solver_core.lagrange.improve import evaluate, improve, plan_rows  # noqa: E402
from solver_core.lagrange.kernels import warm_up  # noqa: E402
from solver_core.scenarios import SCENARIOS  # noqa: E402
from solver_core.solvers.common import split_cars  # noqa: E402
from solver_core.solvers.selfish import start_plans  # noqa: E402

#: cars re-planned together, as the solver's SEARCH_BATCH
BATCH = 8


def sweeps(eng: Engine, start: SimResult, seconds: float) -> tuple[SimResult, list[tuple[float, float]]]:
    """The plan, and (seconds since the start, plan cost) after each sweep, in the solver's order, until
    the time is up or a station and a destination sweep gain nothing."""
    t0 = time.perf_counter()
    until = t0 + seconds
    engines: dict[tuple[int, ...], Engine] = {}
    plan, _ = improve(eng, start, until, batch=BATCH, max_sweeps=1, engines=engines)
    trace = [(time.perf_counter() - t0, plan.cost)]
    while time.perf_counter() < until:
        entered = plan.cost
        for by_station in (True, False):
            plan, _ = improve(eng, plan, until, batch=BATCH, max_sweeps=1, by_station=by_station, engines=engines)
            trace.append((time.perf_counter() - t0, plan.cost))
        if plan.cost >= entered:
            break
    return plan, trace


def cost_at(trace: list[tuple[float, float]], t: float) -> str:
    """The plan cost the search had at `t` seconds ("-" if no sweep had ended by then)."""
    done = [c for s, c in trace if s <= t]
    return f"{done[-1]:.0f}" if done else "-"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--networks", nargs="+", default=["irish"], choices=sorted(SCENARIOS))
    ap.add_argument("--cars", nargs="+", type=int, default=[1000])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--seconds", type=float, default=4.0, help="search time per run")
    ap.add_argument("--wait-ahead", nargs="+", type=float, default=[0.0, improve_module.WAIT_AHEAD],
                    help="waited steps ahead the waiting price is taken at (0: the next wait's increment)")
    args = ap.parse_args(argv)
    warm_up()
    print(f"| network | cars | seed | wait ahead | start | cost at {args.seconds / 2:g} s | cost at {args.seconds:g} s "
          f"| sweeps | waiting car-steps |")
    print("|---|---|---|---|---|---|---|---|---|")
    default = improve_module.WAIT_AHEAD
    try:
        for network in args.networks:
            for n in args.cars:
                for seed in args.seeds:
                    p = SCENARIOS[network](n, seed)
                    disc = Discretisation(p)
                    setups, _ = split_cars(disc)
                    eng = Engine(disc, setups)
                    _, selfish, _, _ = start_plans(disc, setups, {})
                    start = evaluate(eng, plan_rows(selfish), np.arange(eng.n_cars))
                    for ahead in args.wait_ahead:
                        improve_module.WAIT_AHEAD = ahead
                        plan, trace = sweeps(eng, start, args.seconds)
                        print(f"| {network} | {eng.n_cars} | {seed} | {ahead:g} | {start.cost:.0f} | "
                              f"{cost_at(trace, args.seconds / 2)} | {cost_at(trace, args.seconds)} | "
                              f"{len(trace)} | {int(plan.W.sum())} |", flush=True)
    finally:
        improve_module.WAIT_AHEAD = default
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
