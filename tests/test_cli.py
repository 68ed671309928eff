"""The CLI: demo, solve with --out, schema, network info; bad input exits 2 naming the field."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from evsched.cli import app, example_path
from solver_core.check import check_schedule
from solver_core.loaders.json_format import load_problem_json, schedule_from_json

runner = CliRunner()


def test_demo_prints_routes_slots_and_costs() -> None:
    result = runner.invoke(app, ["demo"])
    assert result.exit_code == 0, result.output
    assert "solver exact: optimal" in result.output
    assert "car-1" in result.output and "car-2" in result.output
    assert "by stakeholder:" in result.output


def test_solve_writes_a_schedule_file(tmp_path: Path) -> None:
    out = tmp_path / "schedule.json"
    result = runner.invoke(app, ["solve", str(example_path()), "--out", str(out), "--time-limit", "30"])
    assert result.exit_code == 0, result.output
    schedule = schedule_from_json(out.read_text())
    assert {c.car_id for c in schedule.cars} == {"car-1", "car-2"}
    assert check_schedule(load_problem_json(example_path()), schedule) == []  # the file is a valid plan
    assert schedule.status.is_ok


def test_bad_problem_exits_2_naming_the_field(tmp_path: Path) -> None:
    doc = json.loads(example_path().read_text())
    doc["cars"][0]["destination"] = "nowhere"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    result = runner.invoke(app, ["solve", str(bad)])
    assert result.exit_code == 2
    assert "cars[0].destination" in result.output and "Traceback" not in result.output
    doc["cars"][0]["energy_kwh"] = -3
    bad.write_text(json.dumps(doc))
    result = runner.invoke(app, ["solve", str(bad)])
    assert result.exit_code == 2 and "cars[0].energy_kwh" in result.output
    bad.write_text("{not json")
    result = runner.invoke(app, ["solve", str(bad)])
    assert result.exit_code == 2 and "invalid JSON" in result.output


def test_unknown_solver_exits_2() -> None:
    result = runner.invoke(app, ["solve", str(example_path()), "--solver", "magic"])
    assert result.exit_code == 2 and "--solver" in result.output


def test_schema_problem_is_json_schema() -> None:
    result = runner.invoke(app, ["schema", "problem"])
    assert result.exit_code == 0
    schema = json.loads(result.output)
    assert schema["title"] == "ProblemDoc" and "cars" in schema["properties"]
    assert runner.invoke(app, ["schema", "nonsense"]).exit_code == 2


def test_network_info_on_the_example() -> None:
    result = runner.invoke(app, ["network", "info", str(example_path())])
    assert result.exit_code == 0, result.output
    assert "5 nodes, 14 directed edges, 5 stations (9 chargers)" in result.output
