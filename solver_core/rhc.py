"""Receding-horizon control: commit the first steps of a schedule and advance the snapshot.

`advance(problem, schedule, steps)` is the pure state update the loop (and the closed-loop
simulator) applies after each solve; `RecedingHorizonController` wraps one full tick: solve with a
time budget, check, fall back to the previous plan shifted by the steps committed from it (marked
stale) when the solve fails, commit, advance. Nothing here imports `service`.

Energy on an edge. The model books an edge's consumption on arrival at its head and a re-solve
of a car observed part-way along an edge charges it ceil(remaining_km * consumption / q) levels
(docs/model.md). A car committed mid-edge therefore gets the energy that makes the re-solve
reproduce the plan's arrival level exactly: q * (arrival_level + ceil(remaining levels)). This is
never more than the energy it left the tail node with, and the committed trajectory arrives with
exactly the energy the plan promised (the display value `TimelineStep.energy_kwh`, interpolated,
can round differently and is not used for that reason).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from solver_core.check import check_schedule
from solver_core.costs import CostWeights
from solver_core.discretise import ceil_div, floor_div
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.schedule import (
    CarPlan,
    ChargingSlot,
    CostBreakdown,
    Mode,
    RouteStop,
    Schedule,
    StationOccupancy,
    Status,
    TerminationCondition,
    TimelineStep,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Arrival:
    """A car that reached its destination while the committed steps were applied."""

    car_id: str
    step: int  # step (counted from the problem's step 0) at which it arrived
    energy_kwh: float
    node: str


@dataclass
class Advanced:
    """Result of committing steps: the next snapshot (arrived cars dropped) and what happened."""

    problem: Problem
    arrived: list[Arrival] = field(default_factory=list)
    states: dict[str, CarState] = field(default_factory=dict)  # new state of each remaining car
    waited: dict[str, int] = field(default_factory=dict)  # waiting steps done in the committed part
    unplanned: list[str] = field(default_factory=list)  # cars with no plan: held where they were


def _state_at(problem: Problem, car: Car, plan: CarPlan, steps: int) -> CarState:
    """The car's state after `steps` steps of its plan (0 < steps <= horizon)."""
    net = problem.network
    q = problem.energy_step_kwh
    H = len(plan.timeline)
    if steps < H:
        st = plan.timeline[steps]
        if st.mode is Mode.DRIVING:
            assert st.edge is not None
            edge = net.edges[net.edge_index[tuple(st.edge)]]
            if st.progress_km <= 1e-9:
                # About to leave the tail: at the node, the next solve decides again.
                return CarState(Position.AT_NODE, _level_kwh(plan.timeline, steps, q), node=edge.tail)
            rem_km = edge.length_km - st.progress_km
            arrival_level = _arrival_level_on_edge(plan, steps, q)
            rem_levels = ceil_div(rem_km * car.vehicle.consumption_kwh_per_km, q)
            energy = min(q * (arrival_level + rem_levels), car.vehicle.capacity_kwh)
            return CarState(Position.ON_EDGE, energy, edge=(edge.tail, edge.head), progress_km=st.progress_km)
        node = st.node
        assert node is not None
        if st.mode is Mode.CHARGING:
            return CarState(Position.CHARGING, st.energy_kwh, node=node)
        return CarState(Position.AT_NODE, st.energy_kwh, node=node)
    # steps == H: the plan's final state.
    if plan.final_edge is not None:
        edge = net.edges[net.edge_index[tuple(plan.final_edge)]]
        last = plan.timeline[-1]
        p_last = last.progress_km if last.edge is not None and tuple(last.edge) == tuple(plan.final_edge) else 0.0
        # the remaining steps of a drive are uniform: one more step covers 1/(remaining+1) of the rest
        progress = p_last + (edge.length_km - p_last) / (plan.final_remaining_steps + 1)
        progress = min(progress, edge.length_km * (1 - 1e-9))
        rem_km = edge.length_km - progress
        rem_levels = ceil_div(rem_km * car.vehicle.consumption_kwh_per_km, q)
        arrival_level = floor_div(plan.final_energy_kwh, q)
        energy = min(q * (arrival_level + rem_levels), car.vehicle.capacity_kwh)
        return CarState(Position.ON_EDGE, energy, edge=(edge.tail, edge.head), progress_km=progress)
    node = plan.final_node or (plan.route[-1].node if plan.route else car.state.node)
    last = plan.timeline[-1]
    if last.mode is Mode.DRIVING and last.edge is not None:
        node = last.edge[1]
    return CarState(Position.AT_NODE, plan.final_energy_kwh, node=node)


def _level_kwh(timeline: list[TimelineStep], k: int, q: float) -> float:
    """Energy at the start of step k as a whole number of levels."""
    return q * floor_div(timeline[k].energy_kwh, q)


def _arrival_level_on_edge(plan: CarPlan, k: int, q: float) -> int:
    """The level the plan has when the drive containing step k reaches its head node."""
    tl = plan.timeline
    edge = tl[k].edge
    j = k + 1
    while j < len(tl) and tl[j].mode is Mode.DRIVING and tl[j].edge == edge and tl[j].progress_km > 1e-9:
        j += 1
    if j < len(tl):
        return floor_div(tl[j].energy_kwh, q)
    return floor_div(plan.final_energy_kwh, q)


def advance_detailed(problem: Problem, schedule: Schedule, steps: int = 1) -> Advanced:
    """Commit the first `steps` steps of every car's plan; see `advance`."""
    if steps < 0:
        raise ValueError("steps must be >= 0")
    if steps > schedule.horizon:
        raise ValueError(f"cannot commit {steps} steps of a {schedule.horizon}-step plan")
    ts = problem.step_minutes
    out = Advanced(problem=problem)
    cars: list[Car] = []
    for car in problem.cars:
        plan = schedule.plan_of(car.id)
        if plan is None or not plan.timeline or steps == 0:
            if plan is None and steps:
                out.unplanned.append(car.id)
            dep = max(0.0, car.earliest_departure_min - steps * ts) if car.state.position is not Position.ON_EDGE \
                else 0.0
            cars.append(replace(car, earliest_departure_min=dep))
            continue
        if plan.arrived and plan.arrival_step is not None and plan.arrival_step <= steps:
            node = plan.final_node or car.destination
            out.arrived.append(Arrival(car.id, plan.arrival_step, float(plan.arrival_energy_kwh or 0.0), node))
            continue
        waited = sum(1 for st in plan.timeline[:steps] if st.mode is Mode.WAITING)
        state = _state_at(problem, car, plan, steps)
        dep = 0.0
        if state.position is not Position.ON_EDGE:
            pending = sum(1 for st in plan.timeline[:steps] if st.mode is Mode.PENDING)
            dep = max(0.0, car.earliest_departure_min - steps * ts) if pending == steps else 0.0
        out.states[car.id] = state
        out.waited[car.id] = waited
        cars.append(replace(car, state=state, waited_steps=car.waited_steps + waited, earliest_departure_min=dep))
    hours = problem.start_hour + steps * problem.step_hours
    out.problem = replace(problem, cars=tuple(cars), start_hour=math.fmod(hours, 24.0))
    return out


def advance(problem: Problem, schedule: Schedule, steps: int = 1) -> Problem:
    """The snapshot after committing the first `steps` steps of each car's plan.

    Each planned car gets its state from its plan's timeline at step `steps` (at a node, plugged
    in, or on an edge with `progress_km`), its waiting steps are accumulated into `waited_steps`,
    its earliest departure moves `steps` steps closer; cars that arrived are removed (use
    `advance_detailed` for the list of arrivals); cars without a plan (unserved) stay where they
    are. `start_hour` moves on by `steps` steps (wrapping at midnight).
    """
    return advance_detailed(problem, schedule, steps).problem


def reprice_stale(schedule: Schedule, keep: set[str] | None = None,
                  weights: CostWeights | None = None) -> Schedule:
    """A stale plan restricted to the cars in `keep` (all when None), with its summary made consistent.

    Station occupancy is recounted from the kept cars' timelines, `costs` is the sum of the kept
    cars' (previous) costs plus the station term of the recounted occupancy (with `weights`, else
    the defaults), and `objective` is None: no solver optimised this plan.
    """
    cars = [p for p in schedule.cars if keep is None or p.car_id in keep]
    w = weights or CostWeights()
    H = schedule.horizon
    stations: list[StationOccupancy] = []
    total = CostBreakdown()
    for p in cars:
        total.add(p.cost)
    total.station = 0.0
    for occ in schedule.stations:
        counts = [0] * H
        for p in cars:
            for st in p.timeline[:H]:
                if st.mode is Mode.CHARGING and st.node == occ.station and 0 <= st.k < H:
                    counts[st.k] += 1
        stations.append(StationOccupancy(occ.station, occ.chargers, counts))
        total.station += w.station_deviation * sum(abs(c - w.preferred_utilisation * occ.chargers) for c in counts)
    return replace(schedule, cars=cars, stations=stations, costs=total, objective=None, bound=None, gap=None)


def shift_schedule(schedule: Schedule, steps: int = 1, *, reason: str = "stale",
                   weights: CostWeights | None = None) -> Schedule:
    """The plan `steps` steps later: timelines, routes, slots and occupancy re-based at the new step 0.

    The shifted plan is `steps` steps shorter. Its status is a warning (no new solution), the
    objective, bound and gap are dropped, costs and occupancy are recomputed for what is left
    (`reprice_stale`), and a note records why it is stale.
    """
    if steps <= 0:
        return schedule
    H = max(0, schedule.horizon - steps)
    cars: list[CarPlan] = []
    for p in schedule.cars:
        tl = [replace(st, k=st.k - steps) for st in p.timeline[steps:]]
        route: list[RouteStop] = []
        for r in p.route:
            if r.departure_step is not None and r.departure_step < steps:
                continue
            route.append(RouteStop(r.node, max(0, r.arrival_step - steps),
                                   None if r.departure_step is None else r.departure_step - steps, r.energy_kwh))
        slots: list[ChargingSlot] = []
        for s in p.charging_slots:
            if s.end_step <= steps:
                continue
            if s.start_step < steps:  # partly done: keep the remaining share
                frac = (s.end_step - steps) / (s.end_step - s.start_step)
                s = ChargingSlot(s.station, steps, s.end_step, s.energy_kwh * frac, s.cost * frac)
            slots.append(ChargingSlot(s.station, s.start_step - steps, s.end_step - steps, s.energy_kwh, s.cost))
        arrival = None if p.arrival_step is None else max(0, p.arrival_step - steps)
        cars.append(replace(p, timeline=tl, route=route, charging_slots=slots, arrival_step=arrival))
    stations = [StationOccupancy(s.station, s.chargers, s.charging[steps:]) for s in schedule.stations]
    shifted = replace(
        schedule, status=Status(TerminationCondition.TIME_LIMIT if schedule.cars else TerminationCondition.NO_SOLUTION,
                                f"{reason}: previous plan shifted by {steps} step(s)"),
        bound=None, gap=None, horizon=H, cars=cars, stations=stations,
        notes=[*schedule.notes, f"stale: {reason}; previous plan shifted by {steps} step(s)"],
    )
    return reprice_stale(shifted, weights=weights)


# --- checking -------------------------------------------------------------------------------------

def check(problem: Problem, schedule: Schedule) -> list[str]:
    """Violations of `schedule` for `problem` as strings (empty: valid), from solver_core.check."""
    return [str(v) for v in check_schedule(problem, schedule)]


def default_solver_name() -> str:
    """'auto' when the registry has it, else 'exact' (the one place the loop's solver is chosen)."""
    from solver_core.solvers.registry import SOLVERS

    return "auto" if "auto" in SOLVERS else "exact"


# --- the controller --------------------------------------------------------------------------------

SolveFn = Callable[[Problem, float], Schedule]


@dataclass
class TickResult:
    """One control step: the plan used, whether it is stale, what was committed."""

    schedule: Schedule
    problem: Problem  # the snapshot the plan is for
    stale: bool
    reason: str
    violations: list[str]
    advanced: Advanced
    seconds: float


def _tick_solver() -> SolveFn:
    """`auto` with warm starts from tick to tick (solver_core.solvers.ticks)."""
    from solver_core.solvers.ticks import TickSolver

    return TickSolver()


class RecedingHorizonController:
    """snapshot -> solve (time budget) -> check -> commit -> advance, with a stale fallback.

    `solve_fn(problem, time_limit)` defaults to 'auto' warm-started from the previous tick; the service
    passes one that runs in a killable worker process.
    """

    def __init__(self, problem: Problem, *, time_budget: float = 10.0, solve_fn: SolveFn | None = None,
                 checker: Callable[[Problem, Schedule], list[str]] = check) -> None:
        self.problem = problem
        self.time_budget = time_budget
        self.solve_fn = solve_fn or _tick_solver()
        self.checker = checker
        self.previous: Schedule | None = None
        self.previous_committed = 0  # steps of `previous` committed since it was made
        self.steps_done = 0
        self.stale_count = 0

    def plan(self, problem: Problem) -> tuple[Schedule, bool, str, list[str]]:
        """A plan for `problem`: a fresh solve, or the previous plan shifted (stale)."""
        reason = ""
        try:
            sched = self.solve_fn(problem, self.time_budget)
        except Exception as exc:  # a solver bug or a killed worker must not stop the loop
            log.exception("solve failed")
            sched, reason = None, f"solver failed: {type(exc).__name__}: {exc}"
        violations: list[str] = []
        if sched is not None:
            if not sched.status.is_ok and problem.cars and sched.cars == [] and len(sched.unserved) < len(problem.cars):
                reason = f"no solution: {sched.status.termination.value} {sched.status.message}"
            else:
                violations = self.checker(problem, sched)
                if violations:
                    reason = f"checker: {len(violations)} violation(s), first: {violations[0]}"
                else:
                    return sched, False, "", []
        self.stale_count += 1
        log.warning("tick falls back to the previous plan: %s", reason)
        shift = self.previous_committed
        if self.previous is None or shift >= self.previous.horizon:
            empty = Schedule(solver="none", status=Status(TerminationCondition.NO_SOLUTION, reason), objective=None,
                             bound=None, gap=None, wall_seconds=0.0, horizon=problem.horizon,
                             step_minutes=problem.step_minutes, energy_step_kwh=problem.energy_step_kwh,
                             notes=[f"stale: {reason}; no previous plan"])
            return empty, True, reason, violations
        return (shift_schedule(self.previous, shift, reason=reason, weights=problem.weights), True, reason,
                violations)

    def tick(self, steps: int = 1) -> TickResult:
        """Plan for the current snapshot, commit up to `steps` steps of that plan and advance."""
        t0 = time.perf_counter()
        problem = self.problem
        sched, stale, reason, violations = self.plan(problem)
        n = min(steps, sched.horizon) if sched.horizon else 0
        adv = advance_detailed(problem, sched, n) if n else Advanced(problem=problem)
        self.previous = sched
        self.previous_committed = n
        self.problem = adv.problem
        self.steps_done += n
        return TickResult(sched, problem, stale, reason, violations, adv, time.perf_counter() - t0)
