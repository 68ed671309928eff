"""The proximal bundle method of the price iterations (`solver_core.lagrange.bundle`), on functions
whose maximum is known: its step QP against a dense search of the simplex, and the method against
the LP optimum of a concave piecewise-linear function."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from solver_core.lagrange.bundle import ProximalBundle, simplex_qp


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 12), st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_step_qp_is_the_simplex_minimum(n: int, dim: int, seed: int) -> None:
    """No point of the simplex (its vertices, its centre, random points) is below the QP's solution,
    and the solution satisfies the optimality conditions (every cut it uses has the least gradient)."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(n, dim))
    Q = G @ G.T
    e = rng.random(n) * 10
    a = simplex_qp(Q, e)
    assert a.min() >= 0 and a.sum() == pytest.approx(1.0)

    def f(x: np.ndarray) -> float:
        return float(0.5 * x @ Q @ x + e @ x)

    best = f(a)
    points = [np.eye(n)[i] for i in range(n)] + [np.full(n, 1.0 / n)] + list(rng.dirichlet(np.ones(n), 200))
    assert min(f(x) for x in points) >= best - 1e-6 * max(1.0, abs(best))
    grad = Q @ a + e
    assert grad[a > 1e-6].max(initial=-np.inf) <= grad.min() + 1e-5 * max(1.0, np.abs(grad).max())


def _pwl(A: np.ndarray, b: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
    """min_i b_i + A_i.x (concave) and a supergradient at x."""
    vals = b + A @ x
    i = int(np.argmin(vals))
    return float(vals[i]), A[i].copy()


def _lp_max(A: np.ndarray, b: np.ndarray, box: float) -> float:
    """max_x min_i b_i + A_i.x over |x_j| <= box, an LP in (x, z): maximise z, z - A_i.x <= b_i (SciPy's
    HiGHS: highspy's global thread pool, once started, fails the exact solver's threads=1 solves)."""
    m, d = A.shape
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.c_[-A, np.ones(m)], b_ub=b,
                  bounds=[(-box, box)] * d + [(None, None)], method="highs")
    assert res.status == 0
    return -float(res.fun)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bundle_reaches_the_maximum_of_a_piecewise_linear_function(seed: int) -> None:
    """Two blocks of very different scales (as congestion and station prices): the bundle ends within
    0.1 % of the LP maximum in 60 evaluations, the centre's value never falls and is its value there
    (a trial point that rises by less than SERIOUS_SHARE of the prediction is not taken), and Polyak
    steps with the same first step, in the same evaluations, end lower."""
    rng = np.random.default_rng(seed)
    d1, d2, m = 6, 4, 40
    A = np.c_[rng.normal(size=(m, d1)) * 10.0, rng.normal(size=(m, d2))]
    b = rng.normal(size=m) * 5.0
    # bounded: the maximum is attained where |x| stays below the box
    A = np.r_[A, 5 * np.eye(d1 + d2) * 10, -5 * np.eye(d1 + d2) * 10]
    b = np.r_[b, np.full(2 * (d1 + d2), 100.0)]
    best = _lp_max(A, b, 1e3)

    def split(x: np.ndarray) -> list[np.ndarray]:
        return [x[:d1], x[d1:]]

    x0 = np.zeros(d1 + d2)
    f0, g0 = _pwl(A, b, x0)
    rise = 0.5 * (best - f0)
    bundle = ProximalBundle.start(split(x0), f0, split(g0), rise)
    seen = [f0]
    for _ in range(59):
        x = np.concatenate(bundle.trial())
        fx, gx = _pwl(A, b, x)
        seen.append(fx)
        before = bundle.value
        took = bundle.observe(fx, split(gx))
        assert bundle.value == (fx if took else before)
        assert before <= bundle.value <= max(seen)
        assert _pwl(A, b, np.concatenate(bundle.center))[0] == pytest.approx(bundle.value)
    assert bundle.value <= best + 1e-9 * abs(best)
    assert bundle.value >= best - 1e-3 * max(1.0, abs(best))
    # Polyak steps, each block by its own norm, the step halved after 3 without a better value
    x, theta, stall, top = x0.copy(), 1.0, 0, f0
    fx, gx = f0, g0
    for _ in range(59):
        parts = split(gx)
        x = x + np.concatenate([theta * rise / max(float(p @ p), 1e-12) * p for p in parts])
        fx, gx = _pwl(A, b, x)
        if fx > top:
            top, stall = fx, 0
        else:
            stall += 1
            if stall >= 3:
                theta, stall = 0.5 * theta, 0
    assert top < bundle.value


def test_a_block_without_a_first_subgradient_gets_a_finite_step() -> None:
    """A block whose first subgradient is zero gets the step length of both blocks together (rise over
    their squared norm), not rise / 0, and later cuts in it move it by finite steps."""
    g = [np.array([3.0, 4.0]), np.zeros(3)]
    bundle = ProximalBundle.start([np.zeros(2), np.zeros(3)], 10.0, g, rise=5.0)
    assert bundle.t[0] == pytest.approx(5.0 / 25.0) and bundle.t[1] == pytest.approx(5.0 / 25.0)
    bundle.trial()
    bundle.observe(9.0, [np.array([-3.0, -4.0]), np.array([1.0, 0.0, 0.0])])
    step = bundle.trial()
    assert all(np.isfinite(x).all() and np.abs(x).max() < 10.0 for x in step)
