"""The compiled backward pass against the numpy reference: the same value tensors, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from solver_core.discretise import Discretisation
from solver_core.lagrange.core import Engine
from solver_core.problem import Problem
from solver_core.rhc import advance
from solver_core.scenarios import VEHICLE_MIX, irish, sioux_falls
from solver_core.solvers.common import split_cars
from solver_core.solvers.scalable import solve_scalable


def _engine(p: Problem, dtype: type, seed: int) -> Engine:
    disc = Discretisation(p)
    setups, _ = split_cars(disc)
    eng = Engine(disc, setups, dtype=dtype)
    rng = np.random.default_rng(seed)  # prices away from their start, some station-steps closed
    eng.mu = eng.mu + rng.random(eng.mu.shape)
    eng.lam = 3.0 * rng.random(eng.lam.shape)
    eng.lam[rng.random(eng.lam.shape) < 0.05] = np.inf
    eng.pi = [p_ + rng.random(p_.shape) for p_ in eng.pi]
    return eng


def _tensors(eng: Engine) -> list[np.ndarray]:
    return [blk.V.copy() for blk in eng.blocks]


def _mid_run(data_dir) -> Problem:  # type: ignore[no-untyped-def]
    """Cars part-way through: on edges, having waited, some already charged (after 6 committed steps)."""
    p = sioux_falls(40, seed=2, chargers=1, departure_window_min=10)
    return advance(p, solve_scalable(p, time_limit=3), steps=6)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("make", [lambda d: irish(60, seed=4, vehicles=VEHICLE_MIX), _mid_run],
                         ids=["irish-mix", "sioux-mid-run"])
def test_kernel_matches_numpy_reference(data_dir, make, dtype) -> None:  # type: ignore[no-untyped-def]
    p = make(data_dir)
    eng = _engine(p, dtype, seed=1)
    eng.backward(reference=True)
    ref = _tensors(eng)
    for blk in eng.blocks:
        blk.V[:] = -1.0  # the kernel must write every state it reads back
        blk.V[:, :, : blk.P] = np.inf
        blk.V[:, :, blk.P + blk.L1:] = np.inf
    eng.backward()
    got = _tensors(eng)
    assert any(np.isfinite(r).sum() > 0 for r in ref)
    for r, g in zip(ref, got, strict=True):
        np.testing.assert_array_equal(r, g)
    # the waited-steps tensors (waiting priced by slice, into the next slice)
    ref_w = eng.backward_waited(3, reference=True)
    got_w = eng.backward_waited(3)
    for rs, gs in zip(ref_w, got_w, strict=True):
        for r, g in zip(rs, gs, strict=True):
            np.testing.assert_array_equal(r, g)
        assert not np.array_equal(rs[0], rs[3])  # the slices differ: waiting is priced per slice
