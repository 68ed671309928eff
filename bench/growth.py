"""How the scalable solver's work grows with the number of cars (issue 3: no worse than linear).

At 500 cars and more the 5 s / 15 s budgets are always used up, so end-to-end wall time says nothing
about growth. This script times each part of the solver for a fixed amount of work instead, median
of `--repeats`: setup (discretisation, reachability, engine), the selfish start, one price iteration
(backward pass, dual value, best-response simulation), one stronger price iteration (the waited-steps
DP at 8 waited steps and every car's walk along it), one capacity-safe primal simulation, one sweep
of the local search over every group, and assembling the schedule. It prints a table with the time
per car of each part, and the ratio of that to the smallest load's (1.0 = linear).

    .venv/bin/python bench/growth.py --cars 250 500 1000 2000 4000
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from solver_core.discretise import Discretisation  # noqa: E402
from solver_core.lagrange.assemble import car_paths  # noqa: E402
from solver_core.lagrange.core import Engine  # noqa: E402
from solver_core.lagrange.improve import evaluate, improve, plan_rows  # noqa: E402
from solver_core.lagrange.kernels import warm_up  # noqa: E402
from solver_core.lagrange.strong import best_responses, slice_stacks  # noqa: E402
from solver_core.plan import assemble_schedule  # noqa: E402
from solver_core.scenarios import SCENARIOS  # noqa: E402
from solver_core.schedule import Status, TerminationCondition  # noqa: E402
from solver_core.solvers.common import split_cars  # noqa: E402
from solver_core.solvers.selfish import selfish_plan  # noqa: E402

PARTS = ("setup", "selfish", "price iteration", "stronger iteration", "primal simulation", "search sweep", "assembly")
#: waited steps of the timed stronger price iteration
STRONG_CAP = 8


def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def measure(network: str, n_cars: int, seed: int) -> dict[str, float]:
    """Seconds of each part for one instance."""
    p = SCENARIOS[network](n_cars, seed)
    out: dict[str, float] = {}

    def setup() -> tuple[Discretisation, list[Any], Engine]:
        disc = Discretisation(p)
        setups, _ = split_cars(disc)
        return disc, setups, Engine(disc, setups)

    out["setup"], (disc, setups, eng) = _timed(setup)
    out["selfish"], (_, start) = _timed(lambda: selfish_plan(disc, setups))
    plan = evaluate(eng, plan_rows(start), np.arange(eng.n_cars))

    def price_iteration() -> None:
        eng.backward()
        eng.sub_values()
        eng.car_values()
        eng.simulate(capacity=False)

    out["price iteration"], _ = _timed(price_iteration)
    # its slice tensors allocated beforehand, as `strong_prices` does once per solve
    with slice_stacks(eng, STRONG_CAP) as stacks:

        def stronger_iteration() -> None:
            eng.waited_values(STRONG_CAP, into=stacks)
            eng.coupling_minima()
            best_responses(eng, stacks)

        out["stronger iteration"], _ = _timed(stronger_iteration)
    eng.backward()  # the engine's own tensors again for the parts below
    out["primal simulation"], _ = _timed(lambda: eng.simulate(capacity=True, record=True))
    out["search sweep"], (searched, _) = _timed(lambda: improve(eng, plan, time.perf_counter() + 1e9, max_sweeps=1,
                                                                 batch=8))
    status = Status(TerminationCondition.TIME_LIMIT, "growth benchmark")
    out["assembly"], _ = _timed(lambda: assemble_schedule(disc, car_paths(eng, searched), [], solver="scalable",
                                                          status=status, objective=None, bound=None,
                                                          wall_seconds=0.0))
    out["served"] = float(len(setups))
    out["groups"] = float(sum(b.real for b in eng.blocks))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--network", default="irish", choices=sorted(SCENARIOS))
    ap.add_argument("--cars", nargs="+", type=int, default=[250, 500, 1000, 2000, 4000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    warm_up()  # the compiled kernels loaded once here, not inside each timed solve (as the service's worker)
    rows = []
    for n in args.cars:
        runs = [measure(args.network, n, args.seed) for _ in range(args.repeats)]
        rows.append({k: statistics.median(r[k] for r in runs) for k in runs[0]} | {"cars": n})
        print(f"  measured {n} cars", file=sys.stderr, flush=True)
    base = rows[0]
    print(f"{args.network}: seconds (median of {args.repeats}); in brackets time per served car relative to "
          f"{base['cars']} cars (1.00 = linear)")
    print(f"{'cars':>6}{'served':>8}{'groups':>8}" + "".join(f"{p:>22}" for p in PARTS))
    for r in rows:
        cells = "".join(f"{r[p]:>12.3f} [{(r[p] / r['served']) / (base[p] / base['served']):>5.2f}]  " for p in PARTS)
        print(f"{r['cars']:>6}{int(r['served']):>8}{int(r['groups']):>8}" + cells)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
