"""Compiled inner loops of the engine (numba): the backward pass over the time layers.

`backward_layers` computes exactly what `Engine._backward_block_numpy` computes (the same float
operations in the same precision, so the tensors agree bit for bit; `tests/test_kernels.py`), without
the gathered temporaries of the numpy version: about 3.5x faster on the Irish network at 1000 cars.
Compiled on first use and cached on disk next to this file (numba's `cache=True`).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def backward_layers(V: np.ndarray, after_wait: np.ndarray, pi: np.ndarray, chc: np.ndarray, ch_row: np.ndarray,
                    gain: np.ndarray, out_pad: np.ndarray, tau: np.ndarray, head: np.ndarray, cons: np.ndarray,
                    dc: np.ndarray, dest: np.ndarray, arr: np.ndarray, first_step: np.ndarray, lmin: int, P: int,
                    L1: int, H: int) -> None:  # pragma: no cover - compiled
    """Fill V[k, n, P + l, g] for k = H-1..0 (V[H] set by the caller): the cheapest of waiting (cost
    pi[g], into `after_wait[k+1]`), charging d levels at a station (chc[row, k, d], into V[k+1] d
    levels up, where the station gains d at level l) and driving an out-edge e (dc[e, k], into
    V[min(k+tau_e, H)] at l - cons_e); INF below lmin, 0 at the group's destination from its arrival
    level. Levels outside 0..L1-1 are the INF padding of V's level axis. States (k, n) with
    k < first_step[n] are left as they are: no car can be there, and a state that one can be in only
    leads to such states (first_step[head] <= first_step[n] + tau_e)."""
    N = V.shape[1]
    G = V.shape[3]
    Dmax = chc.shape[2] - 1
    best = np.empty(G, dtype=V.dtype)
    for k in range(H - 1, -1, -1):
        for n in range(N):
            if k < first_step[n]:
                continue
            s = ch_row[n]
            for l in range(L1):
                li = P + l
                if l < lmin:
                    for g in range(G):
                        V[k, n, li, g] = np.inf
                    continue
                for g in range(G):
                    best[g] = after_wait[k + 1, n, li, g] + pi[g]
                if s >= 0:
                    for d in range(1, min(Dmax, gain[n, l]) + 1):
                        c = chc[s, k, d]
                        for g in range(G):
                            best[g] = min(best[g], V[k + 1, n, li + d, g] + c)
                for j in range(out_pad.shape[1]):
                    e = out_pad[n, j]
                    if e < 0:
                        break
                    t = min(k + tau[e], H)
                    h = head[e]
                    lj = li - cons[e]
                    c = dc[e, k]
                    for g in range(G):
                        best[g] = min(best[g], V[t, h, lj, g] + c)
                for g in range(G):
                    if n == dest[g] and l >= arr[g]:
                        best[g] = 0.0
                    V[k, n, li, g] = best[g]


def warm_up() -> None:
    """Compile (or load from numba's disk cache) the kernel for both value dtypes on a one-node
    problem, so that a long-running process (the service's solver worker, an image build) does not
    pay the compilation inside its first solve's budget."""
    i64 = np.int64
    for f in (np.float32, np.float64):
        V = np.full((2, 1, 3, 1), np.inf, dtype=f)
        V[1, 0, 1, 0] = 0.0
        backward_layers(V, V, np.zeros(1, f), np.zeros((0, 1, 1), f), np.full(1, -1, i64), np.zeros((1, 1), i64),
                        np.full((1, 1), -1, i64), np.ones(0, i64), np.zeros(0, i64), np.zeros(0, i64),
                        np.zeros((0, 1), f), np.zeros(1, i64), np.zeros(1, i64), np.zeros(1, i64), 0, 1, 1, 1)
