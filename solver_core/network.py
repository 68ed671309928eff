"""The highway network: nodes (optionally holding a charging station), directed edges, prices."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import networkx as nx

from solver_core.errors import ModelError


@dataclass(frozen=True)
class PriceSegment:
    """Electricity price in $/kWh from `start_hour` (hour of day, 0-24) until the next segment."""

    start_hour: float
    price_per_kwh: float


@dataclass(frozen=True)
class TouPrices:
    """A time-of-use price table over one day; the first segment must start at hour 0."""

    segments: tuple[PriceSegment, ...]

    def __post_init__(self) -> None:
        if not self.segments:
            raise ModelError("prices", "at least one price segment is needed")
        if self.segments[0].start_hour != 0:
            raise ModelError("prices[0].start_hour", "the first segment must start at hour 0")
        hours = [s.start_hour for s in self.segments]
        if hours != sorted(hours) or len(set(hours)) != len(hours):
            raise ModelError("prices", "segment start hours must be strictly increasing")
        for i, s in enumerate(self.segments):
            if not 0 <= s.start_hour < 24:
                raise ModelError(f"prices[{i}].start_hour", "must be in [0, 24)")
            if s.price_per_kwh < 0 or not math.isfinite(s.price_per_kwh):
                raise ModelError(f"prices[{i}].price_per_kwh", "must be a finite number >= 0")

    def price_at(self, hour_of_day: float) -> float:
        """Price in $/kWh at a (possibly > 24) hour, wrapping around midnight."""
        h = hour_of_day % 24.0
        price = self.segments[0].price_per_kwh
        for seg in self.segments:
            if seg.start_hour <= h + 1e-12:
                price = seg.price_per_kwh
            else:
                break
        return price

    @property
    def mean_price(self) -> float:
        """Time-weighted mean price over the day."""
        total = 0.0
        for i, seg in enumerate(self.segments):
            end = self.segments[i + 1].start_hour if i + 1 < len(self.segments) else 24.0
            total += seg.price_per_kwh * (end - seg.start_hour)
        return total / 24.0


#: A typical commercial time-of-use tariff: off-peak night, shoulder day, evening peak.
DEFAULT_TOU = TouPrices(
    (
        PriceSegment(0.0, 0.12),
        PriceSegment(7.0, 0.22),
        PriceSegment(16.0, 0.35),
        PriceSegment(21.0, 0.22),
    )
)


@dataclass(frozen=True)
class Station:
    """A charging station: `chargers` identical plugs of `power_kw` each, with a price table."""

    chargers: int
    power_kw: float = 50.0
    prices: TouPrices = DEFAULT_TOU

    def __post_init__(self) -> None:
        if isinstance(self.chargers, bool) or not isinstance(self.chargers, int) or self.chargers < 0:
            raise ModelError("station.chargers", "must be an integer >= 0")
        if not (self.power_kw > 0 and math.isfinite(self.power_kw)):
            raise ModelError("station.power_kw", "must be a finite number > 0")


@dataclass(frozen=True)
class Node:
    """An intersection; `station` is None where there is no charging station."""

    id: str
    station: Station | None = None
    name: str = ""
    lat: float | None = None
    lon: float | None = None


@dataclass(frozen=True)
class Edge:
    """A directed road segment from `tail` to `head`.

    `capacity` (vehicles/hour), `bpr_b` and `bpr_power` feed the reported BPR travel time only.
    """

    tail: str
    head: str
    length_km: float
    speed_kmh: float = 100.0
    capacity: float = 2000.0
    bpr_b: float = 0.15
    bpr_power: float = 4.0

    @property
    def free_flow_hours(self) -> float:
        """Free-flow travel time in hours."""
        return self.length_km / self.speed_kmh

    def bpr_hours(self, flow_veh_per_h: float) -> float:
        """BPR travel time t0 * (1 + b * (v/c)^power) in hours."""
        ratio = flow_veh_per_h / self.capacity if self.capacity > 0 else 0.0
        return self.free_flow_hours * (1.0 + self.bpr_b * ratio**self.bpr_power)


@dataclass(frozen=True)
class Network:
    """A directed highway graph; validated on construction (unique ids, known endpoints)."""

    nodes: tuple[Node, ...]
    edges: tuple[Edge, ...]
    name: str = "network"
    _index: dict[str, int] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.nodes:
            raise ModelError("network.nodes", "the network has no nodes")
        index: dict[str, int] = {}
        for i, node in enumerate(self.nodes):
            if not isinstance(node.id, str) or not node.id:
                raise ModelError(f"network.nodes[{i}].id", "must be a non-empty string")
            if node.id in index:
                raise ModelError(f"network.nodes[{i}].id", f"duplicate node id {node.id!r}")
            index[node.id] = i
        seen: set[tuple[str, str]] = set()
        for i, e in enumerate(self.edges):
            for end in ("tail", "head"):
                if getattr(e, end) not in index:
                    raise ModelError(f"network.edges[{i}].{end}", f"unknown node {getattr(e, end)!r}")
            if e.tail == e.head:
                raise ModelError(f"network.edges[{i}]", "self-loops are not allowed")
            if (e.tail, e.head) in seen:
                raise ModelError(f"network.edges[{i}]", f"duplicate edge {e.tail}->{e.head}")
            seen.add((e.tail, e.head))
            for attr in ("length_km", "speed_kmh"):
                v = getattr(e, attr)
                if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                    raise ModelError(f"network.edges[{i}].{attr}", "must be a finite number > 0")
            if not (e.capacity > 0 and math.isfinite(e.capacity)):
                raise ModelError(f"network.edges[{i}].capacity", "must be a finite number > 0")
        object.__setattr__(self, "_index", index)

    def node_index(self, node_id: str) -> int:
        """Position of a node id in `nodes`; KeyError if unknown."""
        return self._index[node_id]

    def has_node(self, node_id: str) -> bool:
        return node_id in self._index

    @cached_property
    def edge_index(self) -> dict[tuple[str, str], int]:
        """Position of each (tail, head) pair in `edges`."""
        return {(e.tail, e.head): i for i, e in enumerate(self.edges)}

    @cached_property
    def out_edges(self) -> tuple[tuple[int, ...], ...]:
        """For each node position, the positions of its outgoing edges."""
        out: list[list[int]] = [[] for _ in self.nodes]
        for i, e in enumerate(self.edges):
            out[self._index[e.tail]].append(i)
        return tuple(tuple(x) for x in out)

    @property
    def station_count(self) -> int:
        return sum(1 for n in self.nodes if n.station is not None)

    def with_chargers(self, node_id: str, chargers: int) -> Network:
        """A copy with the station at `node_id` set to `chargers` plugs in service."""
        i = self.node_index(node_id)
        node = self.nodes[i]
        if node.station is None:
            raise ModelError("node", f"node {node_id!r} has no station")
        st = Station(chargers, node.station.power_kw, node.station.prices)
        nodes = list(self.nodes)
        nodes[i] = Node(node.id, st, node.name, node.lat, node.lon)
        return Network(tuple(nodes), self.edges, self.name)

    def to_networkx(self) -> nx.DiGraph:
        """A networkx DiGraph with node and edge attributes (for analysis and GraphML export)."""
        g = nx.DiGraph(name=self.name)
        for n in self.nodes:
            attrs: dict[str, object] = {"name": n.name}
            if n.lat is not None and n.lon is not None:
                attrs.update(lat=n.lat, lon=n.lon)
            if n.station is not None:
                attrs.update(chargers=n.station.chargers, power_kw=n.station.power_kw)
            g.add_node(n.id, **attrs)
        for e in self.edges:
            g.add_edge(
                e.tail, e.head, length_km=e.length_km, speed_kmh=e.speed_kmh,
                capacity=e.capacity, bpr_b=e.bpr_b, bpr_power=e.bpr_power,
            )
        return g
