"""Our JSON format: documents convert to the model, errors name the field, schedules round-trip."""

from __future__ import annotations

import json

import pytest

from solver_core.check import check_schedule
from solver_core.errors import LoaderError, ModelError
from solver_core.loaders.json_format import (
    NetworkDoc,
    json_schema,
    parse_problem,
    schedule_from_json,
    schedule_to_json,
)
from solver_core.problem import Position
from solver_core.solvers.registry import solve


def _doc() -> dict:
    return {
        "network": {
            "nodes": [{"id": "a", "station": {"chargers": 2, "power_kw": 150,
                                               "prices": [{"start_hour": 0, "price_per_kwh": 0.1}]}},
                      {"id": "b"}],
            "edges": [{"tail": "a", "head": "b", "length_km": 80, "two_way": True}],
        },
        "cars": [
            {"id": "x", "origin": "a", "destination": "b", "soc": 0.5},
            {"id": "y", "destination": "a", "position": "on_edge", "edge": ["b", "a"], "progress_km": 20,
             "energy_kwh": 30, "vehicle": {"capacity_kwh": 60}},
        ],
        "horizon": 24,
    }


def test_document_converts_to_the_model() -> None:
    p = parse_problem(_doc())
    assert len(p.network.edges) == 2 and p.network.edges[1].tail == "b"  # two_way added the reverse
    assert p.network.nodes[0].station is not None and p.network.nodes[0].station.prices.price_at(12) == 0.1
    x, y = p.cars
    assert x.state.energy_kwh == 37.5  # soc 0.5 of the default 75 kWh
    assert y.state.position is Position.ON_EDGE and y.vehicle.capacity_kwh == 60 and y.origin == "b"


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["cars"][0].update(destination="zz"), "cars[0].destination"),
        (lambda d: d["cars"][0].update(soc=1.5), "cars[0].soc"),
        (lambda d: d["cars"][0].update(energy_kwh=10), "cars[0]"),  # both energy and soc
        (lambda d: d["network"]["edges"][0].update(length_km=-1), "network.edges[0].length_km"),
        (lambda d: d.update(horizon=0), "horizon"),
        (lambda d: d["cars"][1].update(edge=["a", "zz"]), "cars[1].state.edge"),
        (lambda d: d["cars"][0].update(colour="red"), "cars[0].colour"),
    ],
)
def test_errors_name_the_field(mutate, field: str) -> None:
    doc = _doc()
    mutate(doc)
    with pytest.raises(ModelError) as info:
        parse_problem(doc)
    assert info.value.field == field, str(info.value)


def test_network_document_round_trip() -> None:
    net = parse_problem(_doc()).network
    again = NetworkDoc.model_validate_json(NetworkDoc.from_network(net).model_dump_json()).to_network()
    assert again == net


def test_schedule_json_round_trip(example_problem) -> None:
    s = solve(example_problem, "exact")
    assert check_schedule(example_problem, s) == []
    text = schedule_to_json(s)
    back = schedule_from_json(text)
    assert back.cars[0].timeline == s.cars[0].timeline and back.costs == s.costs
    assert json.loads(text)["status"]["termination"] == "optimal"


def test_schemas_are_published() -> None:
    for kind in ("problem", "schedule", "network"):
        schema = json_schema(kind)  # type: ignore[arg-type]
        assert schema["type"] == "object" and schema["properties"]


def test_loader_error_for_missing_file(tmp_path) -> None:
    from solver_core.loaders.json_format import load_problem_json

    with pytest.raises(LoaderError) as info:
        load_problem_json(tmp_path / "none.json")
    assert "file not found" in str(info.value)


def test_published_schema_files_are_current() -> None:
    """docs/schema/*.schema.json are what `evsched schema KIND` prints (regenerate them if not)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "docs" / "schema"
    for kind in ("problem", "schedule", "network"):
        published = json.loads((root / f"{kind}.schema.json").read_text())
        assert published == json_schema(kind), f"regenerate: evsched schema {kind} > docs/schema/{kind}.schema.json"
