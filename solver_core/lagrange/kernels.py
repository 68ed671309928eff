"""Compiled inner loops of the engine (numba): the backward pass over the time layers, the forward
walk of a one-vehicle-type engine, the walk along the waited-steps DP's slices, and the states a
block's cars can be in (`live_states`).

`backward_layers` computes exactly what `Engine._backward_block_numpy` computes on the live states (the
same float operations in the same precision, so the tensors agree bit for bit there and the cars'
values and walks everywhere; `tests/test_kernels.py`), without the gathered temporaries of the numpy
version, which computes every state: about 3.5x faster on the Irish network at 1000 cars (before the
live states).
`backward_one_group` is `backward_layers` for a block of one group (the local search's batches),
vectorised over the levels instead of the groups, and `backward_slabs` for a block of a few groups
(the search's station batches), vectorised over levels x groups; the same values bit for bit.
`forward_walk` is `Engine._simulate_numpy` for one block, car by car instead of vectorised over cars
(the same decisions in the same order, the same costs bit for bit); the local search's small engines
spent most of their time in that one's per-step numpy overhead.
Compiled on first use and cached on disk next to this file (numba's `cache=True`).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, fastmath={"nnan"})
def backward_layers(V: np.ndarray, after_wait: np.ndarray, pi: np.ndarray, chc: np.ndarray, ch_row: np.ndarray,
                    gain: np.ndarray, out_pad: np.ndarray, tau: np.ndarray, head: np.ndarray, cons: np.ndarray,
                    dc: np.ndarray, dest: np.ndarray, arr: np.ndarray, first_step: np.ndarray, live: np.ndarray,
                    lmin: int, P: int, L1: int, H: int, k_top: int) -> None:  # pragma: no cover - compiled
    """Fill V[k, n, P + l, g] for k = k_top-1..0 (V[H] set by the caller; k_top = H for a whole pass,
    less for a span of layers whose later ones are done, `first_step` raised to the span's first:
    `Engine.waited_values` pipelines its slices so): the cheapest of waiting (cost
    pi[g], into `after_wait[k+1]`), charging d levels at a station (chc[row, k, d], into V[k+1] d
    levels up, where the station gains d at level l) and driving an out-edge e (dc[e, k], into
    V[min(k+tau_e, H)] at l - cons_e); INF below lmin, 0 at the group's destination from its arrival
    level. Levels outside 0..L1-1 are the INF padding of V's level axis. States (k, n) with
    k < first_step[n] are left as they are: no car can be there, and a state that one can be in only
    leads to such states (first_step[head] <= first_step[n] + tau_e). So are the states (k, n, l) with
    `live[k, n, l]` False (`live_states`: none of the block's cars can be there, and what one can be in
    leads only to live states).
    Each option's minimum is written to the other row of `best` (read one row, write the other), never
    back to the row it read: LLVM turns `best[g] = min(best[g], x)` into a compare and a masked store
    (vmaskmovps), which AMD EPYC (Zen 3, AVX2) executes slowly; two rows compile to vminps and plain
    stores. Compiled assuming no NaN (`fastmath={"nnan"}`: np.minimum needs no NaN test). No NaN
    arises: the values are finite or +INF and every cost added to them finite or +INF. One pass over
    all states at 1000 Irish cars (64 groups) on Zen 3: 12.9-13.4 ms, against 16.9-18.3 ms for one row
    without nnan and 39 ms for one row with it (Sioux Falls: 2.5 ms at 32 groups, against 3.1-3.6 and
    6.7 ms at 24; Chicago-Sketch: 91 ms at 32, against 97.5-105 and 181 ms at 24); the same values bit
    for bit."""
    N = V.shape[1]
    G = V.shape[3]
    Dmax = chc.shape[2] - 1
    best = np.empty((2, G), dtype=V.dtype)
    for k in range(k_top - 1, -1, -1):
        for n in range(N):
            if k < first_step[n]:
                continue
            s = ch_row[n]
            for l in range(L1):
                if not live[k, n, l]:
                    continue
                li = P + l
                if l < lmin:
                    for g in range(G):
                        V[k, n, li, g] = np.inf
                    continue
                r = 0  # the row of `best` that holds the cheapest option so far
                cur = best[0]
                for g in range(G):
                    cur[g] = after_wait[k + 1, n, li, g] + pi[g]
                if s >= 0:
                    for d in range(1, min(Dmax, gain[n, l]) + 1):
                        c = chc[s, k, d]
                        cur, nxt = best[r], best[1 - r]
                        for g in range(G):
                            nxt[g] = np.minimum(cur[g], V[k + 1, n, li + d, g] + c)
                        r = 1 - r
                for j in range(out_pad.shape[1]):
                    e = out_pad[n, j]
                    if e < 0:
                        break
                    t = min(k + tau[e], H)
                    h = head[e]
                    lj = li - cons[e]
                    c = dc[e, k]
                    cur, nxt = best[r], best[1 - r]
                    for g in range(G):
                        nxt[g] = np.minimum(cur[g], V[t, h, lj, g] + c)
                    r = 1 - r
                cur = best[r]
                for g in range(G):
                    x = cur[g]
                    if n == dest[g] and l >= arr[g]:
                        x = 0.0
                    V[k, n, li, g] = x


@njit(cache=True, nogil=True, fastmath={"nnan"})
def backward_one_group(V: np.ndarray, after_wait: np.ndarray, pi: np.ndarray, chc: np.ndarray, ch_row: np.ndarray,
                       gain: np.ndarray, out_pad: np.ndarray, tau: np.ndarray, head: np.ndarray, cons: np.ndarray,
                       dc: np.ndarray, dest: np.ndarray, arr: np.ndarray, first_step: np.ndarray, live: np.ndarray,
                       lmin: int, P: int, L1: int, H: int, k_top: int) -> None:  # pragma: no cover - compiled
    """`backward_layers` for a block of one group, its tensors given as V[k, n, level] (the group axis
    dropped, so the levels are contiguous), vectorised over the levels instead of the groups: each
    option of a (step, node) is one pass over the span of its live levels (a charge of d levels over
    the whole span, taken where the station gains at least d), and the live levels take the minimum;
    the others in the span are read but their results dropped (they keep their values). The same
    sums and minima as `backward_layers`, option by option in the same order, so the same values bit
    for bit. Every loop indexes slices by its range variable: an index such as `P + l - cons[e]` would
    be checked for wrapping around, which keeps LLVM from vectorising the loop. The local search
    re-plans one destination group at a time."""
    N = V.shape[1]
    Dmax = chc.shape[2] - 1
    best = np.empty((2, L1), dtype=V.dtype)
    p0 = pi[0]
    d0, a0 = dest[0], arr[0]
    # gains and charge sizes compared in the values' width, so the charge loop vectorises
    gains = gain.astype(V.dtype)
    sizes = np.arange(Dmax + 1).astype(V.dtype)
    for k in range(k_top - 1, -1, -1):
        for n in range(N):
            if k < first_step[n]:
                continue
            lo, hi = L1, 0  # the live levels lie in lo..hi-1
            for l in range(L1):
                if live[k, n, l]:
                    lo, hi = min(lo, l), l + 1
            if lo >= hi:
                continue
            m = hi - lo
            cur = best[0, lo:hi]
            src = after_wait[k + 1, n, P + lo: P + hi]
            for i in range(m):
                cur[i] = src[i] + p0
            r = 0
            s = ch_row[n]
            if s >= 0:
                g_n = gains[n, lo:hi]
                for d in range(1, Dmax + 1):
                    c, size = chc[s, k, d], sizes[d]
                    cur, nxt = best[r, lo:hi], best[1 - r, lo:hi]
                    src = V[k + 1, n, P + lo + d: P + hi + d]
                    for i in range(m):
                        y = np.minimum(cur[i], src[i] + c)
                        nxt[i] = y if g_n[i] >= size else cur[i]
                    r = 1 - r
            for j in range(out_pad.shape[1]):
                e = out_pad[n, j]
                if e < 0:
                    break
                t = min(k + tau[e], H)
                lj = P - cons[e]
                c = dc[e, k]
                cur, nxt = best[r, lo:hi], best[1 - r, lo:hi]
                src = V[t, head[e], lj + lo: lj + hi]
                for i in range(m):
                    nxt[i] = np.minimum(cur[i], src[i] + c)
                r = 1 - r
            cur = best[r, lo:hi]
            out = V[k, n, P + lo: P + hi]
            alive = live[k, n, lo:hi]
            top = m if n != d0 else max(0, a0 - lo)  # from here on the destination's levels (value 0)
            floor = max(0, lmin - lo)  # below it INF
            for i in range(m):
                x = cur[i]
                if i >= top:
                    x = 0.0
                if i < floor:
                    x = np.inf
                out[i] = x if alive[i] else out[i]


def live_states(start_step: np.ndarray, start_node: np.ndarray, start_level: np.ndarray, ch_row: np.ndarray,
                gain: np.ndarray, Dmax: int, out_pad: np.ndarray, tau: np.ndarray, head: np.ndarray,
                cons: np.ndarray, H: int, N: int, L1: int) -> np.ndarray:
    """The states (k < H, n, l) that some car starting at (start_step, start_node, start_level) can be
    in: its start and, from a live state, every state `backward_layers` reads there (waiting, charging
    d <= min(Dmax, gain) levels at a station, driving an out-edge), so that a pass over the live states
    alone uses no other (only the horizon's layer, and the level padding; `backward_one_group` reads
    the non-live levels beside live ones and drops what it read there). A car's walk, from its start
    along such moves, stays in them. Up to 64 levels a node's live levels are one 64-bit word
    (`live_states_by_bits`: 0.04-0.14 ms against 0.3-1.4 ms state by state for an engine at Irish and
    Sioux Falls; the local search builds one for nearly every batch it re-plans)."""
    args = (start_step, start_node, start_level, ch_row, gain, Dmax, out_pad, tau, head, cons, H, N, L1)
    return live_states_by_bits(*args) if L1 <= 64 else live_states_by_level(*args)


@njit(cache=True, nogil=True)
def live_states_by_bits(start_step: np.ndarray, start_node: np.ndarray, start_level: np.ndarray, ch_row: np.ndarray,
                        gain: np.ndarray, Dmax: int, out_pad: np.ndarray, tau: np.ndarray, head: np.ndarray,
                        cons: np.ndarray, H: int, N: int, L1: int) -> np.ndarray:  # pragma: no cover - compiled
    """`live_states` for L1 <= 64 levels, the live levels of each (k, n) as the bits of one word:
    waiting keeps them, driving shifts them down by the edge's consumption, charging d levels shifts
    those where the station gains d up by d."""
    one = np.uint64(1)
    ups = np.zeros((N, Dmax + 1), np.uint64)  # levels l with gain[n, l] >= d and l + d < L1
    for n in range(N):
        if ch_row[n] >= 0:
            for d in range(1, Dmax + 1):
                for l in range(L1 - d):
                    if gain[n, l] >= d:
                        ups[n, d] |= one << np.uint64(l)
    bits = np.zeros((H, N), np.uint64)
    for c in range(start_step.size):
        if start_step[c] < H:
            bits[start_step[c], start_node[c]] |= one << np.uint64(start_level[c])
    for k in range(H):
        for n in range(N):
            m = bits[k, n]
            if m == 0:
                continue
            if k + 1 < H:
                bits[k + 1, n] |= m
                if ch_row[n] >= 0:
                    for d in range(1, Dmax + 1):
                        bits[k + 1, n] |= (m & ups[n, d]) << np.uint64(d)
            for j in range(out_pad.shape[1]):
                e = out_pad[n, j]
                if e < 0:
                    break
                t = k + tau[e]
                if t < H and cons[e] < L1:
                    bits[t, head[e]] |= m >> np.uint64(cons[e])
    live = np.zeros((H, N, L1), np.bool_)
    for k in range(H):
        for n in range(N):
            m = bits[k, n]
            if m != 0:
                for l in range(L1):
                    live[k, n, l] = ((m >> np.uint64(l)) & one) != 0
    return live


@njit(cache=True, nogil=True)
def live_states_by_level(start_step: np.ndarray, start_node: np.ndarray, start_level: np.ndarray,
                         ch_row: np.ndarray, gain: np.ndarray, Dmax: int, out_pad: np.ndarray, tau: np.ndarray,
                         head: np.ndarray, cons: np.ndarray, H: int, N: int,
                         L1: int) -> np.ndarray:  # pragma: no cover - compiled
    """`live_states` state by state (any number of levels; the bitwise version's cross-check)."""
    live = np.zeros((H, N, L1), np.bool_)
    for c in range(start_step.size):
        if start_step[c] < H:
            live[start_step[c], start_node[c], start_level[c]] = True
    for k in range(H):
        for n in range(N):
            s = ch_row[n]
            for l in range(L1):
                if not live[k, n, l]:
                    continue
                if k + 1 < H:
                    live[k + 1, n, l] = True
                    if s >= 0:
                        for d in range(1, min(Dmax, gain[n, l]) + 1):
                            if l + d < L1:
                                live[k + 1, n, l + d] = True
                for j in range(out_pad.shape[1]):
                    e = out_pad[n, j]
                    if e < 0:
                        break
                    t = k + tau[e]
                    lj = l - cons[e]
                    if t < H and lj >= 0:
                        live[t, head[e], lj] = True
    return live


#: decision kinds (as `lagrange.core`'s K_*; core imports this module, so they are repeated here)
_DRIVE, _CHARGE, _WAIT, _ARRIVE, _END = 0, 1, 2, 3, 4


@njit(cache=True, nogil=True)
def _record(rows: np.ndarray, r: int, c: int, k: int, kind: int, arg: int, node: int,
            level: int) -> int:  # pragma: no cover - compiled
    rows[r, 0] = c
    rows[r, 1] = k
    rows[r, 2] = kind
    rows[r, 3] = arg
    rows[r, 4] = node
    rows[r, 5] = level
    return r + 1


@njit(cache=True, nogil=True)
def forward_walk(V: np.ndarray, P: int, group: np.ndarray, node: np.ndarray, level: np.ndarray, tnext: np.ndarray,
                 done: np.ndarray, dest: np.ndarray, arr: np.ndarray, w0: np.ndarray, W: np.ndarray,
                 pi: np.ndarray, true_wait: bool, w_wait: float, out_pad: np.ndarray, tau: np.ndarray,
                 head: np.ndarray, cons: np.ndarray, dc_l: np.ndarray, dc_r: np.ndarray, ch_row: np.ndarray,
                 gain: np.ndarray, cc: np.ndarray, lam_ch: np.ndarray, capacity: bool, priority: np.ndarray,
                 cap_left: np.ndarray, st_row: np.ndarray, vctg: np.ndarray, H: int, sep: np.ndarray,
                 dv: np.ndarray, U: np.ndarray, rows: np.ndarray) -> int:  # pragma: no cover - compiled
    """Walk every car forward from (node, level, tnext) along its cheapest move under V (one block):
    wait (pi[group] or, with `true_wait`, w_wait*(2(w0+W)+1)), drive (priced dc_l, paid dc_r) or charge
    (cc + lam_ch); with `capacity`, where more cars want a station's plugs than `cap_left[node, k]`,
    those who lose most by not charging keep them (ties: `priority`, then car order) and the rest
    take their best other move. Fills sep, dv, U, W, the decision rows (car, k, kind, arg, node,
    level) in `Engine._simulate_numpy`'s order, and returns how many rows it wrote."""
    n = group.size
    Lp = V.shape[2]
    Dmax = cc.shape[2] - 1
    act = np.empty(n, np.int64)
    v_wait = np.empty(n)
    v_drive = np.empty(n)
    e_drive = np.empty(n, np.int64)
    v_ch = np.empty(n)
    d_ch = np.empty(n, np.int64)
    want = np.empty(n, np.bool_)  # set for every active car before it is read
    wl = np.empty(n, np.int64)
    regret = np.empty(n)
    nr = 0
    for k in range(H + 1):
        m = 0
        for c in range(n):
            if not done[c] and tnext[c] == k:
                act[m] = c
                m += 1
        if m == 0:
            continue
        m2 = 0
        for i in range(m):
            c = act[i]
            if node[c] == dest[c] and level[c] >= arr[c]:
                done[c] = True
                nr = _record(rows, nr, c, k, _ARRIVE, 0, node[c], level[c])
            else:
                act[m2] = c
                m2 += 1
        m = m2
        if m == 0:
            continue
        if k == H:
            for i in range(m):
                c = act[i]
                sep[c] += vctg[node[c], level[c], group[c]]
                done[c] = True
                nr = _record(rows, nr, c, k, _END, 0, node[c], level[c])
            continue
        nw = 0
        for i in range(m):
            c = act[i]
            g, nn, ll = group[c], node[c], level[c]
            wc = w_wait * (2 * (w0[c] + W[c]) + 1) if true_wait else pi[g]
            v_wait[i] = wc + V[k + 1, nn, P + ll, g]
            e0 = out_pad[nn, 0]
            best, be = np.inf, (e0 if e0 >= 0 else 0)
            for j in range(out_pad.shape[1]):
                e = out_pad[nn, j]
                if e < 0:
                    break
                t = min(k + tau[e], H)
                val = dc_l[e, k] + V[t, head[e], P + ll - cons[e], g]
                if val < best:
                    best, be = val, e
            v_drive[i] = best
            e_drive[i] = be
            vc, dd = np.inf, 0
            r = ch_row[nn]
            if r >= 0 and Dmax > 0:
                gl = gain[nn, ll]
                for d in range(1, Dmax + 1):
                    if gl < d:
                        break
                    cand = cc[r, k, d] + lam_ch[r, k] + V[k + 1, nn, min(P + ll + d, Lp - 1), g]
                    if cand < vc:
                        vc, dd = cand, d
            v_ch[i] = vc
            d_ch[i] = dd
            v_non = min(v_wait[i], v_drive[i])
            want[i] = vc < v_non
            if want[i]:
                regret[i] = v_non - vc
                wl[nw] = i
                nw += 1
        if capacity:
            # rank of each wanting car among those at its node: larger regret first, then priority,
            # then car order (the numpy version's stable lexsort); ranks from the whole wanting set
            deny = np.zeros(nw, np.bool_)
            for a in range(nw):
                i = wl[a]
                nn = node[act[i]]
                rank = 0
                for b in range(nw):
                    j = wl[b]
                    if b == a or node[act[j]] != nn:
                        continue
                    if regret[j] > regret[i] or (regret[j] == regret[i] and (
                            priority[act[j]] < priority[act[i]]
                            or (priority[act[j]] == priority[act[i]] and b < a))):
                        rank += 1
                deny[a] = rank >= cap_left[nn, k]
            for a in range(nw):
                if deny[a]:
                    want[wl[a]] = False
        for i in range(m):  # charges
            if want[i]:
                c = act[i]
                nn, d = node[c], d_ch[i]
                sep[c] += cc[ch_row[nn], k, d]
                U[st_row[nn], k] += 1
                nr = _record(rows, nr, c, k, _CHARGE, d, nn, level[c])
                level[c] += d
                tnext[c] = k + 1
        for i in range(m):  # waits
            if not want[i] and v_wait[i] <= v_drive[i]:
                c = act[i]
                W[c] += 1
                tnext[c] = k + 1
                nr = _record(rows, nr, c, k, _WAIT, 0, node[c], level[c])
        for i in range(m):  # drives
            if not want[i] and not v_wait[i] <= v_drive[i]:
                if not np.isfinite(v_drive[i]):
                    raise RuntimeError("a car has no finite move (model inconsistency)")
                c = act[i]
                e = e_drive[i]
                end = min(k + tau[e], H)
                sep[c] += dc_r[e, k]
                dv[e, k] += 1.0
                dv[e, end] -= 1.0
                nr = _record(rows, nr, c, k, _DRIVE, e, node[c], level[c])
                level[c] -= cons[e]
                node[c] = head[e]
                tnext[c] = k + tau[e]
                if k + tau[e] > H:
                    sep[c] += vctg[node[c], level[c], group[c]]
                    done[c] = True
    return nr


@njit(cache=True, nogil=True)
def waited_walk(slices: np.ndarray, P: int, cars: np.ndarray, group: np.ndarray, start_node: np.ndarray,
                start_level: np.ndarray, start_step: np.ndarray, w0: np.ndarray, dest: np.ndarray, arr: np.ndarray,
                skip: np.ndarray, w_wait: float, out_pad: np.ndarray, cons: np.ndarray, lmin: int, tau: np.ndarray,
                head: np.ndarray, dc: np.ndarray, ch_row: np.ndarray, gain: np.ndarray, cc: np.ndarray,
                lam_ch: np.ndarray, H: int, tail: np.ndarray, rows: np.ndarray) -> int:  # pragma: no cover - compiled
    """`waited.walk_waited` without a capacity (`used` None) for the `cars` of one block, into `rows`;
    returns the rows written. `slices[s]` is the block's value tensor for s waited steps; each car's
    cheapest move is chosen as `waited.best_move` does (wait first, then the out-edges in order, then
    charges of 1, 2, ... levels; a later move only if strictly cheaper; the same float operations).
    A waiting step from slice cap costs tail[group] where that array is not empty (the slices' own
    price), else its true increment."""
    cap = slices.shape[0] - 1
    r = 0
    for i in range(cars.size):
        if skip[i]:
            continue  # the whole horizon on its first edge: nothing to decide
        c = cars[i]
        g = group[c]
        node, level, k, waited = start_node[c], start_level[c], start_step[c], w0[c]
        while True:
            if node == dest[c] and level >= arr[c]:
                r = _record(rows, r, c, k, 3, 0, node, level)  # arrive
                break
            if k >= H:
                r = _record(rows, r, c, k, 4, 0, node, level)  # end of the horizon
                break
            s = min(waited, cap)
            wc = tail[g] if tail.size and waited >= cap else w_wait * (2 * waited + 1)
            best_v = wc + np.float64(slices[min(s + 1, cap), k + 1, node, P + level, g])
            kind, arg = 2, 0  # wait
            for j in range(out_pad.shape[1]):
                e = out_pad[node, j]
                if e < 0:
                    break
                lv = level - cons[e]
                if lv < lmin:
                    continue
                t = min(k + tau[e], H)
                v = dc[e, k] + np.float64(slices[s, t, head[e], P + lv, g])
                if v < best_v:
                    best_v, kind, arg = v, 0, e  # drive
            rr = ch_row[node]
            if rr >= 0:
                for d in range(1, gain[node, level] + 1):
                    v = (cc[rr, k, d] + lam_ch[rr, k]) + np.float64(slices[s, k + 1, node, P + level + d, g])
                    if v < best_v:
                        best_v, kind, arg = v, 1, d  # charge
            if not np.isfinite(best_v):
                raise RuntimeError("a car has no finite move (model inconsistency)")
            r = _record(rows, r, c, k, kind, arg, node, level)
            if kind == 2:
                waited += 1
                k += 1
            elif kind == 1:
                level += arg
                k += 1
            else:
                level -= cons[arg]
                k += tau[arg]
                node = head[arg]
                if k > H:  # still on the edge at the horizon: its terminal cost is priced by `evaluate`
                    break
    return r


def warm_up() -> None:
    """Compile (or load from numba's disk cache) every kernel here, for both value dtypes, on a
    one-node problem, so that a long-running process (the service's solver worker, an image build)
    does not pay the compilation inside its first solve's budget (`tests/test_kernels.py` checks that
    none is left out)."""
    i64 = np.int64
    for f in (np.float32, np.float64):
        V = np.full((2, 1, 3, 1), np.inf, dtype=f)
        V[1, 0, 1, 0] = 0.0
        for kernel, W in ((backward_layers, V), (backward_one_group, V[..., 0])):
            kernel(W, W, np.zeros(1, f), np.zeros((0, 1, 1), f), np.full(1, -1, i64), np.zeros((1, 1), i64),
                   np.full((1, 1), -1, i64), np.ones(0, i64), np.zeros(0, i64), np.zeros(0, i64),
                   np.zeros((0, 1), f), np.zeros(1, i64), np.zeros(1, i64), np.zeros(1, i64),
                   np.ones((1, 1, 1), np.bool_), 0, 1, 1, 1, 1)
        one, none = np.zeros(1, i64), np.zeros(0, i64)
        forward_walk(V, 1, one, one.copy(), one.copy(), one.copy(), np.zeros(1, np.bool_), one, one, one, one.copy(),
                     np.zeros(1), True, 0.1, np.full((1, 1), -1, i64), none, none, none, np.zeros((0, 1)),
                     np.zeros((0, 1)), np.full(1, -1, i64), np.zeros((1, 1), i64), np.zeros((0, 1, 1)),
                     np.zeros((0, 1)), True, one, np.zeros((1, 1), i64), np.full(1, -1, i64), np.zeros((1, 1, 1)), 1,
                     np.zeros(1), np.zeros((0, 2)), np.zeros((0, 1), i64), np.empty((3, 6), i64))
        waited_walk(V[None], 1, one, one, one, np.ones(1, i64), one, one, one, one, np.zeros(1, np.bool_), 0.1,
                    np.full((1, 1), -1, i64), none, 0, none, none, np.zeros((0, 1)), np.full(1, -1, i64),
                    np.zeros((1, 3), i64), np.zeros((0, 1, 1)), np.zeros((0, 1)), 1, np.zeros(0), np.empty((3, 6), i64))
        G = 2  # the slab pass over a block of two groups, V[k, n, level * G + g]
        S = np.full((2, 1, 3 * G), np.inf, dtype=f)
        backward_slabs(S, S, np.zeros(G, f), np.zeros((0, 1, 1), f), np.full(1, -1, i64), np.zeros((1, G), f),
                       np.full((1, 1), -1, i64), none, none, none, np.zeros((0, 1), f), np.zeros((1, G), np.bool_),
                       np.zeros(1, i64), np.ones((1, 1, 1), np.bool_), 0, 1, 1, 1, G, 1)
    for live in (live_states_by_bits, live_states_by_level):
        live(one, one, one, np.full(1, -1, i64), np.zeros((1, 1), i64), 0, np.full((1, 1), -1, i64), none, none, none,
             1, 1, 1)
    evaluate_rows(np.zeros((0, 6), i64), one, 1, 1, none, none, np.zeros((0, 1)), none, np.zeros((1, 1, 1)), one,
                  np.zeros((0, 1, 1)), np.full(1, -1, i64), np.full(1, -1, i64), 0, np.full(1, -1, i64), one, one, one,
                  0.1, 0.1)
    priced_drive_costs(np.zeros((0, 1)), np.zeros((0, 1)), np.zeros((0, 1), i64))


@njit(cache=True, nogil=True, fastmath={"nnan"})
def backward_slabs(V: np.ndarray, after_wait: np.ndarray, pi_rep: np.ndarray, chc: np.ndarray, ch_row: np.ndarray,
                   gain_rep: np.ndarray, out_pad: np.ndarray, tau: np.ndarray, head: np.ndarray, cons: np.ndarray,
                   dc: np.ndarray, at_dest: np.ndarray, first_step: np.ndarray, live: np.ndarray, lmin: int,
                   P: int, L1: int, H: int, G: int, k_top: int) -> None:  # pragma: no cover - compiled
    """`backward_layers` for a block of a few groups, each option of a (step, node) taken over its
    whole slab of live levels x groups at once: V and `after_wait` given as V[k, n, level * G + g] (a
    level's groups contiguous, so a span of levels is one contiguous run), `pi_rep` the waiting prices
    repeated for every level, `gain_rep[n, l * G + g]` the station's gain at level l (in V's dtype),
    `at_dest[n, l * G + g]` whether group g's trip ends at (n, l). A charge of d levels is taken over
    the whole span, where the station gains at least d; the live levels take the minimum, the others
    in the span are read but left as they are. With few groups `backward_layers` spends its time on
    each option's setup, level by level (a pass over 8 groups of the Irish network costs half of one
    over 64); here that setup is once per (step, node). The same sums and minima as
    `backward_layers`, option by option in the same order, so the same values bit for bit."""
    N = V.shape[1]
    Dmax = chc.shape[2] - 1
    best = np.empty((2, L1 * G), dtype=V.dtype)
    sizes = np.arange(Dmax + 1).astype(gain_rep.dtype)
    for k in range(k_top - 1, -1, -1):
        for n in range(N):
            if k < first_step[n]:
                continue
            lo, hi = L1, 0  # the live levels lie in lo..hi-1
            for l in range(L1):
                if live[k, n, l]:
                    lo, hi = min(lo, l), l + 1
            if lo >= hi:
                continue
            a, b = (P + lo) * G, (P + hi) * G
            m = b - a
            cur = best[0, :m]
            src = after_wait[k + 1, n, a:b]
            p = pi_rep[:m]
            for i in range(m):
                cur[i] = src[i] + p[i]
            r = 0
            s = ch_row[n]
            if s >= 0:
                g_n = gain_rep[n, lo * G: hi * G]
                for d in range(1, Dmax + 1):
                    c, size = chc[s, k, d], sizes[d]
                    cur, nxt = best[r, :m], best[1 - r, :m]
                    src = V[k + 1, n, a + d * G: b + d * G]
                    for i in range(m):
                        y = np.minimum(cur[i], src[i] + c)
                        nxt[i] = y if g_n[i] >= size else cur[i]
                    r = 1 - r
            for j in range(out_pad.shape[1]):
                e = out_pad[n, j]
                if e < 0:
                    break
                t = min(k + tau[e], H)
                shift = cons[e] * G
                c = dc[e, k]
                cur, nxt = best[r, :m], best[1 - r, :m]
                src = V[t, head[e], a - shift: b - shift]
                for i in range(m):
                    nxt[i] = np.minimum(cur[i], src[i] + c)
                r = 1 - r
            for l in range(lo, hi):
                if not live[k, n, l]:
                    continue
                out = V[k, n, (P + l) * G: (P + l + 1) * G]
                if l < lmin:
                    for g in range(G):
                        out[g] = np.inf
                    continue
                cur = best[r, (l - lo) * G: (l - lo + 1) * G]
                ends = at_dest[n, l * G: (l + 1) * G]
                for g in range(G):
                    out[g] = 0.0 if ends[g] else cur[g]


@njit(cache=True, nogil=True)
def evaluate_rows(rows: np.ndarray, cars: np.ndarray, n: int, H: int, tau: np.ndarray, head: np.ndarray,
                  dc0: np.ndarray, cons: np.ndarray, vctg: np.ndarray, group: np.ndarray, cc: np.ndarray,
                  ch_row: np.ndarray, st_row: np.ndarray, n_st: int, entry_edge: np.ndarray,
                  entry_steps: np.ndarray, start_node: np.ndarray, start_level: np.ndarray, vot: float,
                  du: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """`improve.evaluate`'s counts and separable costs for an engine of one vehicle type: per car the
    separable cost (entries, drives, drives past the horizon at their terminal value, charges, ends),
    per (edge, step) the cars on it, per (station row, step) the cars charging, per car its waits.
    Each car's cost takes its terms in the order the numpy version adds them (the entries, then
    every drive, every drive's terminal, every charge, every end, each in row order), so the same
    sums bit for bit; the counts are whole numbers. Not compiled with fastmath: the sums' order is
    the point. For the local search's batches, whose numpy evaluation was a dozen small numpy calls
    (0.27 ms for 8 cars at 2000 Sioux Falls cars, a fifth of the search)."""
    E = tau.size
    sep = np.zeros(n)
    v = np.zeros((E, H), dtype=np.int64)
    U = np.zeros((n_st, H), dtype=np.int64)
    W = np.zeros(n, dtype=np.int64)
    for c in cars:
        e = entry_edge[c]
        if e < 0:
            continue
        es = entry_steps[c]
        inside = min(es, H)
        sep[c] += vot * inside + du * (es - inside)
        for t in range(inside):
            v[e, t] += 1
    for c in cars:
        if entry_edge[c] >= 0 and entry_steps[c] > H:
            sep[c] += vctg[start_node[c], start_level[c], group[c]]
    m = rows.shape[0]
    for i in range(m):
        if rows[i, 2] == _DRIVE:
            c, k, e = rows[i, 0], rows[i, 1], rows[i, 3]
            sep[c] += dc0[e, k]
            for t in range(k, min(k + tau[e], H)):
                v[e, t] += 1
    for i in range(m):
        if rows[i, 2] == _DRIVE:
            c, k, e = rows[i, 0], rows[i, 1], rows[i, 3]
            if k + tau[e] > H:
                sep[c] += vctg[head[e], rows[i, 5] - cons[e], group[c]]
    for i in range(m):
        kind = rows[i, 2]
        if kind == _CHARGE:
            c, k, nn = rows[i, 0], rows[i, 1], rows[i, 4]
            sep[c] += cc[ch_row[nn], k, rows[i, 3]]
            U[st_row[nn], k] += 1
        elif kind == _WAIT:
            W[rows[i, 0]] += 1
    for i in range(m):
        if rows[i, 2] == _END:
            c = rows[i, 0]
            sep[c] += vctg[rows[i, 4], rows[i, 5], group[c]]
    return sep, v, U, W


@njit(cache=True, nogil=True)
def priced_drive_costs(mu: np.ndarray, base: np.ndarray, ends: np.ndarray) -> np.ndarray:  # pragma: no cover
    """`Engine.drive_costs(mu)`: per (edge, step k) the unpriced cost `base` plus mu summed over the
    arc's steps k..ends-1, by each edge's running sum as numpy's cumulative sum takes it, and the
    same two operations after it (base + sum to the end, less the sum to k), so the same values bit
    for bit; one call instead of four numpy ones for each batch the local search re-plans. Not
    compiled with fastmath: the sums' order is the point."""
    E, H = mu.shape
    out = np.empty((E, H))
    cs = np.empty(H + 1)
    for e in range(E):
        cs[0] = 0.0
        for j in range(H):
            cs[j + 1] = cs[j] + mu[e, j]
        for k in range(H):
            out[e, k] = (base[e, k] + cs[ends[e, k]]) - cs[k]
    return out
