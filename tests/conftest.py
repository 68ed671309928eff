"""Shared fixtures: the bundled example and the path of the real network data."""

from __future__ import annotations

from pathlib import Path

import pytest

from solver_core.loaders.json_format import load_problem_json
from solver_core.problem import Problem

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def example_problem() -> Problem:
    return load_problem_json(ROOT / "solver_core" / "data" / "example.json")


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real network data not found at {DATA} (shared/data beside the project)")
    return DATA
