"""How far is a budgeted scalable plan from the best bound this relaxation can give? (issue 3)

Solves with `scalable` under the budget, then goes on from where it stopped: column generation
(`solver_core.lagrange.colgen`) from its prices and plan, for up to `--seconds`, until no car has a
plan of negative reduced cost (the master LP's value is then the Dantzig-Wolfe bound: the best any
price vector of this relaxation certifies); then the best choice of one generated plan per car
(a MIP over the held plans, `--integer-seconds`). Prints what the budgeted solve stated and what the
long run certifies for it.

    .venv/bin/python bench/certify.py --network irish --cars 1000 --time-limit 5 --seconds 1200
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from solver_core.check import check_schedule  # noqa: E402
from solver_core.lagrange.assemble import car_paths  # noqa: E402
from solver_core.lagrange.colgen import refine_bound  # noqa: E402
from solver_core.lagrange.improve import evaluate  # noqa: E402
from solver_core.lagrange.kernels import warm_up  # noqa: E402
from solver_core.plan import assemble_schedule  # noqa: E402
from solver_core.scenarios import SCENARIOS  # noqa: E402
from solver_core.schedule import Status, TerminationCondition  # noqa: E402
from solver_core.solvers.common import split_cars  # noqa: E402
from solver_core.solvers.scalable import engine_from_state, solve_scalable_state  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--network", default="irish", choices=sorted(SCENARIOS))
    ap.add_argument("--cars", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--time-limit", type=float, default=5.0, help="the budgeted solve (s)")
    ap.add_argument("--seconds", type=float, default=1200.0, help="column generation afterwards (s)")
    ap.add_argument("--integer-seconds", type=float, default=300.0, help="then the MIP over the plans (s)")
    ap.add_argument("--wait-cap", type=int, default=8, help="waited steps priced exactly by the pricing DP")
    args = ap.parse_args(argv)
    warm_up()  # the compiled kernels loaded once here, not inside each timed solve (as the service's worker)
    p = SCENARIOS[args.network](args.cars, args.seed)
    sched, state = solve_scalable_state(p, time_limit=args.time_limit)
    assert sched.objective is not None and sched.bound is not None and not check_schedule(p, sched)
    eng, rows = engine_from_state(p, state)
    replayed = evaluate(eng, rows, np.arange(eng.n_cars)).cost
    t = time.perf_counter()
    cg = refine_bound(eng, [rows], (eng.mu.copy(), eng.lam.copy()), t + args.seconds + args.integer_seconds,
                      cap=args.wait_cap, integer_seconds=args.integer_seconds)
    wall = time.perf_counter() - t
    chosen = evaluate(eng, cg.plan, np.arange(eng.n_cars)) if cg.plan is not None else None
    within = False
    if chosen is not None:  # as a schedule, through the plan checker
        _, unserved = split_cars(eng.disc)
        s = assemble_schedule(eng.disc, car_paths(eng, chosen), unserved, solver="certify",
                              status=Status(TerminationCondition.FEASIBLE, "best choice of generated plans"),
                              objective=None, bound=cg.lower, wall_seconds=0.0, notes=[])
        within = not check_schedule(p, s) and abs((s.objective or 0.0) - chosen.cost) <= 1e-6 * chosen.cost
    best_plan = min(sched.objective, chosen.cost if within and chosen is not None else np.inf)
    print(f"{args.network}, {eng.n_cars} cars served, seed {args.seed}")
    print(f"budgeted solve ({args.time_limit:g} s): plan {sched.objective:.2f}, bound {sched.bound:.2f}, "
          f"stated gap {sched.gap:.2%} (plan replayed: {replayed:.2f})")
    print(f"column generation ({wall:.0f} s, {cg.iterations} iterations, {cg.columns} plans, "
          f"{'converged' if cg.converged else 'stalled: raise --wait-cap' if cg.stalled else 'not converged'}): "
          f"master LP {cg.lp_value:.2f}, bound {cg.lower:.2f}")
    if chosen is not None:
        print(f"best choice of the generated plans: {chosen.cost:.2f} (passes the plan checker: {within})")
    print(f"gap of the budgeted plan against the long bound: {(sched.objective - cg.lower) / sched.objective:.2%}; "
          f"of the best plan found: {(best_plan - cg.lower) / best_plan:.2%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
