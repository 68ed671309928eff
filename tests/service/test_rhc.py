"""solver_core.rhc / simulate: committed steps reproduce the plan; the fallback shifts it."""

from __future__ import annotations

import json
from pathlib import Path

from solver_core.loaders.json_format import ProblemDoc
from solver_core.problem import Position
from solver_core.rhc import RecedingHorizonController, advance, shift_schedule
from solver_core.simulate import Disturbances, closed_loop
from solver_core.solvers.registry import solve

EXAMPLE = Path(__file__).resolve().parents[2] / "solver_core" / "data" / "example.json"


def _problem(h: int = 12):
    doc = json.loads(EXAMPLE.read_text())
    doc["horizon"] = h
    return ProblemDoc.model_validate(doc).to_problem()


def test_closed_loop_arrives_as_planned() -> None:
    p = _problem(24)  # long enough that the first plan already sees both cars arrive
    first = solve(p, "exact", time_limit=20)
    run = closed_loop(p, lambda q: solve(q, "exact", time_limit=20), max_ticks=40)
    assert not run.violations and not run.remaining
    checked = 0
    for a in run.arrivals:
        plan = first.plan_of(a.car_id)
        if plan is not None and plan.arrived:  # planned to arrive inside the first horizon: exactly then
            assert (a.step, a.energy_kwh) == (plan.arrival_step, plan.arrival_energy_kwh)
            checked += 1
    assert checked == len(p.cars) == 2


def test_advance_moves_cars_and_clock() -> None:
    p = _problem()
    s = solve(p, "exact", time_limit=20)
    q = advance(p, s, 3)
    assert abs(q.start_hour - (p.start_hour + 0.25)) < 1e-9
    for car in q.cars:
        tl = s.plan_of(car.id).timeline
        if tl[3].mode.value == "driving" and tl[3].progress_km > 0:
            assert car.state.position is Position.ON_EDGE and car.state.edge == tl[3].edge
    shifted = shift_schedule(s, 2)
    assert shifted.horizon == 10 and shifted.cars[0].timeline[0].k == 0


def _crashing_on_second_call():  # type: ignore[no-untyped-def]
    """A solve function that raises on its second call and solves exactly otherwise."""
    calls = {"n": 0}

    def flaky(problem, limit):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("solver crashed")
        return solve(problem, "exact", time_limit=limit)

    return flaky


def test_controller_falls_back_to_stale_plan() -> None:
    flaky = _crashing_on_second_call()
    ctl = RecedingHorizonController(_problem(), time_budget=20, solve_fn=flaky)
    assert not ctl.tick().stale
    r = ctl.tick()
    assert r.stale and "solver crashed" in r.reason and r.schedule.horizon == 11
    assert not ctl.tick().stale and ctl.stale_count == 1
    assert ctl.steps_done == 3


def test_fallback_after_multi_step_tick_is_aligned() -> None:
    """After tick(steps=2) a failing solve reuses the previous plan shifted by 2, not 1."""
    flaky = _crashing_on_second_call()
    ctl = RecedingHorizonController(_problem(), time_budget=20, solve_fn=flaky)
    first = ctl.tick(steps=2)
    assert not first.stale and ctl.steps_done == 2
    r = ctl.tick()
    assert r.stale and r.schedule.horizon == 10 and r.schedule.objective is None
    by_id = {c.id: c for c in r.problem.cars}
    for plan in r.schedule.cars:
        car = by_id[plan.car_id]
        st0 = plan.timeline[0]
        old = first.schedule.plan_of(plan.car_id).timeline[2]
        assert (st0.mode, st0.node, st0.edge, st0.energy_kwh) == (old.mode, old.node, old.edge, old.energy_kwh)
        if car.state.position is Position.ON_EDGE:
            assert st0.edge == car.state.edge and abs(st0.progress_km - car.state.progress_km) < 1e-9
        else:
            assert st0.node == car.state.node or (st0.edge is not None and st0.edge[0] == car.state.node)
    assert ctl.steps_done == 3
    # the stale summary is recomputed from what is kept: occupancy from the timelines, costs summed
    for occ in r.schedule.stations:
        assert occ.charging == [sum(1 for p in r.schedule.cars if p.timeline[k].mode.value == "charging"
                                    and p.timeline[k].node == occ.station) for k in range(10)]
    assert abs(r.schedule.costs.driving - sum(p.cost.driving for p in r.schedule.cars)) < 1e-9


def test_disturbances_are_absorbed() -> None:
    run = closed_loop(_problem(), lambda q: solve(q, "exact", time_limit=20), max_ticks=60,
                      disturbances=Disturbances(energy_noise_kwh=0.3, delay_probability=0.2, seed=3))
    assert not run.violations and run.ticks > 0


def test_loop_fallback_recounts_occupancy_for_kept_cars() -> None:
    """A car dropped from the stale plan (it is not where the plan says) no longer counts in the summary."""
    from dataclasses import replace

    from service.loop import fallback_schedule
    from solver_core.problem import CarState

    p = _problem(24)
    s = solve(p, "exact", time_limit=20)
    nxt = advance(p, s, 1)
    charging = [c for c in s.cars if any(st.mode.value == "charging" for st in c.timeline[1:])]
    assert charging, "the example should charge someone after step 0"
    moved = charging[0].car_id
    cars = tuple(replace(c, state=CarState(Position.AT_NODE, c.state.energy_kwh, node=c.destination))
                 if c.id == moved else c for c in nxt.cars)
    stale = fallback_schedule(replace(nxt, cars=cars), (1, 0, s), 1, "test")
    assert moved not in {c.car_id for c in stale.cars} and stale.objective is None
    for occ in stale.stations:
        assert occ.charging == [sum(1 for c in stale.cars if c.timeline[k].mode.value == "charging"
                                    and c.timeline[k].node == occ.station) for k in range(stale.horizon)]
    assert abs(stale.costs.charging_time - sum(c.cost.charging_time for c in stale.cars)) < 1e-9
