"""Coordination benchmark (issue 3): scalable vs exact vs selfish on real networks at growing load.

For each network and car count: solve time (median of `--repeats`), gap, peak memory (RSS of the
solving child process), aggregate cost and its breakdown, total waiting, max and mean station queue
(cars waiting at a station node per step), unserved cars, and the plan checker's verdict. Exact runs
only up to `--exact-max-cars` and is killed after `--exact-limit` seconds. A warm-start measurement
(state advanced one step by solver_core.rhc.advance, a few cars added) closes the run.

    .venv/bin/python bench/scale.py                       # Irish, all loads
    .venv/bin/python bench/scale.py --networks irish sioux_falls --cars 10 100 1000 --repeats 3

Writes bench/out/scale.csv and bench/out/scale.png and prints a table.
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.ticks import next_tick  # noqa: E402
from solver_core.check import check_schedule  # noqa: E402
from solver_core.deadline import DeadlineExceeded, call_with_deadline  # noqa: E402
from solver_core.lagrange.kernels import warm_up  # noqa: E402
from solver_core.problem import Problem  # noqa: E402
from solver_core.scenarios import SCENARIOS  # noqa: E402
from solver_core.schedule import COST_TERMS, Mode, Schedule  # noqa: E402
from solver_core.solvers.registry import get_solver  # noqa: E402

OUT = ROOT / "bench" / "out"


def _queues(problem: Problem, s: Schedule) -> tuple[int, float, int]:
    """(max cars waiting at one station in one step, mean over station-steps, total waiting car-steps)."""
    stations = {n.id for n in problem.network.nodes if n.station is not None}
    H = s.horizon
    q: dict[tuple[str, int], int] = {}
    total = 0
    for p in s.cars:
        for st in p.timeline:
            if st.mode is Mode.WAITING:
                total += 1
                if st.node in stations:
                    q[(st.node, st.k)] = q.get((st.node, st.k), 0) + 1
    cells = max(1, len(stations) * H)
    return (max(q.values(), default=0), sum(q.values()) / cells, total)


def _run_one(solver: str, problem: Problem, time_limit: float) -> dict[str, Any]:
    """Solve in this process (a forked child) and summarise; peak RSS in MB of this child or of the
    process it forked (the scalable solver's local search), the larger."""
    t0 = time.perf_counter()
    opts: dict[str, Any] = {"hard_deadline": False} if solver.startswith("exact") else {}
    s = get_solver(solver)(problem, time_limit=time_limit, **opts)  # this child is killed by `run` on overrun
    wall = time.perf_counter() - t0
    viol = check_schedule(problem, s) if s.cars else []
    mx, mean_q, waits = _queues(problem, s)
    rss = max(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024.0
    row = dict(wall=wall, objective=s.objective, bound=s.bound, gap=s.gap, status=s.status.termination.value,
               unserved=len(s.unserved), violations=len(viol), max_queue=mx, mean_queue=mean_q,
               waiting_steps=waits, peak_mb=rss, notes=" | ".join(s.notes[-2:]))
    for t in COST_TERMS:
        row[t] = getattr(s.costs, t)
    return row


def run(solver: str, problem: Problem, time_limit: float, repeats: int, hard: float) -> dict[str, Any]:
    rows = []
    for _ in range(repeats):
        try:
            rows.append(call_with_deadline(lambda: _run_one(solver, problem, time_limit), hard))
        except (DeadlineExceeded, RuntimeError) as exc:
            return dict(status=f"failed: {str(exc).splitlines()[0][:60]}", wall=float("nan"))
    # the run of the median gap stands for the others (its cost, bound and queues agree with each other)
    by_gap = sorted(rows, key=lambda r: -1.0 if r["gap"] is None else r["gap"])
    out = dict(by_gap[(len(by_gap) - 1) // 2])
    out["wall"] = statistics.median(r["wall"] for r in rows)
    out["wall_all"] = ";".join(f"{r['wall']:.2f}" for r in rows)
    return out


def warm_measure(network: str, n_cars: int, seed: int, time_limit: float, repeats: int) -> dict[str, Any]:
    """Cold vs warm solve of the next tick (advanced one step, 2 % more cars): the cold solve runs its
    budget; the warm one stops as soon as it certifies the cold solve's gap (time to equal quality)."""
    from solver_core.solvers.scalable import solve_scalable, solve_scalable_state

    gen = SCENARIOS[network]
    p0 = gen(n_cars, seed)
    s0, ws = solve_scalable_state(p0, time_limit=time_limit)
    p1 = next_tick(gen, p0, s0, n_cars, seed)
    cold, warm = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        sc = solve_scalable(p1, time_limit=time_limit)
        cold.append((time.perf_counter() - t, sc.gap))
        t = time.perf_counter()
        sw = solve_scalable(p1, time_limit=time_limit, warm_start=ws.shifted(1), target_gap=sc.gap)
        warm.append((time.perf_counter() - t, sw.gap))
    ok = not check_schedule(p1, sw) and not check_schedule(p1, sc)
    tc = statistics.median(x[0] for x in cold)
    tw = statistics.median(x[0] for x in warm)
    return dict(network=network, cars=len(p1.cars), cold_s=tc, warm_s=tw, ratio=tw / tc, cold_gap=cold[-1][1],
                warm_gap=warm[-1][1], valid=ok)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--networks", nargs="+", default=["irish"], choices=sorted(SCENARIOS))
    ap.add_argument("--cars", nargs="+", type=int, default=[10, 100, 500, 1000, 2000])
    ap.add_argument("--solvers", nargs="+", default=["scalable", "selfish", "selfish-cheapest", "exact"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--time-limit", type=float, default=15.0, help="scalable/selfish budget per solve (s)")
    ap.add_argument("--time-limits", nargs="+", type=float, default=None,
                    help="budget per entry of --cars (overrides --time-limit), e.g. 5 5 5 5 15")
    ap.add_argument("--exact-limit", type=float, default=120.0)
    ap.add_argument("--exact-max-cars", type=int, default=10)
    ap.add_argument("--warm", action="store_true", help="also measure the warm-started re-solve")
    ap.add_argument("--warm-cars", type=int, default=1000)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    warm_up()  # the compiled kernels loaded once here, not inside each timed solve (as the service's worker)
    # the solvers' modules imported here too, as the service's worker does once: each forked solve had
    # timed importing the scalable one (0.8 s)
    for solver in args.solvers:
        get_solver(solver)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(net, n, solver) for net in args.networks for n in args.cars for solver in args.solvers
            if not (solver == "exact" and n > args.exact_max_cars)]
    rows: list[dict[str, Any]] = []
    budget = dict(zip(args.cars, args.time_limits or [args.time_limit] * len(args.cars), strict=True))
    for net, n, solver in tqdm(jobs, desc="bench", unit="solve"):
        p = SCENARIOS[net](n, args.seed)
        limit = args.exact_limit if solver == "exact" else budget[n]
        reps = 1 if solver == "exact" else args.repeats
        r = run(solver, p, limit, reps, limit + 60.0)
        rows.append(dict(network=net, cars=n, solver=solver, **r))
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("network", "cars", "solver"), k))
    with open(out / "scale.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    _print_table(rows)
    _plot(rows, out / "scale.png")
    if args.warm:
        for net in args.networks:
            r = warm_measure(net, args.warm_cars, args.seed, budget.get(args.warm_cars, args.time_limit),
                             args.repeats)
            print(f"\nwarm start ({net}, {r['cars']} cars, next tick): cold {r['cold_s']:.2f} s (gap "
                  f"{r['cold_gap']:.2%}), warm {r['warm_s']:.2f} s (gap {r['warm_gap']:.2%}), ratio "
                  f"{r['ratio']:.2f}, plans valid: {r['valid']}")
    print(f"\nwrote {out / 'scale.csv'} and {out / 'scale.png'}")
    return 0


def _fmt(v: Any, spec: str) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return format(v, spec)


def _print_table(rows: list[dict[str, Any]]) -> None:
    head = (f"{'network':<14}{'cars':>6} {'solver':<17}{'time s':>8}{'gap':>8}{'cost':>11}{'waiting':>9}"
            f"{'congest':>9}{'wait st':>8}{'maxQ':>5}{'meanQ':>7}{'unsrv':>6}{'MB':>7}{'viol':>5}"
            "  vs selfish (fastest) / (cheapest)")
    print(head)
    print("-" * len(head))

    def base_of(solver: str) -> dict[tuple[str, int], float | None]:
        return {(r["network"], r["cars"]): r.get("objective") for r in rows if r["solver"] == solver}

    bases = (base_of("selfish"), base_of("selfish-cheapest"))
    for r in rows:
        obj = r.get("objective")
        vs = " / ".join("-" if not (b.get((r["network"], r["cars"])) and obj)
                        else f"{(obj - b[(r['network'], r['cars'])]) / b[(r['network'], r['cars'])]:+.2%}"
                        for b in bases)
        print(f"{r['network']:<14}{r['cars']:>6} {r['solver']:<17}{_fmt(r.get('wall'), '.2f'):>8}"
              f"{_fmt(r.get('gap'), '.2%'):>8}{_fmt(obj, '.1f'):>11}{_fmt(r.get('waiting'), '.1f'):>9}"
              f"{_fmt(r.get('congestion'), '.1f'):>9}{_fmt(r.get('waiting_steps'), 'd'):>8}"
              f"{_fmt(r.get('max_queue'), 'd'):>5}{_fmt(r.get('mean_queue'), '.3f'):>7}"
              f"{_fmt(r.get('unserved'), 'd'):>6}{_fmt(r.get('peak_mb'), '.0f'):>7}{_fmt(r.get('violations'), 'd'):>5}"
              f"  {vs}  {r.get('status', '')}")


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib.pyplot as plt

    nets = sorted({r["network"] for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for net in nets:
        for solver, style in (("scalable", "-o"), ("selfish", "--s"), ("selfish-cheapest", "-.x"), ("exact", ":^")):
            rs = sorted((r for r in rows if r["network"] == net and r["solver"] == solver and r.get("objective")),
                        key=lambda r: r["cars"])
            if not rs:
                continue
            x = [r["cars"] for r in rs]
            axes[0].plot(x, [r["wall"] for r in rs], style, label=f"{net} {solver}")
            axes[1].plot(x, [r["objective"] / r["cars"] for r in rs], style, label=f"{net} {solver}")
    axes[0].set(xscale="log", yscale="log", xlabel="cars", ylabel="solve time (s, median)", title="time")
    axes[1].set(xscale="log", xlabel="cars", ylabel="aggregate cost per car ($)", title="cost")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
