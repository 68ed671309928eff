"""GraphML import/export of a `Network` (via networkx).

Node attributes: ``name``, ``lat``, ``lon``, ``chargers`` and ``power_kw``; a node is a station
exactly when it has ``chargers`` (``power_kw`` defaults to 50). Edge attributes: ``length_km``
(or ``length`` in the unit given by the graph attribute ``length_unit`` or the `length_unit`
option: "km", "m", "mile" or "ft"), ``speed_kmh``, ``capacity``, ``bpr_b``, ``bpr_power``;
missing optional ones take the `Edge` defaults. An undirected graph becomes two directed edges
per link. Price tables are not stored in GraphML: loaded stations always get `DEFAULT_TOU`.
`save_graphml` followed by `load_graphml` reproduces an equal `Network` when it uses
`DEFAULT_TOU` prices and every node has both or neither of lat/lon (floats are written in
shortest round-trip form). `save_graphml` also writes an integer edge attribute ``edge_order``;
when every edge has it, `load_graphml` restores that edge order (networkx itself returns edges
grouped by tail node, which would reorder `Network.edges`).
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import networkx as nx

from solver_core.errors import LoaderError, ModelError
from solver_core.loaders.tntp import LENGTH_UNITS_KM
from solver_core.network import DEFAULT_TOU, Edge, Network, Node, Station

__all__ = ["load_graphml", "save_graphml"]

log = logging.getLogger(__name__)

_EDGE_FLOATS = ("speed_kmh", "capacity", "bpr_b", "bpr_power")


def _float(value: Any, where: str) -> float:
    """`value` as a finite float, else a LoaderError at `where`."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise LoaderError(where, f"not a number: {value!r}") from None
    if not math.isfinite(out):
        raise LoaderError(where, f"not a finite number: {value!r}")
    return out


def _station(attrs: dict[str, Any], where: str) -> Station | None:
    """The station described by a node's ``chargers``/``power_kw``, or None without ``chargers``."""
    if "chargers" not in attrs:
        return None
    chargers = _float(attrs["chargers"], f"{where}.chargers")
    if chargers != int(chargers) or chargers < 0:
        raise LoaderError(f"{where}.chargers", f"must be an integer >= 0, got {attrs['chargers']!r}")
    power = _float(attrs.get("power_kw", 50.0), f"{where}.power_kw")
    try:
        return Station(int(chargers), power, DEFAULT_TOU)
    except ModelError as exc:
        raise LoaderError(f"{where}.{exc.field}", exc.reason) from exc


def load_graphml(
    path: str | Path, *, length_unit: str | None = None, name: str | None = None
) -> Network:
    """Read a GraphML file into a `Network` (attributes as in the module docstring).

    `length_unit` is used for a plain ``length`` edge attribute when the graph does not say
    (graph attribute ``length_unit``); ``length_km`` always wins. Self-loops and (in
    multigraphs) parallel edges after the first are dropped with a logged warning.
    Raises `LoaderError` naming the file, node or edge and attribute.
    """
    path = Path(path)
    try:
        g = nx.read_graphml(path)
    except (OSError, ET.ParseError, nx.NetworkXError, ValueError, KeyError) as exc:
        raise LoaderError(str(path), f"cannot read GraphML: {exc}") from exc
    unit = str(g.graph.get("length_unit", length_unit or "km"))
    if unit not in LENGTH_UNITS_KM:
        raise LoaderError(f"{path}:length_unit", f"must be one of {sorted(LENGTH_UNITS_KM)}, got {unit!r}")

    nodes: list[Node] = []
    for node_id, attrs in g.nodes(data=True):
        where = f"{path}:node {node_id}"
        lat = _float(attrs["lat"], f"{where}.lat") if "lat" in attrs else None
        lon = _float(attrs["lon"], f"{where}.lon") if "lon" in attrs else None
        nodes.append(Node(str(node_id), _station(attrs, where), str(attrs.get("name", "")), lat, lon))

    pairs: list[tuple[str, str, dict[str, Any]]] = []
    for u, v, attrs in g.edges(data=True):
        pairs.append((str(u), str(v), attrs))
        if not g.is_directed():
            pairs.append((str(v), str(u), attrs))
    if pairs and all("edge_order" in a for _, _, a in pairs):
        pairs.sort(key=lambda p: _float(p[2]["edge_order"], f"{path}:edge {p[0]}->{p[1]}.edge_order"))
    edges: list[Edge] = []
    seen: set[tuple[str, str]] = set()
    loops = dups = 0
    for u, v, attrs in pairs:
        where = f"{path}:edge {u}->{v}"
        if u == v:
            loops += 1
            continue
        if (u, v) in seen:
            dups += 1
            continue
        seen.add((u, v))
        if "length_km" in attrs:
            length_km = _float(attrs["length_km"], f"{where}.length_km")
        elif "length" in attrs:
            length_km = _float(attrs["length"], f"{where}.length") * LENGTH_UNITS_KM[unit]
        else:
            raise LoaderError(f"{where}.length_km", "missing (need length_km or length)")
        extra = {k: _float(attrs[k], f"{where}.{k}") for k in _EDGE_FLOATS if k in attrs}
        edges.append(Edge(u, v, length_km, **extra))
    if loops or dups:
        log.warning("%s: dropped %d self-loops and %d parallel edges (kept the first)", path, loops, dups)
    try:
        return Network(tuple(nodes), tuple(edges), name or str(g.graph.get("name") or path.stem))
    except ModelError as exc:
        raise LoaderError(f"{path}:{exc.field}", exc.reason) from exc


def save_graphml(network: Network, path: str | Path) -> None:
    """Write `network` as GraphML (directed), typing numbers so a reload gives an equal network.

    Station prices are not written; a warning is logged when some station's prices are not
    `DEFAULT_TOU`, since they will come back as `DEFAULT_TOU`.
    """
    g = network.to_networkx()
    for _, attrs in g.nodes(data=True):
        for key in ("lat", "lon", "power_kw"):
            if key in attrs:
                attrs[key] = float(attrs[key])  # one GraphML type per key: int and float mixed fail
        if "chargers" in attrs:
            attrs["chargers"] = int(attrs["chargers"])
    for i, e in enumerate(network.edges):
        attrs = g.edges[e.tail, e.head]
        for key in ("length_km", *_EDGE_FLOATS):
            attrs[key] = float(attrs[key])
        attrs["edge_order"] = i
    if any(n.station is not None and n.station.prices != DEFAULT_TOU for n in network.nodes):
        log.warning("%s: station price tables are not stored in GraphML (reload uses DEFAULT_TOU)", path)
    nx.write_graphml(g, Path(path))
