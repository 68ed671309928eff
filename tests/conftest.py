"""Shared fixtures: the bundled example and the path of the real network data."""

from __future__ import annotations

from pathlib import Path

import pytest

from solver_core.loaders.json_format import load_problem_json
from solver_core.problem import Problem

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Compile the numba kernels once, before any test spawns a solver worker: on a fresh checkout
    the workers of the first service tests would otherwise compile them at once, each inside its
    start-up (a loop not yet elected leader in its test's time)."""
    from solver_core.lagrange.kernels import warm_up

    warm_up()


@pytest.fixture(scope="session")
def example_problem() -> Problem:
    return load_problem_json(ROOT / "solver_core" / "data" / "example.json")


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real network data not found at {DATA} (shared/data beside the project)")
    return DATA
