"""Scenario generators: reproducible with a seed, valid problems, documented scaling."""

from __future__ import annotations

import pytest

from solver_core.scenarios import SCENARIOS, VEHICLE_MIX, chicago_sketch, irish, read_trips, sioux_falls


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_reproducible(data_dir, name) -> None:  # type: ignore[no-untyped-def]
    gen = SCENARIOS[name]
    a, b, c = gen(30, seed=7), gen(30, seed=7), gen(30, seed=8)
    assert a == b
    assert a.cars != c.cars
    assert len({car.destination for car in a.cars}) > 1
    assert len({car.earliest_departure_min for car in a.cars}) > 1
    assert len({car.state.energy_kwh for car in a.cars}) > 1


def test_irish_stations(data_dir) -> None:  # type: ignore[no-untyped-def]
    ex = irish(5, seed=1)
    assert ex.network.station_count == 19
    every = irish(5, seed=1, stations="every_node", chargers=3)
    assert every.network.station_count == len(every.network.nodes)
    assert {n.station.chargers for n in every.network.nodes if n.station} == {3}


def test_tntp_scaling_and_trips(data_dir) -> None:  # type: ignore[no-untyped-def]
    od = read_trips(data_dir / "TransportationNetworks" / "SiouxFalls" / "SiouxFalls_trips.tntp")
    assert len(od) == 528 and od[("1", "2")] == 100.0
    p = sioux_falls(5, seed=0)
    lengths = [e.length_km for e in p.network.edges]
    assert min(lengths) > 20 and max(lengths) < 200
    c = chicago_sketch(10, seed=0, max_destinations=5)
    assert len({car.destination for car in c.cars}) <= 5


def test_vehicle_mix(data_dir) -> None:  # type: ignore[no-untyped-def]
    p = irish(40, seed=3, vehicles=VEHICLE_MIX)
    assert len({car.vehicle for car in p.cars}) == 3
