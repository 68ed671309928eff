"""The warm start's bound at the previous tick's prices, by the waited steps priced exactly (issue 3).

For each network and seed: a cold `scalable` solve of tick 0 under the budget, the next tick (one
step on, 2 % more cars: `bench/ticks.py`), and the lower bound at tick 0's prices (shifted one step)
with waiting exact to each of `--caps` waited steps (`colgen.waited_lower`, the DP a warm solve runs
before it searches), with the seconds each took, and the incumbent's longest wait (the solver takes 4
above it, up to 24, where that DP fits a tenth of the time left: `scalable._warm_cap`). Prints a
table.

    .venv/bin/python bench/warm_bound.py --networks irish sioux_falls chicago_sketch --seeds 1 2 3
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.ticks import next_tick  # noqa: E402
from solver_core.lagrange.colgen import waited_lower  # noqa: E402
from solver_core.lagrange.improve import evaluate  # noqa: E402
from solver_core.lagrange.kernels import warm_up  # noqa: E402
from solver_core.scenarios import SCENARIOS  # noqa: E402
from solver_core.solvers.scalable import engine_from_state, solve_scalable_state  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--networks", nargs="+", default=["irish"], choices=sorted(SCENARIOS))
    ap.add_argument("--cars", type=int, default=1000)
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--time-limit", type=float, default=5.0, help="budget of tick 0's cold solve (s)")
    ap.add_argument("--caps", nargs="+", type=int, default=[4, 8, 12, 16, 24])
    args = ap.parse_args(argv)
    warm_up()
    print("| network | seed | tick 0: plan / bound | next tick's longest wait | "
          + " | ".join(f"{c} waited steps" for c in args.caps) + " |")
    print("|---|---|---|---|" + "---|" * len(args.caps))
    for network in args.networks:
        gen = SCENARIOS[network]
        for seed in args.seeds:
            p0 = gen(args.cars, seed)
            s0, state = solve_scalable_state(p0, time_limit=args.time_limit)
            eng, rows = engine_from_state(next_tick(gen, p0, s0, args.cars, seed), state.shifted(1))
            longest = int((eng.w0 + evaluate(eng, rows, np.arange(eng.n_cars)).W).max(initial=0))
            cells = []
            for cap in args.caps:
                started = time.perf_counter()
                lower = waited_lower(eng, cap)
                cells.append(f"{lower:.0f} ({time.perf_counter() - started:.2f} s)")
            head = f"| {network} | {seed} | {s0.objective:.0f} / {s0.bound:.0f} | {longest} | "
            print(head + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
