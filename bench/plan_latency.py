"""GET /v1/cars/{id}/plan latency on loopback while the loop solves a 200-car problem.

Starts a real uvicorn process (manual clock, SQLite in a temp folder), submits the cars, runs one
tick so every car has a plan, then starts a second tick (the solve runs in the worker process)
and measures plan reads from one client until that tick is done. Bounded: --max-seconds.

    .venv/bin/python bench/plan_latency.py [--cars 200] [--budget 20] [--max-seconds 90]
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cars", type=int, default=200)
    ap.add_argument("--budget", type=float, default=20.0, help="solver time budget per tick, s")
    ap.add_argument("--horizon", type=int, default=24)
    ap.add_argument("--max-seconds", type=float, default=90.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="evsched-bench-"))
    port = _port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("EVSCHED_")}
    env.update(EVSCHED_DATABASE_URL=f"sqlite:///{tmp}/bench.sqlite3", EVSCHED_CLOCK="manual",
               EVSCHED_HORIZON=str(args.horizon), EVSCHED_TIME_BUDGET_S=str(args.budget),
               EVSCHED_MAX_CARS=str(max(5000, args.cars)), PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "uvicorn", "service.app:create_app", "--factory", "--host",
                             "127.0.0.1", "--port", str(port), "--log-level", "warning"], cwd=tmp, env=env,
                            stdout=open(tmp / "server.log", "wb"), stderr=subprocess.STDOUT,  # noqa: SIM115
                            start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=base, timeout=120) as c:
            t0 = time.monotonic()
            while True:
                try:
                    if c.get("/readyz").json().get("leader"):
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() - t0 > 60:
                    raise SystemExit("server not ready in 60 s")
                time.sleep(0.2)
            rng = random.Random(1)
            nodes = [n["id"] for n in c.get("/v1/network").json()["nodes"]]
            ids = []
            for i in range(args.cars):
                o, d = rng.sample(nodes, 2)
                r = c.post("/v1/cars", json={"id": f"b{i:04d}", "origin": o, "destination": d,
                                             "energy_kwh": round(rng.uniform(20, 60), 1),
                                             "earliest_departure_min": rng.choice([0, 5, 10, 20, 30])})
                r.raise_for_status()
                ids.append(f"b{i:04d}")
            first = c.post("/v1/rhc/tick").json()
            result: dict[str, object] = {}

            def tick() -> None:
                with httpx.Client(base_url=base, timeout=300) as c2:
                    result.update(c2.post("/v1/rhc/tick").json())

            th = threading.Thread(target=tick)
            lat: list[float] = []
            th.start()
            t_start = time.monotonic()
            while (th.is_alive() or len(lat) < 200) and time.monotonic() - t_start < args.max_seconds:
                car = rng.choice(ids)
                t = time.perf_counter()
                r = c.get(f"/v1/cars/{car}/plan")
                lat.append((time.perf_counter() - t) * 1000)
                assert r.status_code == 200
            during = time.monotonic() - t_start
            th.join(args.max_seconds)
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
    lat.sort()

    def q(p: float) -> float:
        return lat[min(len(lat) - 1, int(p * len(lat)))]

    print(f"\nGET /v1/cars/{{id}}/plan on loopback while the loop solves {args.cars} cars "
          f"(horizon {args.horizon}, budget {args.budget:g} s)")
    print(f"first tick: {first.get('termination')} in {first.get('solve_seconds', 0):.2f} s solve; "
          f"measured tick: {result.get('termination')} in {float(result.get('solve_seconds', 0) or 0):.2f} s solve, "
          f"status {result.get('status')}")
    print(f"{'requests':>9} {'window s':>9} {'p50 ms':>8} {'p90 ms':>8} {'p99 ms':>8} {'max ms':>8} {'mean ms':>8}")
    print(f"{len(lat):>9} {during:>9.1f} {q(0.5):>8.2f} {q(0.9):>8.2f} {q(0.99):>8.2f} {lat[-1]:>8.2f} "
          f"{statistics.fmean(lat):>8.2f}")


if __name__ == "__main__":
    main()
