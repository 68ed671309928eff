"""Reader for TNTP network files (the TransportationNetworks `_net.tntp` / `_node.tntp` format).

A `_net.tntp` file starts with a metadata block of ``<KEY> value`` lines (``<NUMBER OF NODES>``,
``<NUMBER OF LINKS>``, ...) closed by ``<END OF METADATA>``; then come link rows, each ending with
``;``, whose columns are ``init_node term_node capacity length free_flow_time b power speed toll
link_type``. Lines starting with ``~`` are comments (the column header is one).

Units are not stored in the file; they differ per network (see each network's README):

* Chicago-Sketch, chicago-regional: miles, minutes (the defaults here);
* Eastern-Massachusetts: miles, hours; Anaheim: feet, minutes;
* Sioux Falls: free-flow times are in 0.01 h "often viewed as minutes", and lengths are set
  arbitrarily equal to them; reading it as miles/minutes (the defaults) gives 60 mph links.

The node file (``node X Y ;``) is optional; X is stored as `Node.lon` and Y as `Node.lat`.
Beware: Chicago-Sketch coordinates are Illinois State Plane feet, not degrees (a warning is
logged when the values cannot be degrees).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Literal

from solver_core.errors import LoaderError, ModelError
from solver_core.loaders.text import finite_number
from solver_core.network import Edge, Network, Node, Station

__all__ = ["LENGTH_UNITS_KM", "TIME_UNITS_H", "load_tntp"]

log = logging.getLogger(__name__)

#: Kilometres per unit of length.
LENGTH_UNITS_KM: dict[str, float] = {"mile": 1.609344, "km": 1.0, "ft": 0.0003048, "m": 0.001}
#: Hours per unit of time.
TIME_UNITS_H: dict[str, float] = {"min": 1.0 / 60.0, "h": 1.0}

LengthUnit = Literal["mile", "km", "ft", "m"]
TimeUnit = Literal["min", "h"]

_COLUMNS = ("init_node", "term_node", "capacity", "length", "free_flow_time", "b", "power", "speed")


def _node_id(text: str, where: str, n_nodes: int) -> str:
    """A node id `1..n_nodes` from `text`, as a string without leading zeros."""
    try:
        value = int(text)
    except ValueError:
        raise LoaderError(where, f"not an integer node id: {text!r}") from None
    if not 1 <= value <= n_nodes:
        raise LoaderError(where, f"node {value} is outside 1..{n_nodes} (<NUMBER OF NODES>)")
    return str(value)


def _read_metadata(lines: list[str], path: Path) -> tuple[dict[str, str], int]:
    """The ``<KEY> value`` pairs and the index of the first line after ``<END OF METADATA>``."""
    meta: dict[str, str] = {}
    for i, raw in enumerate(lines):
        line = raw.strip()
        if not line or line.startswith("~"):
            continue
        if line.upper().startswith("<END OF METADATA>"):
            return meta, i + 1
        if line.startswith("<") and ">" in line:
            key, _, value = line[1:].partition(">")
            meta[key.strip().upper()] = value.strip()
        else:
            raise LoaderError(f"{path}:{i + 1}", "data before <END OF METADATA>")
    raise LoaderError(str(path), "no <END OF METADATA> line: not a TNTP net file")


def _read_nodes(node_path: Path, n_nodes: int) -> dict[str, tuple[float, float]]:
    """Node id -> (lat, lon) from a ``node X Y ;`` file (X is lon, Y is lat)."""
    try:
        text = node_path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise LoaderError(str(node_path), f"cannot read: {exc}") from exc
    coords: dict[str, tuple[float, float]] = {}
    unknown = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip().rstrip(";").strip()
        if not line or line.startswith("~"):
            continue
        parts = line.split()
        if not parts[0].lstrip("-").isdigit():
            continue  # the "node X Y" header
        if len(parts) < 3:
            raise LoaderError(f"{node_path}:{lineno}", "expected the columns node X Y")
        if not 1 <= int(parts[0]) <= n_nodes:
            unknown += 1
            continue
        x = finite_number(parts[1], f"{node_path}:{lineno}:X")
        y = finite_number(parts[2], f"{node_path}:{lineno}:Y")
        coords.setdefault(str(int(parts[0])), (y, x))
    if unknown:
        log.warning("%s: ignored %d rows for nodes outside 1..%d", node_path, unknown, n_nodes)
    if any(abs(lat) > 90 or abs(lon) > 180 for lat, lon in coords.values()):
        log.warning("%s: coordinates are not degrees (projected?); stored as lat/lon unchanged", node_path)
    return coords


def load_tntp(
    net_path: str | Path,
    node_path: str | Path | None = None,
    *,
    length_unit: LengthUnit = "mile",
    time_unit: TimeUnit = "min",
    length_scale: float = 1.0,
    default_station: Station | None = None,
    default_speed_kmh: float = 100.0,
    name: str | None = None,
) -> Network:
    """Read a TNTP `_net.tntp` file (and optionally its `_node.tntp`) into a `Network`.

    `length_unit` ("mile", "km", "ft" or "m") and `time_unit` ("min" or "h") say how the
    length and free_flow_time columns are measured (see the module docstring per network);
    the speed column, used only when free_flow_time is 0, is read in length_unit per
    time_unit (Anaheim: ft/min). ``length_km = length * unit_km * length_scale``; the speed
    is computed from the unscaled length, so `length_scale` stretches distances and travel
    times alike at the real speed. Links with neither a free-flow time nor a speed get
    `default_speed_kmh`. Nodes are ``"1".."N"`` from ``<NUMBER OF NODES>``, each holding
    `default_station`. Zero-length links and self-loops are dropped, and of duplicate
    (tail, head) links the first is kept; both are counted in a logged warning.
    Raises `LoaderError` naming file, line and column for malformed content.
    """
    path = Path(net_path)
    if length_unit not in LENGTH_UNITS_KM:
        raise LoaderError("length_unit", f"must be one of {sorted(LENGTH_UNITS_KM)}, got {length_unit!r}")
    if time_unit not in TIME_UNITS_H:
        raise LoaderError("time_unit", f"must be one of {sorted(TIME_UNITS_H)}, got {time_unit!r}")
    if not (length_scale > 0 and math.isfinite(length_scale)):
        raise LoaderError("length_scale", "must be a finite number > 0")
    unit_km = LENGTH_UNITS_KM[length_unit]
    unit_h = TIME_UNITS_H[time_unit]
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except OSError as exc:
        raise LoaderError(str(path), f"cannot read: {exc}") from exc

    meta, start = _read_metadata(lines, path)
    if "NUMBER OF NODES" not in meta:
        raise LoaderError(f"{path}:<NUMBER OF NODES>", "missing from the metadata")
    try:
        n_nodes = int(meta["NUMBER OF NODES"])
    except ValueError:
        bad = meta["NUMBER OF NODES"]
        raise LoaderError(f"{path}:<NUMBER OF NODES>", f"not an integer: {bad!r}") from None
    if n_nodes < 1:
        raise LoaderError(f"{path}:<NUMBER OF NODES>", "must be >= 1")

    edges: list[Edge] = []
    seen: set[tuple[str, str]] = set()
    rows = dropped_zero = dropped_loop = dropped_dup = 0
    for lineno, raw in enumerate(lines[start:], start=start + 1):
        line = raw.strip()
        if not line or line.startswith("~"):
            continue
        parts = line.split(";", 1)[0].split()
        if not parts:
            continue
        rows += 1
        if len(parts) < 5:
            need = " ".join(_COLUMNS[:5])
            raise LoaderError(f"{path}:{lineno}", f"expected >= 5 columns ({need}), got {len(parts)}")
        at = {col: f"{path}:{lineno}:{col}" for col in _COLUMNS}
        tail = _node_id(parts[0], at["init_node"], n_nodes)
        head = _node_id(parts[1], at["term_node"], n_nodes)
        vals = {col: finite_number(parts[k], at[col]) for k, col in enumerate(_COLUMNS) if 2 <= k < len(parts)}
        length, fft = vals["length"], vals["free_flow_time"]
        for col in ("length", "free_flow_time", "speed"):
            if vals.get(col, 0.0) < 0:
                raise LoaderError(at[col], f"must be >= 0, got {vals[col]}")
        if vals["capacity"] <= 0:
            raise LoaderError(at["capacity"], f"must be > 0, got {vals['capacity']}")
        if tail == head:
            dropped_loop += 1
            continue
        if length == 0:
            dropped_zero += 1
            continue
        if (tail, head) in seen:
            dropped_dup += 1
            continue
        seen.add((tail, head))
        if fft > 0:
            speed = length * unit_km / (fft * unit_h)
        elif vals.get("speed", 0.0) > 0:
            speed = vals["speed"] * unit_km / unit_h
        else:
            speed = default_speed_kmh
        edges.append(
            Edge(
                tail, head, length * unit_km * length_scale, speed_kmh=speed, capacity=vals["capacity"],
                bpr_b=vals.get("b", 0.15), bpr_power=vals.get("power", 4.0),
            )
        )
    if dropped_zero or dropped_loop or dropped_dup:
        log.warning(
            "%s: dropped %d zero-length links, %d self-loops, %d duplicate links (kept the first)",
            path, dropped_zero, dropped_loop, dropped_dup,
        )
    declared = meta.get("NUMBER OF LINKS")
    if declared is not None and declared.isdigit() and int(declared) != rows:
        log.warning("%s: <NUMBER OF LINKS> says %s but %d link rows were read", path, declared, rows)

    coords = _read_nodes(Path(node_path), n_nodes) if node_path is not None else {}
    nodes = []
    for i in range(1, n_nodes + 1):
        lat, lon = coords.get(str(i), (None, None))
        nodes.append(Node(str(i), default_station, lat=lat, lon=lon))
    net_name = name or (path.name[: -len("_net.tntp")] if path.name.endswith("_net.tntp") else path.stem)
    try:
        return Network(tuple(nodes), tuple(edges), net_name)
    except ModelError as exc:
        raise LoaderError(f"{path}:{exc.field}", exc.reason) from exc
