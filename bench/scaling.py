"""The paper's Fig. comp_complexity done again: solve time against the horizon Hp (5-node case,
2 cars) and against the number of cars (Hp = 20), for the paper's big-M model (`mld`) and the
default exact solver. Prints a table, writes bench/out/scaling.csv and bench/out/scaling.png.

    .venv/bin/python bench/scaling.py                 # full run (mld time-outs make it long)
    .venv/bin/python bench/scaling.py --repeats 1 --time-limit 20 --horizons 10 15 20 96

Once a solver times out at some size it is not run at larger sizes of the same sweep (reported
as "skip": a larger instance of the same family is at least as hard for it).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import statistics
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from solver_core.loaders.json_format import load_problem_json
from solver_core.problem import Problem
from solver_core.scenarios import with_cars
from solver_core.solvers.registry import get_solver

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "solver_core" / "data" / "example.json"


def run_one(problem: Problem, solver: str, time_limit: float) -> tuple[float, str, float | None, float | None]:
    t0 = time.perf_counter()
    s = get_solver(solver)(problem, time_limit=time_limit)
    return time.perf_counter() - t0, s.status.termination.value, s.objective, s.gap


def sweep(label: str, problems: list[tuple[int, Problem]], solvers: list[str], repeats: int,
          time_limit: float) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for solver in solvers:
        timed_out = False
        for size, prob in problems:
            if timed_out:
                rows.append(dict(sweep=label, size=size, solver=solver, median_s=None, status="skip",
                                 objective=None, gap=None))
                continue
            runs = [run_one(prob, solver, time_limit) for _ in range(repeats)]
            med = statistics.median(r[0] for r in runs)
            status, obj, gap = runs[-1][1], runs[-1][2], runs[-1][3]
            rows.append(dict(sweep=label, size=size, solver=solver, median_s=med, status=status, objective=obj,
                             gap=gap))
            print(f"  {label}={size:<4} {solver:<8} {med:8.3f} s  {status:<11} obj {obj}  gap {gap}", flush=True)
            if status != "optimal":
                timed_out = True
    return rows


def table(rows: list[dict[str, object]]) -> str:
    out = [f"{'sweep':<6} {'size':>5} {'solver':<8} {'median s':>10} {'status':<11} {'objective':>11} {'gap':>9}"]
    for r in rows:
        med = "-" if r["median_s"] is None else f"{r['median_s']:.3f}"
        obj = "-" if r["objective"] is None else f"{r['objective']:.3f}"
        gap = "-" if r["gap"] is None else f"{r['gap']:.1e}"
        out.append(f"{r['sweep']:<6} {r['size']:>5} {r['solver']:<8} {med:>10} {r['status']:<11} {obj:>11} {gap:>9}")
    return "\n".join(out)


def plot(rows: list[dict[str, object]], path: Path, time_limit: float) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, label, xlabel in ((axes[0], "Hp", "prediction horizon Hp (steps)"), (axes[1], "cars", "cars (Hp = 20)")):
        for solver in sorted({str(r["solver"]) for r in rows}):
            pts = [(r["size"], r["median_s"]) for r in rows if r["sweep"] == label and r["solver"] == solver
                   and r["median_s"] is not None]
            if pts:
                xs, ys = zip(*pts, strict=True)
                ax.plot(xs, ys, marker="o", label=solver)
        ax.axhline(time_limit, color="grey", linestyle=":", label="time limit")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("solve time (s, median)")
        ax.legend()
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("5-node network: solve time, paper's big-M model vs time-node-energy MILP")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizons", type=int, nargs="+", default=[10, 15, 20, 30, 40, 60, 96])
    ap.add_argument("--cars", type=int, nargs="+", default=[2, 5, 10, 20])
    ap.add_argument("--solvers", nargs="+", default=["exact", "mld"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    base = load_problem_json(EXAMPLE)
    print("solve time against Hp (2 cars):")
    rows = sweep("Hp", [(h, dataclasses.replace(base, horizon=h)) for h in args.horizons], args.solvers,
                 args.repeats, args.time_limit)
    print("solve time against cars (Hp = 20):")
    rows += sweep("cars", [(n, dataclasses.replace(with_cars(base, n), horizon=20)) for n in args.cars],
                  args.solvers, args.repeats, args.time_limit)
    print()
    print(table(rows))
    with (args.out / "scaling.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plot(rows, args.out / "scaling.png", args.time_limit)
    print(f"\nwrote {args.out / 'scaling.csv'} and {args.out / 'scaling.png'}")


if __name__ == "__main__":
    main()
