"""Conversions between the solver's types, the stored documents and the API views."""

from __future__ import annotations

import dataclasses
import math
import zlib
from datetime import datetime, timedelta
from typing import Any

from solver_core.loaders.json_format import CarDoc, NetworkDoc, ProblemDoc, VehicleDoc, WeightsDoc
from solver_core.problem import Car, Problem
from solver_core.schedule import COST_TERMS, CarPlan, Schedule


def problem_to_doc(problem: Problem) -> ProblemDoc:
    """The JSON document of a Problem (round-trips through ProblemDoc.to_problem)."""
    cars = []
    for c in problem.cars:
        st = c.state
        cars.append(CarDoc(
            id=c.id, destination=c.destination,
            origin=st.node if st.node is not None else c.origin,
            position=st.position.value, edge=None if st.edge is None else tuple(st.edge),
            progress_km=st.progress_km, energy_kwh=st.energy_kwh,
            vehicle=VehicleDoc(**dataclasses.asdict(c.vehicle)), earliest_departure_min=c.earliest_departure_min,
            min_arrival_energy_kwh=c.min_arrival_energy_kwh, waited_steps=c.waited_steps,
        ))
    return ProblemDoc(network=NetworkDoc.from_network(problem.network), cars=cars, horizon=problem.horizon,
                      step_minutes=problem.step_minutes, start_hour=problem.start_hour,
                      energy_step_kwh=problem.energy_step_kwh,
                      weights=WeightsDoc(**dataclasses.asdict(problem.weights)))


class Clock:
    """Maps simulated steps to times: step s starts at epoch + s * Ts."""

    def __init__(self, epoch: datetime, step_minutes: float) -> None:
        self.epoch = epoch
        self.step_minutes = step_minutes

    def at(self, step: float) -> datetime:
        return self.epoch + timedelta(minutes=step * self.step_minutes)

    def hour_of_day(self, step: int) -> float:
        t = self.at(step)
        return math.fmod(t.hour + t.minute / 60 + t.second / 3600 + t.microsecond / 3.6e9, 24.0)


def _f(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def car_plan_view(plan: CarPlan | None, car: Car, *, version: int, base_step: int, clock: Clock, stale: bool,
                  solved_at: datetime, unserved_reason: str | None) -> dict[str, Any]:
    """The body of GET /v1/cars/{id}/plan for one car of one plan version (absolute steps, times)."""
    out: dict[str, Any] = {
        "car_id": car.id, "plan_version": version, "base_step": base_step, "solved_at": solved_at.isoformat(),
        "stale": stale, "route": [], "charging_slots": [], "expected_arrival_step": None,
        "expected_arrival_at": None, "expected_arrival_energy_kwh": None, "final_energy_kwh": None,
        "arrives_within_horizon": False, "reason": None, "cost": None,
    }
    if plan is None:
        out["status"] = "unserved" if unserved_reason else "unplanned"
        out["reason"] = unserved_reason or "no plan for this car in this version (solver failed before it was planned)"
        return out
    out["status"] = "planned"
    out["route"] = [{
        "node": r.node, "eta_step": base_step + r.arrival_step, "eta": clock.at(base_step + r.arrival_step).isoformat(),
        "departure_step": None if r.departure_step is None else base_step + r.departure_step,
        "departure_at": None if r.departure_step is None else clock.at(base_step + r.departure_step).isoformat(),
        "energy_kwh": r.energy_kwh,
    } for r in plan.route]
    out["charging_slots"] = [{
        "station": s.station, "start_step": base_step + s.start_step, "end_step": base_step + s.end_step,
        "start": clock.at(base_step + s.start_step).isoformat(), "end": clock.at(base_step + s.end_step).isoformat(),
        "energy_kwh": s.energy_kwh, "cost": s.cost,
    } for s in plan.charging_slots]
    out["final_energy_kwh"] = plan.final_energy_kwh
    out["cost"] = {t: float(getattr(plan.cost, t)) for t in COST_TERMS}
    if plan.arrived and plan.arrival_step is not None:
        out["arrives_within_horizon"] = True
        out["expected_arrival_step"] = base_step + plan.arrival_step
        out["expected_arrival_at"] = clock.at(base_step + plan.arrival_step).isoformat()
        out["expected_arrival_energy_kwh"] = plan.arrival_energy_kwh
    return out


def schedule_summary(s: Schedule) -> dict[str, Any]:
    costs = {t: float(getattr(s.costs, t)) for t in COST_TERMS}
    return {
        "solver": s.solver, "status": s.status.status.value, "termination": s.status.termination.value,
        "message": s.status.message, "objective": _f(s.objective), "bound": _f(s.bound), "gap": _f(s.gap),
        "wall_seconds": float(s.wall_seconds), "costs_by_term": costs,
        "costs_by_stakeholder": {k: float(v) for k, v in s.costs.by_stakeholder().items()},
        "total_cost": float(sum(costs.values())), "cars_planned": len(s.cars), "cars_unserved": len(s.unserved),
        "horizon": s.horizon,
    }


def ocpp_profiles(schedule: Schedule, station: str, *, chargers: int, base_step: int, clock: Clock,
                  version: int) -> list[dict[str, Any]]:
    """OCPP 2.0.1 SetChargingProfileRequest bodies: one Absolute TxProfile per car and charging slot.

    Plugs (evseId 1..chargers) are assigned by interval colouring in slot start order; each
    profile's periods cover the whole horizon (limit 0 W outside the slot), limits in W rounded to
    0.1, consecutive equal limits merged (at most 1024 periods).
    """
    ts_s = schedule.step_minutes * 60.0
    H = schedule.horizon
    slots = []
    for p in schedule.cars:
        for i, s in enumerate(p.charging_slots):
            if s.station == station:
                slots.append((s.start_step, s.end_step, p, i))
    slots.sort(key=lambda x: (x[0], x[2].car_id))
    free_at: dict[int, int] = {e: 0 for e in range(1, max(chargers, 1) + 1)}
    out = []
    for start, end, plan, i in slots:
        evse = next((e for e, t in sorted(free_at.items()) if t <= start), None)
        if evse is None:  # cannot happen for a checked plan; put it on a new plug id rather than drop it
            evse = max(free_at) + 1
        free_at[evse] = end
        power = {st.k: st.charge_kwh / (schedule.step_minutes / 60.0) * 1000.0
                 for st in plan.timeline if st.mode.value == "charging" and st.node == station and start <= st.k < end}
        periods: list[dict[str, Any]] = []
        for k in range(H):
            limit = round(power.get(k, 0.0), 1)
            if not periods or periods[-1]["limit"] != limit:
                periods.append({"startPeriod": int(round(k * ts_s)), "limit": limit, "numberPhases": 3})
        periods = periods[:1024]
        profile_id = version * 100_000 + (zlib.crc32(f"{plan.car_id}#{i}".encode()) % 100_000)
        out.append({
            "evseId": evse,
            "chargingProfile": {
                "id": profile_id, "stackLevel": 0, "chargingProfilePurpose": "TxProfile",
                "chargingProfileKind": "Absolute", "transactionId": plan.car_id[:36],
                "chargingSchedule": [{
                    "id": profile_id, "startSchedule": clock.at(base_step).isoformat(),
                    "duration": int(round(H * ts_s)), "chargingRateUnit": "W",
                    "chargingSchedulePeriod": periods or [{"startPeriod": 0, "limit": 0.0, "numberPhases": 3}],
                }],
            },
        })
    return out
