"""Model types: validation names the field; the CC-CV curve and its closed-form charge time."""

from __future__ import annotations

import dataclasses
import math

import pytest

from solver_core.discretise import Discretisation, vehicle_tables
from solver_core.errors import ModelError
from solver_core.network import DEFAULT_TOU, Edge, Network, Node, PriceSegment, Station, TouPrices
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.vehicle import Vehicle
from tests.builders import at_node, line_network, problem


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: Network((Node("a"), Node("a")), ()), "network.nodes[1].id"),
        (lambda: Network((Node("a"),), (Edge("a", "b", 1.0),)), "network.edges[0].head"),
        (lambda: Network((Node("a"), Node("b")), (Edge("a", "b", -1.0),)), "network.edges[0].length_km"),
        (lambda: Station(-1), "station.chargers"),
        (lambda: Vehicle(capacity_kwh=0), "vehicle.capacity_kwh"),
        (lambda: Vehicle(cv_knee_fraction=1.5), "vehicle.cv_knee_fraction"),
        (lambda: TouPrices((PriceSegment(1.0, 0.1),)), "prices[0].start_hour"),
    ],
)
def test_validation_names_the_field(make, field: str) -> None:
    with pytest.raises(ModelError) as info:
        make()
    assert info.value.field == field


def test_problem_validation_names_car_fields() -> None:
    net = line_network((1, 0))
    with pytest.raises(ModelError) as info:
        problem(net, [at_node("c", "n0", "nowhere", 30.0)])
    assert info.value.field == "cars[0].destination"
    with pytest.raises(ModelError) as info:
        problem(net, [at_node("c", "n0", "n1", 30.0), at_node("c", "n0", "n1", 30.0)])
    assert info.value.field == "cars[1].id"
    bad_edge = Car("c", "n1", CarState(Position.ON_EDGE, 30.0, edge=("n0", "n1"), progress_km=99.0))
    with pytest.raises(ModelError) as info:
        problem(net, [bad_edge])
    assert info.value.field == "cars[0].state.progress_km"
    with pytest.raises(ModelError) as info:
        problem(net, [at_node("c", "n0", "n1", 30.0)], horizon=0)
    assert info.value.field == "horizon"


def test_tou_prices_wrap_and_mean() -> None:
    assert DEFAULT_TOU.price_at(3.0) == 0.12
    assert DEFAULT_TOU.price_at(17.5) == 0.35
    assert DEFAULT_TOU.price_at(24 + 8) == 0.22
    expected = (7 * 0.12 + 9 * 0.22 + 5 * 0.35 + 3 * 0.22) / 24
    assert math.isclose(DEFAULT_TOU.mean_price, expected)


def test_cc_cv_curve_is_continuous_at_the_knee() -> None:
    v = Vehicle()
    ec = v.knee_at(150.0)
    assert math.isclose(v.charge_power(ec, 150.0), 150.0)
    assert math.isclose(v.charge_power(ec - 1e-6, 150.0), 150.0)
    assert v.charge_power(ec + 5, 150.0) < 150.0
    assert math.isclose(v.charge_power(v.capacity_kwh, 1000.0), v.cv_end_power_kw)
    assert v.knee_at(50.0) > v.knee_at(150.0)  # a weaker charger reaches CV later


@pytest.mark.parametrize("charger_kw", [50.0, 150.0, 350.0])
@pytest.mark.parametrize("q", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("target", [30.0, 50.0, 60.0, 66.0, 70.0, 73.0])
def test_discretised_charging_matches_closed_form_within_one_step(charger_kw: float, q: float, target: float) -> None:
    """Steps at full discrete power to reach `target` vs ceil(closed-form time / Ts)."""
    v = Vehicle()
    ts_h = 5 / 60
    net = Network((Node("a", Station(1, charger_kw)),), ())
    tables = vehicle_tables(net, v, q, ts_h)
    level, steps = int(8 / q), 0
    while level * q < target - 1e-9:
        gain = int(tables.gain[0][level])
        assert gain >= 1, "charging stalled before the target"
        level += gain
        steps += 1
    closed = math.ceil(v.charge_hours(8.0, target, charger_kw) / ts_h - 1e-9)
    assert abs(steps - closed) <= 1, (steps, closed)


def test_slow_charger_rounding_is_conservative_and_bounded() -> None:
    """Below the knee a step gains floor(P*Ts/q) levels: never more than the charger delivers, and
    less by under one level per step (why q must stay well below P*Ts, docs/model.md)."""
    v = Vehicle()
    for kw, q in ((22.0, 0.5), (22.0, 1.0), (50.0, 2.0)):
        net = Network((Node("a", Station(1, kw)),), ())
        gain = vehicle_tables(net, v, q, 5 / 60).gain[0][int(20 / q)]
        delivered = kw * 5 / 60
        assert delivered - q < gain * q <= delivered


def test_discretisation_levels_and_steps() -> None:
    net = line_network((1, 0), length_km=50.0, speed_kmh=100.0)
    p = problem(net, [at_node("c", "n0", "n1", 31.0)], step_minutes=5.0, energy_step_kwh=2.0)
    d = Discretisation(p)
    assert d.edge_steps.tolist() == [6]  # 30 min
    setup = d.cars[0]
    assert setup.initial_level == 15  # floor(31 / 2)
    assert setup.tables.lmin == 4 and setup.tables.lmax == 37  # ceil(7.5/2), floor(75/2)
    assert setup.tables.consumption.tolist() == [5]  # ceil(50 * 0.18 / 2) = ceil(4.5)
    # 50 kW for 5 min = 4.17 kWh -> 2 levels per step below the knee
    assert setup.tables.gain[0][10] == 2
    assert setup.tables.gain[1].sum() == 0  # no station at n1


def test_on_edge_start_consumes_only_the_rest() -> None:
    net = line_network((0, 0), length_km=100.0)
    car = Car("c", "n1", CarState(Position.ON_EDGE, 20.0, edge=("n0", "n1"), progress_km=60.0))
    d = Discretisation(problem(net, [car]))
    s = d.cars[0]
    assert (s.entry_steps, s.entry_levels, s.start_level) == (5, 4, 6)  # 40 km: 24 min, 7.2 kWh
    assert s.unserved is None
    low = dataclasses.replace(car, state=CarState(Position.ON_EDGE, 12.0, edge=("n0", "n1"), progress_km=60.0))
    assert "reserve" in (Discretisation(problem(net, [low])).cars[0].unserved or "")


def test_problem_is_immutable() -> None:
    p = problem(line_network((1, 1)), [at_node("c", "n0", "n1", 30.0)])
    assert isinstance(p, Problem)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.horizon = 3  # type: ignore[misc]
