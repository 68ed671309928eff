"""The plant for closed-loop runs: cars follow their committed plans, with optional disturbances.

Without disturbances the plant is `rhc.advance_detailed` (cars do exactly what the plan says).
With them, a car that drives during a committed step may be delayed (it stays where it was for
that step) or use more or less energy than planned (Gaussian noise, kWh per driving step). The
controller then sees the perturbed state at its next solve, as it would see telemetry.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from solver_core.problem import CarState, Position, Problem
from solver_core.rhc import Advanced, Arrival, advance_detailed, check
from solver_core.schedule import Mode, Schedule


@dataclass(frozen=True)
class Disturbances:
    """`energy_noise_kwh`: std-dev of the energy error per driving step; `delay_probability`: chance
    that a driving car makes no progress during a step; `seed` for reproducible runs."""

    energy_noise_kwh: float = 0.0
    delay_probability: float = 0.0
    seed: int = 0


def plant_step(problem: Problem, schedule: Schedule, disturbances: Disturbances | None = None,
               rng: random.Random | None = None, steps: int = 1) -> Advanced:
    """Apply `steps` committed steps of `schedule` to `problem` as the real cars would."""
    adv = advance_detailed(problem, schedule, steps)
    d = disturbances or Disturbances()
    if d.energy_noise_kwh <= 0 and d.delay_probability <= 0:
        return adv
    rng = rng or random.Random(d.seed)
    before = {c.id: c for c in problem.cars}
    arrived = {a.car_id: a for a in adv.arrived}
    cars = []
    for car in problem.cars:
        plan = schedule.plan_of(car.id)
        drove = plan is not None and any(st.mode is Mode.DRIVING for st in plan.timeline[:steps])
        if not drove:
            nxt = next((c for c in adv.problem.cars if c.id == car.id), None)
            if nxt is not None:
                cars.append(nxt)
            continue
        if d.delay_probability > 0 and rng.random() < d.delay_probability:
            # delayed: no progress this tick, plan unchanged otherwise
            arrived.pop(car.id, None)
            adv.states[car.id] = car.state
            cars.append(replace(before[car.id], earliest_departure_min=0.0))
            continue
        if car.id in arrived:
            continue
        nxt = next(c for c in adv.problem.cars if c.id == car.id)
        st = nxt.state
        if d.energy_noise_kwh > 0:
            noise = rng.gauss(0.0, d.energy_noise_kwh)
            energy = min(max(0.0, st.energy_kwh + noise), car.vehicle.capacity_kwh)
            st = CarState(st.position, energy, st.node, st.edge, st.progress_km)
            adv.states[car.id] = st
        cars.append(replace(nxt, state=st))
    adv.arrived = list(arrived.values())
    adv.problem = replace(adv.problem, cars=tuple(cars))
    return adv


@dataclass
class ClosedLoopRun:
    """History of a closed-loop run."""

    ticks: int = 0
    stale_ticks: int = 0
    arrivals: list[Arrival] = field(default_factory=list)
    violations: list[str] = field(default_factory=list)
    schedules: list[Schedule] = field(default_factory=list)
    remaining: list[str] = field(default_factory=list)


def closed_loop(problem: Problem, solve_fn: Callable[[Problem], Schedule], *, max_ticks: int = 100,
                disturbances: Disturbances | None = None, keep_schedules: bool = False) -> ClosedLoopRun:
    """Solve, check, commit one step through the plant, repeat until every car arrived (or max_ticks).

    Arrival steps are counted from the first tick's step 0.
    """
    rng = random.Random((disturbances or Disturbances()).seed)
    run = ClosedLoopRun()
    current = problem
    for t in range(max_ticks):
        if not current.cars:
            break
        sched = solve_fn(current)
        bad = check(current, sched)
        run.violations += [f"tick {t}: {v}" for v in bad]
        if keep_schedules:
            run.schedules.append(sched)
        adv = plant_step(current, sched, disturbances, rng)
        run.arrivals += [replace(a, step=a.step + t) for a in adv.arrived]
        current = adv.problem
        run.ticks += 1
    run.remaining = [c.id for c in current.cars]
    return run


__all__ = ["ClosedLoopRun", "Disturbances", "Position", "closed_loop", "plant_step"]
