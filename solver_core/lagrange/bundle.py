"""A proximal bundle method for the price iterations: maximise the concave dual over (mu, lam).

Polyak subgradient steps use only the last subgradient and zigzag; the dual's cutting-plane model
(every evaluated bound and subgradient so far, each an upper linearisation of the concave dual)
tells where it can still rise. Each trial point maximises that model less a proximal term around
the best point found (the centre), one step length per price block (congestion, stations: their
subgradients differ several-fold in size); it becomes the centre only if the dual rose by a share of
what the model predicted (a serious step), else its cut refines the model (a null step). The step's
quadratic programme over the cuts' weights (a simplex, a few dozen cuts) is solved by SciPy's SLSQP.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

#: a trial point becomes the centre when the dual rose by at least this share of the model's prediction
SERIOUS_SHARE = 0.1
#: a serious step that reaches LONGER_SHARE of the prediction, or LONGER_RUN serious steps in a row
#: (the steps were too short to reach what the model predicts), lengthen the proximal step lengths t
LONGER_SHARE = 0.8
LONGER = 2.0
LONGER_RUN = 3
#: SHORTER_RUN null steps in a row, the last where the dual fell, shorten them (each null step's cut
#: already shortens the next step). Small case `tight_line`, 60 iterations, against the relaxation's
#: best 136.56: 134.24 shortening at every fall, 136.27 after two in a row, 136.52 never (but with
#: larger falls early at 1000 Irish cars, where only 10-20 iterations fit)
SHORTER = 0.5
SHORTER_RUN = 2
#: cuts kept at most (those the last step used are kept first, then the newest)
MAX_CUTS = 40
#: one step's QP: SLSQP's tolerance on the scaled objective, and its iteration limit
QP_TOLERANCE = 1e-12
QP_ITERATIONS = 500


def simplex_qp(Q: np.ndarray, e: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """argmin over the unit simplex of 1/2 a'Qa + e'a (Q positive semi-definite), by SciPy's SLSQP from
    `start`, on the problem scaled to unit size (2-3 ms on average for up to 40 cuts). HiGHS's QP
    solver stopped short of the optimum on such problems (eigenvalues 1e3 to 1.5e6), and projected
    gradient steps (FISTA) took up to 0.3 s on them."""
    n = e.size
    scale = max(float(np.abs(Q).max(initial=0.0)), float(np.abs(e).max(initial=0.0)))
    if n == 1 or not scale > 0:
        return np.full(n, 1.0 / n)
    Q, e = Q / scale, e / scale
    x0 = np.full(n, 1.0 / n) if start is None or start.size != n or not start.sum() > 0 else start / start.sum()
    res = minimize(lambda a: 0.5 * a @ Q @ a + e @ a, x0, jac=lambda a: Q @ a + e, method="SLSQP",
                   bounds=[(0.0, 1.0)] * n,
                   constraints=[{"type": "eq", "fun": lambda a: a.sum() - 1.0, "jac": lambda a: np.ones(n)}],
                   options={"ftol": QP_TOLERANCE, "maxiter": QP_ITERATIONS})
    a = np.clip(np.asarray(res.x, dtype=float), 0.0, None)
    return a / a.sum() if a.sum() > 0 else np.full(n, 1.0 / n)


@dataclass
class ProximalBundle:
    """The cuts f_i + g_i.(x - x_i) of the dual at the points evaluated so far, kept as their values
    at the centre (`lin`) and their subgradients per block, with the blocks' Gram matrices."""

    center: list[np.ndarray]  # best point: one price array per block
    value: float  # the dual at the centre
    t: np.ndarray  # per block, the proximal step length (the proximal term is |x - centre|^2 / 2t)
    grads: list[list[np.ndarray]] = field(default_factory=list)  # [cut][block] flat subgradient
    lin: list[float] = field(default_factory=list)
    gram: list[np.ndarray] = field(default_factory=list)  # per block, cuts x cuts
    step: list[np.ndarray] | None = None  # the last trial point's offset from the centre
    predicted: float = 0.0  # the model's rise at that trial point
    used: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the last step's cut weights
    run: int = 0  # serious steps in a row (> 0) or null steps in a row (< 0) since t last changed
    ids: list[int] = field(default_factory=list)  # each held cut's number, in the order cuts were added (from 0)
    added: int = 0  # cuts added so far

    @classmethod
    def start(cls, point: list[np.ndarray], value: float, grad: list[np.ndarray], rise: float) -> ProximalBundle:
        """A bundle of the first evaluation, with step lengths making its first step the Polyak step
        towards a dual `rise` above it in each block (the block's share of the subgradient alone)."""
        norms = np.array([float((g**2).sum()) for g in grad])
        # a block whose first subgradient is zero gets the step length of all blocks together (not
        # rise / 0: its later cuts would be scaled without bound)
        norms = np.where(norms > 0, norms, max(float(norms.sum()), 1e-12))
        bundle = cls([p.copy() for p in point], value, rise / norms,
                     gram=[np.zeros((0, 0)) for _ in point])
        bundle._add_cut(value, grad, [np.zeros_like(p) for p in point])
        return bundle

    def _add_cut(self, value: float, grad: list[np.ndarray], offset: list[np.ndarray]) -> None:
        """The cut of the dual `value` and subgradient `grad` at the centre plus `offset`."""
        flat = [g.reshape(-1).astype(float) for g in grad]
        self.lin.append(value - sum(float(g @ d.reshape(-1)) for g, d in zip(flat, offset, strict=True)))
        for b, g in enumerate(flat):
            cross = np.array([float(old[b] @ g) for old in self.grads] + [float(g @ g)])
            n = cross.size
            grown = np.zeros((n, n))
            grown[: n - 1, : n - 1] = self.gram[b]
            grown[n - 1, :], grown[:, n - 1] = cross, cross
            self.gram[b] = grown
        self.grads.append(flat)
        self.ids.append(self.added)
        self.added += 1

    def observe(self, value: float, grad: list[np.ndarray]) -> bool:
        """The dual and a subgradient at the last trial point: its cut is added; it becomes the centre
        when the rise is serious. Returns whether it did."""
        assert self.step is not None
        self._add_cut(value, grad, self.step)
        rise = value - self.value
        serious = rise >= SERIOUS_SHARE * self.predicted
        if serious:
            offset = [d.reshape(-1) for d in self.step]
            self.lin = [lin + sum(float(g[b] @ offset[b]) for b in range(len(offset)))
                        for lin, g in zip(self.lin, self.grads, strict=True)]
            self.center = [c + d for c, d in zip(self.center, self.step, strict=True)]
            self.value = value
            self.run = max(self.run, 0) + 1
            if rise >= LONGER_SHARE * self.predicted or self.run >= LONGER_RUN:
                self.t, self.run = self.t * LONGER, 0
        else:
            self.run = min(self.run, 0) - 1
            if rise < 0 and self.run <= -SHORTER_RUN:
                self.t, self.run = self.t * SHORTER, 0
        self._prune()
        return serious

    def _prune(self) -> None:
        """Keep at most MAX_CUTS: the newest, those the last step used, then the most recent others."""
        n = len(self.grads)
        if n <= MAX_CUTS:
            return
        weights = np.zeros(n)
        weights[: self.used.size] = self.used
        used = weights > 1e-9
        used[-1] = True
        order = sorted(range(n), key=lambda i: (not used[i], -i))
        keep = np.array(sorted(order[:MAX_CUTS]))
        self.grads = [self.grads[i] for i in keep]
        self.ids = [self.ids[i] for i in keep]
        self.lin = [self.lin[i] for i in keep]
        self.gram = [m[np.ix_(keep, keep)] for m in self.gram]
        self.used = weights[keep][:-1]  # the next QP starts from the last weights (the newest cut at 0)

    def trial(self) -> list[np.ndarray]:
        """The next point to evaluate: the centre plus the step maximising the model less the
        proximal term; `predicted` is the model's rise there."""
        e = np.maximum(np.array(self.lin) - self.value, 0.0)  # each cut's error at the centre (float noise: >= 0)
        Q = sum(t * m for t, m in zip(self.t, self.gram, strict=True))
        a = simplex_qp(Q, e, None if self.used.size != e.size - 1 else np.r_[self.used, 0.0])
        self.used = a
        self.step = [t * sum(w * g[b] for w, g in zip(a, self.grads, strict=True) if w > 0).reshape(c.shape)
                     for b, (t, c) in enumerate(zip(self.t, self.center, strict=True))]
        self.predicted = float(np.min(e + Q @ a))
        return [c + d for c, d in zip(self.center, self.step, strict=True)]

    def weighted(self) -> list[tuple[int, float]]:
        """(cut number, weight) of the cuts the last step combined (`used`, positive weights only): the
        same weights over the evaluations' primal points (the cars' plans) approximate the primal of
        the dual maximised (`lagrange.primal`)."""
        if self.used.size != len(self.ids):  # no step since the last cut was added
            return []
        return [(i, float(w)) for i, w in zip(self.ids, self.used, strict=True) if w > 0]
