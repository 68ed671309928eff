"""The vectorised engine of the scalable solver (docs/model.md semantics, exactly).

Cars are grouped by (vehicle, destination, arrival level): cars of one group share one value
tensor V[k, n, l, g] (cheapest Lagrangian cost from state (k, n, l) to the sink), computed by one
backward pass over the time layers for all groups of a vehicle type at once. A car's best response
is then read off V by a forward walk, done for all cars at once (`simulate`).

Relaxation (copy variables, every one exact at integers):
- congestion: v(e,k) = cars on e during k, cost w_cong*v^2; multiplier mu(e,k) on each driving step
  of an arc, sub-problem min over integer 0 <= v <= #cars of w_cong*v^2 - mu*v;
- station: U(n,k) = cars charging, cost C|U - rho*S| and capacity U <= S; multiplier lam(n,k) on
  each charging arc, sub-problem min over integer 0 <= U <= S of C|U - rho*S| - lam*U (capacity
  is kept exactly inside this sub-problem);
- waiting: W_c = the car's waiting steps, cost w_wait*((W0+W)^2 - W0^2); multiplier pi shared by
  the cars of a group (a restricted choice of per-car multipliers, still a valid bound), sub-problem
  per car min over integer 0 <= W <= H of that cost - pi*W.
For any multipliers, sum of the cars' best-response costs + the sub-problem minima <= optimum
(weak duality), so `dual_value` is a certified lower bound.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import numpy as np

from solver_core.costtogo import cost_to_go
from solver_core.discretise import CarSetup, Discretisation, VehicleTables
from solver_core.lagrange.kernels import (
    backward_layers,
    backward_one_group,
    backward_slabs,
    forward_walk,
    live_states,
    priced_drive_costs,
)
from solver_core.lagrange.memory import fresh_memory, keep_tensor, reused_tensor
from solver_core.lagrange.pipeline import pipelined_slices
from solver_core.vehicle import Vehicle

INF = np.inf
#: Blocks of at least PAD_FROM groups are padded to a multiple of GROUP_LANES (groups innermost in
#: the value tensors: the compiled pass's vector loops then have no scalar remainder; 16 is what timed
#: fastest, not read off the assembly). A pass on AMD EPYC (Zen 3, 2026-12-18): Sioux Falls at 1000
#: cars 2.5 ms with 32 groups against 3.4 ms with its 24, Chicago-Sketch 91 against 107 ms (the same
#: 24 -> 32); 1000 Irish cars have 59 -> 64 groups either way (12.0 against 15.7 ms on an AVX-512
#: Xeon). Blocks of 8-15 groups, padded to 16, were not timed.
PAD_FROM = 8
#: Blocks of 2 to this many groups take the pass over slabs of levels x groups (`kernels.backward_slabs`):
#: a pass over the live states of the Irish network at 1000 cars with 8 / 16 / 32 / 64 groups took
#: 5.3 / 7.7 / 11.3 / 15.2 ms there against 10.3 / 12.9 / 13.9 / 11.7 ms level by level.
SLAB_MAX_GROUPS = 16
GROUP_LANES = 16
#: relative rounding of a value read from float32 value tensors (at most 2H roundings of 6e-8 each
#: along a path); a lower bound computed from them is lowered by this fraction.
VALUE_RTOL = 2e-5

# decision kinds recorded by the simulation
K_DRIVE, K_CHARGE, K_WAIT, K_ARRIVE, K_END = 0, 1, 2, 3, 4


@dataclass
class Block:
    """All groups of one vehicle type."""

    vehicle: Vehicle
    tables: VehicleTables
    keys: list[tuple[int, int]]  # (dest, arrival level) per group
    lmin: int
    L1: int
    P: int  # low padding of the level axis (>= the largest consumption)
    Dmax: int  # largest gain in one charging step
    Lp: int
    cons: np.ndarray  # (E,) levels per edge (original edge order)
    gain: np.ndarray  # (N, L1)
    vctg: np.ndarray  # (N, L1, G) terminal cost-to-go
    V: np.ndarray = field(repr=False, default=None)  # (H+1, N, Lp, G)
    base_rows: np.ndarray = field(repr=False, default=None)  # (E_sorted, L1)
    gmask: list[np.ndarray] = field(repr=False, default_factory=list)  # per d: (S, L1, 1) 0/inf
    cc: np.ndarray = field(repr=False, default=None)  # (S, H, Dmax+1) charge cost of d levels
    dest: np.ndarray = field(repr=False, default=None)  # (G,) destination node per group
    arr: np.ndarray = field(repr=False, default=None)  # (G,) arrival level per group
    real: int = 0  # groups with cars: the first `real`; the rest pad G to whole vector lanes
    live: np.ndarray = field(repr=False, default=None)  # (H, N, L1) states its cars can be in (`live_states`)
    slab: tuple[np.ndarray, np.ndarray] | None = field(repr=False, default=None)  # `Engine._slab_tables`

    @property
    def G(self) -> int:
        return len(self.keys)


@dataclass
class SimResult:
    """What one forward simulation did: counts, true cost, and each decision for assembly."""

    sep: np.ndarray  # per car: separable cost (driving, charging, terminal)
    v: np.ndarray  # (E, H) cars on edge
    U: np.ndarray  # (S_all, H) cars charging per station node (disc.station_nodes order)
    W: np.ndarray  # per car waiting steps
    cost: float  # true aggregate objective
    decisions: list[tuple[np.ndarray, ...]]  # (cars, k, kind, arg, node, level)


@dataclass(frozen=True)
class NetworkArrays:
    """The engine's arrays that depend on the network alone, made once per discretisation
    (`network_arrays`) and shared by every engine on it, so never written to (not flagged read-only:
    numba would compile, and `kernels.warm_up` miss, another version of every kernel).
    Out-edges padded per node (`out_pad`, -1 past a node's last), and an edge order for the min over
    out-edges without `reduceat`: nodes sorted by out-degree (descending) as `out_nodes`; slot j lists
    the j-th out-edge of the first `slot_count[j]` of them, and `perm` concatenates the slots, so each
    slot is a contiguous block of edges whose tails are a prefix of `out_nodes`. Stations: every
    station node (`st_all`, chargers `S_all`, row by node `st_row`) and the chargeable ones (`st_ch`,
    row by node `ch_row`, their rows in `st_all`: `ch_to_all`); -1 where a node has none. The
    unpriced drive costs per (edge, step) and the step each arc ends (capped at H): `drive_base`,
    `drive_ends` (`Engine.drive_costs`)."""

    out_pad: np.ndarray
    out_nodes: np.ndarray
    slot_count: tuple[int, ...]
    perm: np.ndarray
    slot_start: np.ndarray
    st_all: np.ndarray
    S_all: np.ndarray
    st_row: np.ndarray
    st_ch: np.ndarray
    ch_row: np.ndarray
    ch_to_all: np.ndarray
    drive_base: np.ndarray
    drive_ends: np.ndarray

    @classmethod
    def of(cls, disc: Discretisation) -> NetworkArrays:
        """Made from the discretisation's network and stations."""
        N = len(disc.network.nodes)
        out = [list(x) for x in disc.network.out_edges]
        deg = np.array([len(x) for x in out], dtype=np.int64)
        out_pad = np.full((N, max(int(deg.max(initial=0)), 1)), -1, dtype=np.int64)
        for n, es in enumerate(out):
            out_pad[n, : len(es)] = es
        order = np.argsort(-deg, kind="stable")
        out_nodes = order[deg[order] > 0]
        slot_count = tuple(int((deg > j).sum()) for j in range(int(deg.max(initial=0))))
        perm = np.array([out[n][j] for j, c in enumerate(slot_count) for n in out_nodes[:c]], dtype=np.int64)
        st_all = np.array(disc.station_nodes, dtype=np.int64)
        S_all = disc.chargers[st_all].astype(np.int64) if st_all.size else np.zeros(0, np.int64)
        st_row = np.full(N, -1, dtype=np.int64)
        st_row[st_all] = np.arange(st_all.size)
        st_ch = st_all[S_all > 0]
        ch_row = np.full(N, -1, dtype=np.int64)
        ch_row[st_ch] = np.arange(st_ch.size)
        H = disc.horizon
        tau = disc.edge_steps.astype(np.int64)
        k = np.arange(H)[None, :]
        ends = np.minimum(k + tau[:, None], H)
        inside = ends - k
        base = disc.drive_step_cost * inside + disc.drive_unit * (tau[:, None] - inside)
        return cls(out_pad=out_pad, out_nodes=out_nodes, slot_count=slot_count, perm=perm,
                   slot_start=np.concatenate([[0], np.cumsum(slot_count)]).astype(np.int64),
                   st_all=st_all, S_all=S_all, st_row=st_row, st_ch=st_ch, ch_row=ch_row, ch_to_all=st_row[st_ch],
                   drive_base=base, drive_ends=ends)


def network_arrays(disc: Discretisation) -> NetworkArrays:
    """The discretisation's `NetworkArrays`, made on first use (the local search makes an engine per
    batch it re-plans)."""
    if disc.engine_network is None:
        disc.engine_network = NetworkArrays.of(disc)
    return disc.engine_network


class Engine:
    """Value tensors, multipliers and simulations for a set of served cars."""

    def __init__(self, disc: Discretisation, setups: list[CarSetup], dtype: type = np.float32, *,
                 wipe_on_fork: bool = False) -> None:
        """`wipe_on_fork`: the value tensors are seen as zeros in a forked child, not shared with it
        (`memory.fresh_memory`), for an engine whose children never read them (the scalable solver's:
        its search child re-plans with engines of its own), so that this process's next backward pass
        copies none of their pages."""
        self.disc = disc
        self.dtype = dtype  # of the value tensors: float32 halves the memory traffic of the DP
        self.wipe_on_fork = wipe_on_fork
        self.setups = setups
        net = disc.network
        w = disc.weights
        self.H = H = disc.horizon
        self.N = N = len(net.nodes)
        self.E = E = len(net.edges)
        self.vot = disc.drive_step_cost
        self.du = disc.drive_unit
        self.w_cong = w.congestion_quadratic
        self.w_wait = w.waiting_quadratic
        self.C = w.station_deviation
        self.rho = w.preferred_utilisation
        self.tau = disc.edge_steps.astype(np.int64)
        self.head = disc.edge_head
        self.tail = disc.edge_tail
        arrays = network_arrays(disc)
        self.out_pad = arrays.out_pad
        # edge order for the min over out-edges (`NetworkArrays`)
        self.out_nodes, self.perm, self.slot_start = arrays.out_nodes, arrays.perm, arrays.slot_start
        self.slot_count = arrays.slot_count
        # stations: all station nodes (cost term) and the chargeable ones (charge arcs)
        self.st_all, self.S_all = arrays.st_all, arrays.S_all
        self.st_row = arrays.st_row  # node -> row in st_all
        self.st_ch = arrays.st_ch
        self.ch_row = arrays.ch_row  # node -> row in st_ch
        self.ch_to_all = arrays.ch_to_all
        # cars
        n_cars = len(setups)
        self.n_cars = n_cars
        self.block_of = np.zeros(n_cars, dtype=np.int64)
        self.group_of = np.zeros(n_cars, dtype=np.int64)
        self.blocks: list[Block] = []
        self.fresh_s_per_byte = 0.0  # seconds per byte of a fresh value tensor's allocation (measured)
        by_vehicle: dict[Vehicle, int] = {}
        group_index: list[dict[tuple[int, int], int]] = []
        for c, s in enumerate(setups):
            b = by_vehicle.get(s.car.vehicle)
            if b is None:
                b = len(self.blocks)
                by_vehicle[s.car.vehicle] = b
                self.blocks.append(self._new_block(s.car.vehicle))
                group_index.append({})
            key = (s.dest, s.arrival_level)
            gi = group_index[b].get(key)
            if gi is None:
                gi = len(self.blocks[b].keys)
                group_index[b][key] = gi
                self.blocks[b].keys.append(key)
            self.block_of[c] = b
            self.group_of[c] = gi
        for blk in self.blocks:
            blk.real = blk.G
            if blk.G >= PAD_FROM:  # whole vector lanes: copies of the last group, with no cars
                blk.keys += [blk.keys[-1]] * (-blk.G % GROUP_LANES)
            self._finish_block(blk)
        self.start_step = np.array([min(s.start_step, H) for s in setups], dtype=np.int64)
        self.start_node = np.array([s.start_node for s in setups], dtype=np.int64)
        self.start_level = np.array([s.start_level for s in setups], dtype=np.int64)
        self.dest = np.array([s.dest for s in setups], dtype=np.int64)
        self.arr = np.array([s.arrival_level for s in setups], dtype=np.int64)
        self.w0 = np.array([s.car.waited_steps for s in setups], dtype=np.int64)
        self.entry_edge = np.array([-1 if s.entry_edge is None else s.entry_edge for s in setups], dtype=np.int64)
        self.entry_steps = np.array([s.entry_steps for s in setups], dtype=np.int64)
        self.first_step = self._first_steps()
        # multipliers
        self.mu = np.full((E, H), self.w_cong)
        self.lam = np.zeros((self.st_all.size, H))
        self.pi = [np.full(blk.G, self.w_wait) for blk in self.blocks]
        self._cars_of_block = [np.flatnonzero(self.block_of == b) for b in range(len(self.blocks))]
        for blk, cs in zip(self.blocks, self._cars_of_block, strict=True):
            # the backward passes skip the rest (at 1000 Irish cars a quarter of the states)
            blk.live = live_states(self.start_step[cs], self.start_node[cs], self.start_level[cs], self.ch_row,
                                   blk.gain, blk.Dmax, self.out_pad, self.tau, self.head, blk.cons, H, N, blk.L1)
        # the unpriced drive costs and, per (edge, step), the step the arc ends (capped at H): the
        # discretisation's, shared by every engine on it
        self._drive_base, self._drive_ends = arrays.drive_base, arrays.drive_ends

    # ------------------------------------------------------------------ setup
    def _first_steps(self) -> np.ndarray:
        """Per node, the earliest step at which any of the engine's cars can be there (its start step
        plus the fewest driving steps from its start node; H where none can). The backward pass skips
        the states before it: no car's walk reaches them, and no state after it leads to one."""
        H = self.H
        if self.n_cars == 0:
            return np.full(self.N, H, dtype=np.int64)
        first = np.full(self.N, np.inf)  # per start node, its cars' first start step
        np.minimum.at(first, self.start_node, self.start_step)
        nodes = np.flatnonzero(first < np.inf)  # at most N rows, not one per car
        reach = first[nodes, None] + self.disc.fewest_steps[nodes]
        return np.minimum(reach.min(axis=0), H).astype(np.int64)

    def _new_block(self, vehicle: Vehicle) -> Block:
        t = self.disc.tables(vehicle)
        L1 = t.lmax + 1
        P = int(t.consumption.max(initial=0))
        Dmax = int(t.gain.max(initial=0))
        return Block(vehicle=vehicle, tables=t, keys=[], lmin=t.lmin, L1=L1, P=P, Dmax=Dmax, Lp=P + L1 + Dmax,
                     cons=t.consumption.astype(np.int64), gain=t.gain.astype(np.int64), vctg=None)

    def _finish_block(self, blk: Block) -> None:
        disc, H, N = self.disc, self.H, self.N
        G, L1, Lp = blk.G, blk.L1, blk.Lp
        vctg = np.empty((N, L1, G))
        for g, (dest, arr) in enumerate(blk.keys):
            vctg[:, :, g] = cost_to_go(disc, blk.vehicle, dest, arr)
        blk.vctg = vctg
        shape = (H + 1, N, Lp, G)
        reused = None if self.wipe_on_fork else reused_tensor(shape, self.dtype)
        if reused is not None:  # its padding INF, the rest written before it is read (`memory.reused_tensor`)
            blk.V = reused
        else:
            started = time.perf_counter()
            blk.V = fresh_memory(shape, self.dtype, fill=INF, wipe_on_fork=self.wipe_on_fork)
            # fresh memory's first touch can cost more than a backward pass over it (0.3-0.7 s per GB
            # in small pages here, 2.2 s in huge pages): what the waited-steps DP's slices, mapped the
            # same way (`memory.fresh_memory`), will cost
            elapsed = time.perf_counter() - started
            self.fresh_s_per_byte = max(self.fresh_s_per_byte, elapsed / max(1, blk.V.nbytes))
        if not self.wipe_on_fork:
            weakref.finalize(blk, keep_tensor, blk.V)
        key = (blk.vehicle, np.dtype(self.dtype).str)
        cached = disc.engine_arrays.get(key)
        if cached is None:  # destination-free: shared by every engine on this discretisation
            cached = self._vehicle_arrays(blk)
            disc.engine_arrays[key] = cached
        blk.base_rows, blk.gmask, blk.cc = cached
        blk.dest = np.array([d for d, _ in blk.keys], dtype=np.int64)
        blk.arr = np.array([a for _, a in blk.keys], dtype=np.int64)

    def _vehicle_arrays(self, blk: Block) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
        """Drive-arc rows into the value tensor, charge-gain masks and charge costs of a vehicle."""
        disc, H = self.disc, self.H
        L1, P, Lp = blk.L1, blk.P, blk.Lp
        levels = np.arange(L1)
        ps = self.perm
        base_rows = (self.head[ps] * Lp)[:, None] + P - blk.cons[ps][:, None] + levels[None, :]
        S = self.st_ch.size
        gmask = [np.zeros((S, L1, 1), dtype=self.dtype)]
        for d in range(1, blk.Dmax + 1):
            m = np.where(blk.gain[self.st_ch] >= d, 0.0, INF).astype(self.dtype)
            m[:, : blk.lmin] = INF
            gmask.append(m[:, :, None])
        cc = np.full((S, H, blk.Dmax + 1), INF)
        for d in range(1, blk.Dmax + 1):
            for r, n in enumerate(self.st_ch):
                cc[r, :, d] = disc.charge_cost(blk.vehicle, int(n), np.arange(H), d)
        return base_rows, gmask, cc

    # ------------------------------------------------------------------ costs with multipliers
    def drive_costs(self, mu: np.ndarray | None) -> np.ndarray:
        """DC[e, k]: cost of a drive arc leaving at k (value of time inside the horizon, the rest of the
        edge past H at the terminal rate, plus mu on each step inside when given). Without mu it is
        made once per discretisation and shared by its engines (do not modify the returned array)."""
        if mu is None:
            return self._drive_base
        # a new array: mu summed over each arc's steps inside the horizon by a running sum, compiled
        # (`kernels.priced_drive_costs`: the local search prices its small engines anew for every batch)
        return priced_drive_costs(np.ascontiguousarray(mu, dtype=np.float64), self._drive_base, self._drive_ends)

    @property
    def tensor_bytes(self) -> int:
        """Bytes of one value tensor of every block (what each waited-steps slice takes)."""
        return sum(blk.V.nbytes for blk in self.blocks)

    def charge_prices(self) -> np.ndarray:
        """lam on the chargeable stations (rows of `st_ch`), shape (stations, H)."""
        return self.lam[self.ch_to_all] if self.st_ch.size else np.zeros((0, self.H))

    # ------------------------------------------------------------------ backward DP
    def backward(self, *, reference: bool = False, priced: np.ndarray | None = None) -> None:
        """Value tensors of every block under the current multipliers (`reference`: by the plain-numpy
        pass, the compiled kernel's cross-check; `priced`: `drive_costs(mu)` when the caller has them)."""
        f = self.dtype
        dc = (self.drive_costs(self.mu) if priced is None else priced).astype(f)
        lam_ch = self.charge_prices()
        for b, blk in enumerate(self.blocks):
            self._backward_block(blk, self.pi[b].astype(f), dc, (blk.cc + lam_ch[:, :, None]).astype(f),
                                 reference=reference)

    def _backward_block(self, blk: Block, pi: np.ndarray, dc: np.ndarray, chc: np.ndarray,
                        wait_into: np.ndarray | None = None, *, out: np.ndarray | None = None,
                        reference: bool = False, first_step: np.ndarray | None = None,
                        k_top: int | None = None) -> None:
        """One backward pass over the time layers for all groups of `blk`, into `out` (a tensor shaped
        like `blk.V` with INF outside the levels; default `blk.V`); `dc[e, k]` is the priced cost of
        driving edge e from step k, `chc[s, k, d]` that of charging d levels at station row s in step
        k; a waiting step costs `pi` and leads to the same tensor, or to `wait_into` when given (the
        next waited-steps slice). `first_step`: per node, the first step computed (default the engine's
        `first_step`; the states before it are left as they are); `k_top`: the steps below it only (the
        later layers done; default every step, the horizon's layer set here)."""
        V = blk.V if out is None else out
        if k_top is None or k_top >= self.H:
            k_top = self.H
            V[self.H, :, blk.P: blk.P + blk.L1, :] = blk.vctg
        elif reference:
            raise ValueError("the numpy pass computes whole passes only (k_top)")
        after_wait = V if wait_into is None else wait_into
        if reference:
            self._backward_block_numpy(blk, V, pi, dc[self.perm], chc, after_wait)
            return
        G = V.shape[3]
        if 1 < G <= SLAB_MAX_GROUPS and V.flags.c_contiguous and after_wait.flags.c_contiguous:
            # few groups: each option over a slab of levels x groups (the flat views are V's own memory)
            gain_rep, at_dest = self._slab_tables(blk, V.dtype)
            flat = (V.shape[0], V.shape[1], V.shape[2] * G)
            backward_slabs(V.reshape(flat), after_wait.reshape(flat), np.tile(pi, blk.L1), chc, self.ch_row, gain_rep,
                           self.out_pad, self.tau, self.head, blk.cons, dc, at_dest,
                           self.first_step if first_step is None else first_step, blk.live, blk.lmin, blk.P, blk.L1,
                           self.H, G, k_top)
            return
        if G == 1:  # the level axis contiguous, so the one-group kernel's loops vectorise
            kernel, V, after_wait = backward_one_group, V[..., 0], after_wait[..., 0]
        else:
            kernel = backward_layers
        kernel(V, after_wait, pi, chc, self.ch_row, blk.gain, self.out_pad, self.tau, self.head, blk.cons,
               dc, blk.dest, blk.arr, self.first_step if first_step is None else first_step, blk.live,
               blk.lmin, blk.P, blk.L1, self.H, k_top)

    def _slab_tables(self, blk: Block, dtype: np.dtype) -> tuple[np.ndarray, np.ndarray]:
        """`kernels.backward_slabs`' per-element tables of block `blk`: the station's gain at each
        level repeated for every group (in `dtype`, so its test vectorises with the values), and whether
        each group's trip ends at (node, level); made on first use."""
        if blk.slab is None:  # the engine's one dtype
            G, L1 = blk.G, blk.L1
            gain_rep = np.repeat(blk.gain.astype(dtype), G, axis=1)
            at_dest = np.zeros((self.N, L1, G), dtype=np.bool_)
            for g, (d, a) in enumerate(zip(blk.dest.tolist(), blk.arr.tolist(), strict=True)):
                at_dest[d, a:, g] = True
            blk.slab = (gain_rep, at_dest.reshape(self.N, L1 * G))
        return blk.slab

    def _backward_block_numpy(self, blk: Block, V: np.ndarray, pi: np.ndarray, dc: np.ndarray, chc: np.ndarray,
                              after_wait: np.ndarray) -> None:
        """`_backward_block` in numpy (drive costs `dc` in the `perm` edge order): vectorised over
        layers x nodes x levels x groups, kept as the reference the compiled kernel is tested against."""
        H, N = self.H, self.N
        G, L1, P, Lp = blk.G, blk.L1, blk.P, blk.Lp
        Vflat = V.reshape((H + 1) * N * Lp, G)
        st = self.st_ch
        tau_s = self.tau[self.perm]
        E = tau_s.size
        layer_rows = N * Lp
        # each group's destination states from its arrival level, as flat indices into a layer
        at_dest = np.concatenate([(d * L1 + np.arange(a, L1)) * G + g
                                  for g, (d, a) in enumerate(zip(blk.dest.tolist(), blk.arr.tolist(), strict=True))])
        for k in range(H - 1, -1, -1):
            Vk = after_wait[k + 1, :, P: P + L1, :] + pi[None, None, :]
            if st.size and blk.Dmax:
                sub = Vk[st]
                nxt = V[k + 1][st]
                for d in range(1, blk.Dmax + 1):
                    add = chc[:, k, d][:, None, None] + blk.gmask[d]
                    np.minimum(sub, nxt[:, P + d: P + d + L1, :] + add, out=sub)
                Vk[st] = sub
            if E:
                rows = blk.base_rows + (np.minimum(k + tau_s, H) * layer_rows)[:, None]
                X = np.take(Vflat, rows.ravel(), axis=0).reshape(E, L1, G)
                X += dc[:, k][:, None, None]
                D = X[: self.slot_count[0]]
                for j in range(1, len(self.slot_count)):
                    c, a = self.slot_count[j], self.slot_start[j]
                    np.minimum(D[:c], X[a: a + c], out=D[:c])
                Vk[self.out_nodes] = np.minimum(Vk[self.out_nodes], D)
            Vk[:, : blk.lmin, :] = INF
            Vk.reshape(-1)[at_dest] = 0.0
            V[k, :, P: P + L1, :] = Vk

    def waited_values(self, cap: int, *, keep: bool = True, reference: bool = False, deadline: float | None = None,
                      into: list[np.ndarray] | None = None, tail: list[np.ndarray] | None = None,
                      scratch: list[np.ndarray] | None = None, threads: int = 1
                      ) -> tuple[np.ndarray, list[np.ndarray]] | None:
        """The waited-steps DP, for re-plans and bounds where waiting must be priced per path: per
        block, value tensors by waited steps s = 0..cap (absolute, W0 included), where a waiting step
        from s costs w_wait*(2s+1), the true quadratic increment, and leads to slice s+1 (slice cap
        keeps its increment). Returns each car's value (at its start, in the slice of the steps it has
        waited) and, with `keep`, every block's slices as one array, [s] for s waited steps (the blocks'
        own tensors V left as they were).
        Without `keep` (a bound alone) two tensors are used in turn: the blocks' own V, overwritten
        (run `backward` before using them again), and one fresh, or `scratch[b]` (INF-filled, of V's
        shape: memory already touched costs no first touch here). With `deadline`: None as soon as the
        passes left, each at the mean time of those so far (their allocation included: the first touch
        of fresh memory can cost more than the pass), would end past it. By the last pass's time alone,
        one slow pass of 16 abandoned the bound at the stronger iterations' best prices with 0.20 s
        left for a DP of 0.17-0.19 s (2 of 8 solves at 1000 Irish cars). `into`: the slices of an earlier
        call with the same `cap`, written over instead of filled anew (the states a pass skips are
        unreachable from every car's start, so what they held before is never used).
        Slice s skips the first max(0, s - W) steps after each node's first step as well (W: the most
        steps any car of the block had waited at its start): a car waits at most once per step, so it
        cannot be in slice s sooner (exact: a state a car can be in reads only such states).
        `tail[b]`: per group of block b, the price of a waiting step in slice cap instead of the cap's
        increment; each car's value is then lowered by what that price can overcharge its true waiting
        (`tail_deficits`), so it stays a lower bound on the car's cost.
        `threads` 2 (with `keep`): the slices computed on two threads at once (`pipeline`), the same
        values; the deadline is then judged after each of this thread's slices."""
        f = self.dtype
        dc = self.drive_costs(self.mu).astype(f)
        lam_ch = self.charge_prices()
        values = self.entry_cost(self.mu)
        kept: list[np.ndarray] = []
        passes_left = (cap + 1) * len(self.blocks)
        passes_done, passes_s = 0, 0.0  # the passes so far and their seconds (the deadline's estimate)
        for b, blk in enumerate(self.blocks):
            chc = (blk.cc + lam_ch[:, :, None]).astype(f)
            cs = self._cars_of_block[b]
            s0 = np.minimum(self.w0[cs], cap)
            waited_before = int(self.w0[cs].max(initial=0))
            fresh = into is None
            if keep:  # pages untouched until each pass fills its slice (its first touch timed with it)
                stack = fresh_memory((cap + 1, *blk.V.shape), f) if into is None else into[b]
                kept.append(stack)
            else:
                spare = fresh_memory(blk.V.shape, f, fill=INF) if scratch is None else scratch[b]
            if keep and threads >= 2 and not reference:
                started = time.perf_counter()
                if not self._piped_slices(blk, stack, cap, tail[b] if tail is not None else None, dc, chc,
                                          waited_before, fresh, deadline, started, passes_left):
                    return None
                for s in range(cap + 1):
                    m = cs[s0 == s]
                    values[m] += self.start_values(b, m, stack[s])
                passes_left -= cap + 1
                passes_done, passes_s = passes_done + cap + 1, passes_s + time.perf_counter() - started
                continue
            after: np.ndarray | None = None  # slice s + 1, where a wait from slice s leads (none from cap)
            for s in range(cap, -1, -1):
                started = time.perf_counter()
                if keep:
                    out = stack[s]
                    if fresh:
                        out.fill(INF)
                else:
                    out = blk.V if s % 2 == 0 else spare  # the other one holds slice s + 1
                price, first = self._slice_inputs(blk, s, cap, None if tail is None else tail[b], waited_before)
                self._backward_block(blk, price, dc, chc, wait_into=after, out=out,
                                     reference=reference, first_step=first)
                after = out
                m = cs[s0 == s]
                values[m] += self.start_values(b, m, out)
                passes_left -= 1
                now = time.perf_counter()
                passes_done, passes_s = passes_done + 1, passes_s + now - started
                if deadline is not None and passes_left and now + passes_left * passes_s / passes_done > deadline:
                    return None
        if tail is not None:
            # `lower_bound`'s rounding margin is a share of |value| and must stay that of the DP's own
            # value: lowering by (1 + 2 VALUE_RTOL) K keeps it (|V| <= |V - cK| + cK, c <= 2)
            values -= (1.0 + 2.0 * VALUE_RTOL) * self.tail_deficits(cap, tail)[0]
        return values, kept

    def _slice_inputs(self, blk: Block, s: int, cap: int, tail: np.ndarray | None,
                      waited_before: int) -> tuple[np.ndarray, np.ndarray | None]:
        """`waited_values`' waiting price per group of slice s of block `blk` (the true increment
        w(2s + 1); `tail` in slice cap where given), and its first step per node (None: the engine's):
        max(0, s - `waited_before`) steps after each node's first."""
        price = (np.full(blk.G, self.w_wait * (2 * s + 1), dtype=self.dtype) if tail is None or s < cap
                 else tail.astype(self.dtype))
        skip = max(0, s - waited_before)
        return price, None if skip == 0 else np.minimum(self.first_step + skip, self.H)

    def _piped_slices(self, blk: Block, stack: np.ndarray, cap: int, tail: np.ndarray | None, dc: np.ndarray,
                      chc: np.ndarray, waited_before: int, fresh: bool, deadline: float | None, started: float,
                      passes_left: int) -> bool:
        """`waited_values`' slices of block `blk` into `stack` on two threads (`pipeline`): False where
        the passes left (`passes_left` in all, these included), at this block's pace so far, would end
        past `deadline`."""
        inputs = [self._slice_inputs(blk, s, cap, tail, waited_before) for s in range(cap + 1)]

        def compute(s: int, k_top: int, k_low: int) -> None:
            if fresh and k_top >= self.H:
                stack[s].fill(INF)
            price, first = inputs[s]
            self._backward_block(blk, price, dc, chc, wait_into=None if s == cap else stack[s + 1], out=stack[s],
                                 first_step=np.maximum(self.first_step if first is None else first, k_low),
                                 k_top=k_top)

        def slice_done(s: int) -> bool:
            if deadline is None or s == 0:
                return False
            finished = cap + 1 - s  # slices cap..s, about (this thread's and the other's)
            now = time.perf_counter()
            return now + (passes_left - finished) * (now - started) / finished > deadline

        return pipelined_slices(cap, self.H, compute, slice_done)

    def waited_passes(self, cap: int) -> float:
        """The waited-steps DP at `cap` in backward passes over every block (`waited_values`): slice s
        skips the first max(0, s - W) steps after each node's first step, so the slices above a block's
        W cost less than a full pass (Irish 1000 cars, cold: 18.4 passes at 24 waited steps, not 25;
        measured 0.199 s against 0.124 s at 12, where 25 / 13 passes would say 0.239 s). Blocks are
        weighed by their tensors' size."""
        full = float(np.maximum(0, self.H - self.first_step).sum())  # the (step, node) rows of one full pass
        if full <= 0 or not self.blocks:
            return float(cap + 1)
        total = float(self.tensor_bytes)
        passes = 0.0
        for b, blk in enumerate(self.blocks):
            waited_before = int(self.w0[self._cars_of_block[b]].max(initial=0))
            skips = np.maximum(0, np.arange(cap + 1) - waited_before)
            rows = np.maximum(0, self.H - np.minimum(self.first_step[None, :] + skips[:, None], self.H))
            passes += blk.V.nbytes / total * float(rows.sum()) / full
        return passes

    def tail_deficits(self, cap: int, tail: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Per car, the most that pricing each of its waiting steps in slice cap at `tail` (its group's)
        can charge above the true increments, K = max over m of m(p - w(2 s0 + m)), and the m that
        attains it (the smallest). m waits from slice cap cost m p in the DP and w((s0 + m)^2 - s0^2)
        truly, s0 and the range of m as `tail_entry` gives them. Concave in m, so the integer maximum is
        next to p / 2w - s0. The DP charges p rounded to the tensors' dtype,
        one more rounding of 6e-8 per step of the path, which VALUE_RTOL's 2H roundings cover."""
        w = self.w_wait
        if w <= 0:
            return np.zeros(self.n_cars), np.zeros(self.n_cars)
        p = self.per_car(tail)
        s0, left = self.tail_entry(cap)
        m_hat = np.clip(p / (2.0 * w) - s0, 0.0, left)
        m_lo, m_hi = np.floor(m_hat), np.ceil(m_hat)
        k_lo, k_hi = m_lo * (p - w * (2.0 * s0 + m_lo)), m_hi * (p - w * (2.0 * s0 + m_hi))
        m = np.where(k_hi > k_lo, m_hi, m_lo)
        k = np.maximum(np.maximum(k_lo, k_hi), 0.0)
        return k, np.where(k > 0, m, 0.0)

    def tail_entry(self, cap: int) -> tuple[np.ndarray, np.ndarray]:
        """Per car, the waited steps with which it enters slice cap, s0 = max(W0, cap) (at once where
        W0 >= cap), and the most waits it can make from there: the steps left after the cap - W0 waits
        that take it there."""
        s0 = np.maximum(self.w0, cap).astype(float)
        left = np.maximum(0, self.H - self.start_step - np.maximum(0, cap - self.w0)).astype(float)
        return s0, left

    def per_car(self, per_block: list[np.ndarray]) -> np.ndarray:
        """Each car's entry of an array per block and group (`pi`, tail prices)."""
        out = np.empty(self.n_cars)
        for b, cs in enumerate(self._cars_of_block):
            out[cs] = per_block[b][self.group_of[cs]]
        return out

    # ------------------------------------------------------------------ dual value
    def car_values(self) -> np.ndarray:
        """Each car's best-response Lagrangian cost (from the current V)."""
        out = self.entry_cost(self.mu)
        for b, blk in enumerate(self.blocks):
            cs = self._cars_of_block[b]
            out[cs] += self.start_values(b, cs, blk.V)
        return out

    def start_values(self, b: int, cars: np.ndarray, V: np.ndarray) -> np.ndarray:
        """The value tensor `V` of block b (its own or a waited-steps slice) at each car's start state."""
        return V[self.start_step[cars], self.start_node[cars], self.blocks[b].P + self.start_level[cars],
                 self.group_of[cars]]

    @staticmethod
    def lower_bound(values: np.ndarray, copy_minima: float) -> float:
        """A certified bound from the cars' values read off float32 tensors (lowered by their rounding
        margin) and the copy sub-problem minima."""
        return float(values.sum() - VALUE_RTOL * np.abs(values).sum()) + copy_minima

    def entry_cost(self, mu: np.ndarray | None) -> np.ndarray:
        """Cost of each car's forced rest of its current edge (0 for cars at a node)."""
        out = np.zeros(self.n_cars)
        for c in np.flatnonzero(self.entry_edge >= 0):
            es, e = int(self.entry_steps[c]), int(self.entry_edge[c])
            inside = min(es, self.H)
            out[c] = self.vot * inside + self.du * (es - inside)
            if mu is not None:
                out[c] += float(mu[e, :inside].sum())
        return out

    def sub_values(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """Sum of the copy-variable sub-problem minima, and their minimisers v*, U*, W*."""
        total, vs, us = self.coupling_minima()
        # waiting
        pic = self.per_car(self.pi)
        if self.w_wait > 0:
            wst = np.clip(np.ceil((pic / self.w_wait - 2 * self.w0 - 1) / 2 - 1e-12), 0, self.H)
            fw = self.w_wait * ((self.w0 + wst) ** 2 - self.w0**2) - pic * wst
            total += float(fw.sum())
        else:
            wst = np.zeros(self.n_cars)
        return total, vs, us, wst

    def coupling_minima(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Sum of the congestion and station copy sub-problem minima at (mu, lam), and v*, U*."""
        total = 0.0
        # congestion
        if self.w_cong > 0:
            vs = np.clip(np.floor(self.mu / (2 * self.w_cong) + 0.5), 0, self.n_cars)
            total += float((self.w_cong * vs**2 - self.mu * vs).sum())
        else:
            vs = np.zeros_like(self.mu)
        # stations
        if self.st_all.size:
            smax = int(self.S_all.max(initial=0))
            grid = np.arange(smax + 1)[None, None, :]
            S = self.S_all[:, None, None]
            f = self.C * np.abs(grid - self.rho * S) - self.lam[:, :, None] * grid
            f = np.where(grid <= S, f, INF)
            us = np.argmin(f, axis=2)
            total += float(np.take_along_axis(f, us[:, :, None], axis=2).sum())
        else:
            us = np.zeros((0, self.H), dtype=np.int64)
        return total, vs, us

    # ------------------------------------------------------------------ forward simulation
    def terminal_values(self, cars: np.ndarray, nodes: np.ndarray, levels: np.ndarray) -> np.ndarray:
        """Cost-to-go of each of `cars` at (node, level)."""
        out = np.zeros(cars.size)
        for b, blk in enumerate(self.blocks):
            sel = self.block_of[cars] == b
            if sel.any():
                out[sel] = blk.vctg[nodes[sel], levels[sel], self.group_of[cars[sel]]]
        return out

    def book_entries(self, cars: np.ndarray, sep: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """Add the forced rest of the edge each of `cars` starts on (cost into `sep`, occupancy into the
        edge-count differences `dv`); return the cars whose edge outlasts the horizon (terminal paid)."""
        ent = cars[self.entry_edge[cars] >= 0]
        if ent.size == 0:  # most engines (every car at a node): none of the scatter calls below (40 us)
            return ent
        es = self.entry_steps[ent]
        inside = np.minimum(es, self.H)
        sep[ent] += self.vot * inside + self.du * (es - inside)
        np.add.at(dv, (self.entry_edge[ent], np.zeros(ent.size, dtype=np.int64)), 1)
        np.add.at(dv, (self.entry_edge[ent], inside), -1)
        over = ent[es > self.H]
        sep[over] += self.terminal_values(over, self.start_node[over], self.start_level[over])
        return over

    def aggregate_cost(self, r: SimResult) -> float:
        """The objective of the separable costs, counts and waiting in `r`."""
        cost = float(r.sep.sum()) + self.w_cong * float((r.v**2).sum())
        if self.st_all.size:
            cost += self.C * float(np.abs(r.U - self.rho * self.S_all[:, None]).sum())
        return cost + self.w_wait * float(((self.w0 + r.W) ** 2 - self.w0**2).sum())

    def simulate(self, *, capacity: bool, record: bool = False, priority: np.ndarray | None = None,
                 true_wait: bool = False, used: np.ndarray | None = None, reference: bool = False,
                 priced: np.ndarray | None = None, cost: bool = True) -> SimResult:
        """Walk every car forward along its best response under the current V.

        With `capacity`, a station where more cars want to charge than it has plugs serves those who
        would lose most by not charging (ties: `priority`, lower first); the others take their best
        other move (waiting is always possible), so the plan is feasible. With `true_wait` a car prices
        its next waiting step at its true increment w_wait*(2*(W0+W)+1) instead of the group's price.
        `used[s, k]` (station rows of `st_all`) are plugs taken by cars outside this engine.
        Without either, this is the exact best response to the current prices (the subgradient).
        An engine of one vehicle type walks in the compiled kernel (`kernels.forward_walk`), others
        (and `reference`) in numpy; both give the same result. `priced`: `drive_costs(mu)` when the
        caller has them (the kernel's walk; the numpy one prices its own). Without `cost` the
        kernel's walk leaves the aggregate cost NaN (a caller that prices the plan itself).
        """
        if reference or len(self.blocks) != 1:
            return self._simulate_numpy(capacity=capacity, record=record, priority=priority, true_wait=true_wait,
                                        used=used)
        H, n, blk = self.H, self.n_cars, self.blocks[0]
        sep = np.zeros(n)
        dv = np.zeros((self.E, H + 1))
        U = np.zeros((self.st_all.size, H), dtype=np.int64)
        W = np.zeros(n, dtype=np.int64)
        done = np.zeros(n, dtype=bool)
        done[self.book_entries(np.arange(n), sep, dv)] = True
        cap_left = np.repeat(self.disc.chargers.astype(np.int64)[:, None], H, axis=1)
        if used is not None and self.st_all.size:
            cap_left[self.st_all] -= used.astype(np.int64)
        rows = np.empty((n * (H + 2), 6), dtype=np.int64)
        nr = forward_walk(blk.V, blk.P, self.group_of, self.start_node.copy(), self.start_level.copy(),
                          self.start_step.copy(), done, self.dest, self.arr, self.w0, W,
                          np.asarray(self.pi[0], dtype=np.float64), true_wait, float(self.w_wait), self.out_pad,
                          self.tau, self.head, blk.cons, self.drive_costs(self.mu) if priced is None else priced,
                          self.drive_costs(None),
                          self.ch_row, blk.gain, blk.cc, self.charge_prices(), capacity,
                          np.arange(n) if priority is None else priority.astype(np.int64), cap_left, self.st_row,
                          blk.vctg, H, sep, dv, U, rows)
        res = SimResult(sep=sep, v=np.cumsum(dv, axis=1)[:, :H], U=U, W=W, cost=np.nan,
                        decisions=[tuple(rows[:nr].T.copy())] if record and nr else [])
        if cost:
            res.cost = self.aggregate_cost(res)
        return res

    def _simulate_numpy(self, *, capacity: bool, record: bool = False, priority: np.ndarray | None = None,
                        true_wait: bool = False, used: np.ndarray | None = None) -> SimResult:
        """`simulate` vectorised over cars in numpy (any number of vehicle types; the kernel's reference)."""
        H, E = self.H, self.E
        n = self.n_cars
        node = self.start_node.copy()
        level = self.start_level.copy()
        tnext = self.start_step.copy()
        done = np.zeros(n, dtype=bool)
        sep = np.zeros(n)
        dv = np.zeros((E, H + 1))
        U = np.zeros((self.st_all.size, H), dtype=np.int64)
        W = np.zeros(n, dtype=np.int64)
        decisions: list[tuple[np.ndarray, ...]] = []
        dc_l = self.drive_costs(self.mu)  # Lagrangian (decisions)
        dc_r = self.drive_costs(None)  # real
        lam_ch = self.charge_prices()
        done[self.book_entries(np.arange(n), sep, dv)] = True
        if priority is None:
            priority = np.arange(n)
        for k in range(H + 1):
            act = np.flatnonzero(~done & (tnext == k))
            if act.size == 0:
                continue
            at_dest = (node[act] == self.dest[act]) & (level[act] >= self.arr[act])
            arrived = act[at_dest]
            if arrived.size:
                done[arrived] = True
                if record:
                    decisions.append((arrived, np.full(arrived.size, k), np.full(arrived.size, K_ARRIVE),
                                      np.zeros(arrived.size, np.int64), node[arrived].copy(), level[arrived].copy()))
            act = act[~at_dest]
            if act.size == 0:
                continue
            if k == H:
                for b, blk in enumerate(self.blocks):
                    cs = act[self.block_of[act] == b]
                    sep[cs] += blk.vctg[node[cs], level[cs], self.group_of[cs]]
                done[act] = True
                if record:
                    decisions.append((act, np.full(act.size, k), np.full(act.size, K_END),
                                      np.zeros(act.size, np.int64), node[act].copy(), level[act].copy()))
                continue
            m = act.size
            v_wait = np.empty(m)
            v_drive = np.empty(m)
            e_drive = np.empty(m, dtype=np.int64)
            v_ch = np.full(m, INF)
            d_ch = np.zeros(m, dtype=np.int64)
            for b, blk in enumerate(self.blocks):
                loc = np.flatnonzero(self.block_of[act] == b)
                if loc.size == 0:
                    continue
                cs = act[loc]
                g, nn, ll = self.group_of[cs], node[cs], level[cs]
                V, P = blk.V, blk.P
                wcost = self.w_wait * (2 * (self.w0[cs] + W[cs]) + 1) if true_wait else self.pi[b][g]
                v_wait[loc] = wcost + V[k + 1, nn, P + ll, g]
                ep = self.out_pad[nn]
                valid = ep >= 0
                e = np.where(valid, ep, 0)
                t = np.minimum(k + self.tau[e], H)
                val = dc_l[e, k] + V[t, self.head[e], P + ll[:, None] - blk.cons[e], g[:, None]]
                val[~valid] = INF
                j = np.argmin(val, axis=1)
                v_drive[loc] = val[np.arange(loc.size), j]
                e_drive[loc] = e[np.arange(loc.size), j]
                r = self.ch_row[nn]
                okr = r >= 0
                if okr.any() and blk.Dmax:
                    rr = np.where(okr, r, 0)
                    gl = blk.gain[nn, ll]
                    for d in range(1, blk.Dmax + 1):
                        ok = okr & (gl >= d)
                        if not ok.any():
                            break
                        nxt = V[k + 1, nn, np.minimum(P + ll + d, blk.Lp - 1), g]
                        cand = np.where(ok, blk.cc[rr, k, d] + lam_ch[rr, k] + nxt, INF)
                        better = cand < v_ch[loc]
                        sub_v = v_ch[loc]
                        sub_d = d_ch[loc]
                        sub_v[better] = cand[better]
                        sub_d[better] = d
                        v_ch[loc] = sub_v
                        d_ch[loc] = sub_d
            v_non = np.minimum(v_wait, v_drive)
            want = v_ch < v_non
            if capacity and want.any():
                wi = np.flatnonzero(want)
                nodes_w = node[act[wi]]
                regret = v_non[wi] - v_ch[wi]
                order = np.lexsort((priority[act[wi]], -regret, nodes_w))
                ns = nodes_w[order]
                first = np.ones(order.size, dtype=bool)
                first[1:] = ns[1:] != ns[:-1]
                grp_start = np.maximum.accumulate(np.where(first, np.arange(order.size), 0))
                rank = np.arange(order.size) - grp_start
                cap = self.disc.chargers[ns]
                if used is not None:
                    cap = cap - used[self.st_row[ns], k]
                denied = wi[order[rank >= cap]]
                want[denied] = False
            # apply charging
            ci = np.flatnonzero(want)
            if ci.size:
                cs = act[ci]
                d = d_ch[ci]
                nn = node[cs]
                rr = self.ch_row[nn]
                for b, blk in enumerate(self.blocks):
                    sel = self.block_of[cs] == b
                    if sel.any():
                        sep[cs[sel]] += blk.cc[rr[sel], k, d[sel]]
                np.add.at(U, (self.st_row[nn], np.full(cs.size, k)), 1)
                if record:
                    decisions.append((cs, np.full(cs.size, k), np.full(cs.size, K_CHARGE), d.copy(), nn.copy(),
                                      level[cs].copy()))
                level[cs] += d
                tnext[cs] = k + 1
            rest = np.flatnonzero(~want)
            if rest.size:
                is_wait = v_wait[rest] <= v_drive[rest]
                wi = rest[is_wait]
                cs = act[wi]
                if cs.size:
                    W[cs] += 1
                    tnext[cs] = k + 1
                    if record:
                        decisions.append((cs, np.full(cs.size, k), np.full(cs.size, K_WAIT),
                                          np.zeros(cs.size, np.int64), node[cs].copy(), level[cs].copy()))
                di = rest[~is_wait]
                cs = act[di]
                if cs.size:
                    e = e_drive[di]
                    if not np.all(np.isfinite(v_drive[di])):
                        raise RuntimeError("a car has no finite move (model inconsistency)")
                    end = np.minimum(k + self.tau[e], H)
                    sep[cs] += dc_r[e, k]
                    np.add.at(dv, (e, np.full(cs.size, k)), 1)
                    np.add.at(dv, (e, end), -1)
                    if record:
                        decisions.append((cs, np.full(cs.size, k), np.full(cs.size, K_DRIVE), e.copy(),
                                          node[cs].copy(), level[cs].copy()))
                    for b, blk in enumerate(self.blocks):
                        sel = self.block_of[cs] == b
                        if sel.any():
                            level[cs[sel]] -= blk.cons[e[sel]]
                    node[cs] = self.head[e]
                    tnext[cs] = k + self.tau[e]
                    oc = cs[k + self.tau[e] > H]
                    sep[oc] += self.terminal_values(oc, node[oc], level[oc])
                    done[oc] = True
        res = SimResult(sep=sep, v=np.cumsum(dv, axis=1)[:, :H], U=U, W=W, cost=0.0, decisions=decisions)
        res.cost = self.aggregate_cost(res)
        return res
