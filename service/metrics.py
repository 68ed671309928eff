"""Prometheus metrics, one registry per app (several apps can live in one test process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram


class Metrics:
    def __init__(self) -> None:
        r = self.registry = CollectorRegistry()
        self.solve_seconds = Histogram("evsched_solve_duration_seconds", "wall time of each loop solve",
                                       buckets=(0.1, 0.25, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300), registry=r)
        self.ticks = Counter("evsched_ticks_total", "loop ticks by outcome", ["status"], registry=r)
        self.solver_status = Counter("evsched_solver_status_total", "solver terminations", ["termination"],
                                     registry=r)
        self.stale = Counter("evsched_stale_plans_total", "ticks that fell back to the shifted previous plan",
                             registry=r)
        self.lag = Gauge("evsched_loop_lag_seconds", "how late the last tick started against its schedule",
                         registry=r)
        self.cars = Gauge("evsched_cars", "cars in the store by state", ["state"], registry=r)
        self.plan_version = Gauge("evsched_plan_version", "latest published plan version", registry=r)
        self.leader = Gauge("evsched_loop_leader", "1 when this process runs the loop", registry=r)
        self.step = Gauge("evsched_clock_step", "simulated step of the loop clock", registry=r)
        self.invalid_cars = Counter("evsched_invalid_cars_total", "active cars a tick left out because their "
                                    "state is invalid on the current network", registry=r)
        self.oneshot = Counter("evsched_oneshot_solves_total", "POST /v1/solve calls by outcome", ["outcome"],
                               registry=r)
