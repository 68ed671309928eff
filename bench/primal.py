"""The bundle's primal played out with queues and rounded within capacity, against the walk of every
car, as starts for the search.

Runs the stronger price iterations alone (bundle method, from the selfish plan's start prices, at
`--cap` waited steps) for `--seconds`, keeping the plans of the cuts the bundle holds
(`solver_core.lagrange.primal.CutPlans`); then, at the best prices, prints the heaviest plans' cost
and plug-steps over capacity, those plans played out with first-come-first-served queues
(`heaviest_moves`, `selfish.play_fcfs`), their rounding within capacity (`rounded_within_capacity`),
the walk of every car within capacity (`waited.capacity_walk`), and the plan the local search reaches
from each in `--search` seconds alone on one core (docs/scalable.md, "The bundle's primal, rounded
..." and "... played out with queues").

    .venv/bin/python bench/primal.py --network sioux_falls --cars 2000 --cap 24 --seconds 13 --search 2
    .venv/bin/python bench/primal.py --network irish --cars 1000 --cap 12 --seconds 4.4 --search 1.5
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from solver_core.discretise import Discretisation  # noqa: E402
from solver_core.lagrange.core import Engine, SimResult  # noqa: E402
from solver_core.lagrange.improve import evaluate, never, plan_rows  # noqa: E402
from solver_core.lagrange.kernels import warm_up  # noqa: E402
from solver_core.lagrange.primal import (  # noqa: E402
    CutPlans,
    heaviest_moves,
    heaviest_plans,
    over_capacity_cars,
    rounded_within_capacity_at,
)
from solver_core.lagrange.strong import slice_stacks, strong_prices  # noqa: E402
from solver_core.lagrange.waited import capacity_walk_at  # noqa: E402
from solver_core.scenarios import SCENARIOS  # noqa: E402
from solver_core.solvers.common import split_cars  # noqa: E402
from solver_core.solvers.scalable import init_prices_from, local_search  # noqa: E402
from solver_core.solvers.selfish import play_fcfs, start_plans  # noqa: E402


def searched(eng: Engine, start: SimResult, seconds: float) -> float:
    """The cost of the plan the solver's local search reaches from `start` in `seconds`."""
    out = local_search(eng, start, time.perf_counter() + seconds, never, last=True)
    return evaluate(eng, out.rows, np.arange(eng.n_cars)).cost


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--network", default="sioux_falls", choices=sorted(SCENARIOS))
    ap.add_argument("--cars", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cap", type=int, default=24, help="waited steps of the stronger iterations")
    ap.add_argument("--seconds", type=float, default=13.0, help="the stronger iterations' time (s)")
    ap.add_argument("--search", type=float, default=2.0, help="the local search from each start (s)")
    args = ap.parse_args(argv)
    warm_up()
    disc = Discretisation(SCENARIOS[args.network](args.cars, args.seed))
    setups, _ = split_cars(disc)
    eng = Engine(disc, setups)
    cars = np.arange(eng.n_cars)
    selfish = evaluate(eng, plan_rows(start_plans(disc, setups, {})[0]), cars)
    init_prices_from(eng, selfish)
    plans = CutPlans()
    started = time.perf_counter()
    out = strong_prices(eng, (eng.mu.copy(), eng.lam.copy()), started + args.seconds, lambda: selfish.cost,
                        cap=args.cap, cut_plans=plans)
    assert out.prices is not None
    print(f"{args.network}, {eng.n_cars} cars served, seed {args.seed}: {out.iterations} stronger iterations "
          f"in {time.perf_counter() - started:.1f} s at {args.cap} waited steps, bound {out.lower:.1f}")
    rows, share = heaviest_plans(eng.n_cars, plans)
    heavy = evaluate(eng, rows, cars)
    over = np.maximum(heavy.U - eng.S_all[:, None], 0).sum()
    print(f"heaviest plans: {heavy.cost:.1f}, {over} plug-steps over capacity, "
          f"{over_capacity_cars(eng, rows, share).size} cars taken out")
    with slice_stacks(eng, args.cap) as stacks:
        t = time.perf_counter()
        rounded = evaluate(eng, rounded_within_capacity_at(eng, stacks, out.prices, plans), cars)
        rounded_s = time.perf_counter() - t
        walk = evaluate(eng, capacity_walk_at(eng, stacks, out.prices), cars)
    moves = heaviest_moves(eng.n_cars, plans)
    assert moves is not None
    t = time.perf_counter()
    played = evaluate(eng, plan_rows(play_fcfs(eng, moves)), cars)
    played_s = time.perf_counter() - t
    print(f"{'start':<44}{'cost':>10}{f'searched {args.search:g} s':>16}")
    for name, plan in ((f"played out with queues ({played_s:.2f} s)", played),
                       (f"rounded within capacity ({rounded_s:.2f} s)", rounded),
                       ("every car walked within capacity", walk)):
        print(f"{name:<44}{plan.cost:>10.1f}{searched(eng, plan, args.search):>16.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
