"""Loader for the Irish highway EV charging instance (JuneX2000/Ireland-Highway-Network-Instance).

Files read from the instance folder ("Irish Highway Network Instance"), all UTF-8 with a BOM
and CRLF line ends:

``Irish_Highway_Nodes.csv``
    ``Nodes, Latitude, Longtitude`` (sic), ``Degree, Settlement, Population, Classification``.
    Coordinates are DMS strings such as ``54°57'01"N`` / ``8°21'30"W``, converted to decimal
    degrees (deg + min/60 + sec/3600), negative for S and W. `Settlement` becomes `Node.name`.
``Irish_Highway_Links.csv``
    ``Origin, Destination, " Edge Length (km)"``; header names and values carry stray spaces
    and are stripped. Every row is one directed edge (304 rows = 152 two-way roads). The file
    has no speeds: every edge gets `speed_kmh` (default 100 km/h).
``Irish_Highway_Traffic_Flow.csv``
    A 60 x 60 EV origin-destination matrix over the 60 "Center" nodes: the header row (first
    cell ``O-D pairs``) lists destination node ids, each row starts with its origin node id.
    The matrix is asymmetric, its diagonal is 0; `od` keeps the entries > 0 (3,540 pairs).
    The README gives no unit (the values are "EV traffic flow volumes").
``Existing charging stations in Ireland for Nordic.csv``
    21 sites, then empty rows (skipped). Neither README documents the columns; the rules are:

    * Plug columns come in (count, kW) pairs: ``Max. CCS, CCS kW``, ``Max. CHAdeMO, CHAdeMO kW``,
      ``Max. Fast AC, AC Fast kW`` and the AC socket pair. The header labels the last pair
      ``AC Socket kW, Max. AC Socket``, but the values are (count, kW) like the others: rows
      read ``2, 22`` (two 22 kW sockets, the usual AC socket power), never 22 sockets of 2 kW.
      So the last pair is read by position as (count, kW).
    * kW strings are lists of ``kW`` or ``kW(count)`` parts separated by ASCII or full-width
      commas (``150, 50``, ``150,50``, ``150\uff0c50``, ``200(2), 150(5)``, ``200(8)``). A part
      without a count is one plug, except a lone value, which covers all plugs of the column
      (``200`` with ``Max. CCS`` 4 is four 200 kW plugs). In this file every parsed count
      matches its ``Max.`` column; a mismatch raises `LoaderError` rather than guessing.
    * DC posts = max(Max. CCS, Max. CHAdeMO): a CCS and a CHAdeMO connector on one post share
      one DC charger (usually only one charges at a time), so CHAdeMO plugs add no chargers.
      The AC connector of triple-standard posts is likewise not counted at DC sites.
    * Station power = the highest DC kW of the site (its best plug; a plug-count-weighted mean
      would be the conservative alternative). ``200(2), 150(5)`` -> 7 chargers at 200 kW.
    * AC-only sites (5 sites, all two 22 kW sockets) become AC stations (AC plug count at the
      highest AC kW) with ``ac_only="station"`` (default), or no station with ``"skip"``.
    * Several sites on one node merge: DC chargers summed, power = max. AC-only sites on a
      node that also has a DC site do not add chargers (a `Station` has one plug type).
    * ``Nearest Node`` is a node id, or ``A(B)`` for two sites (``50(52)``, ``22(33)``). Both
      pairs are road links (50-52: 29.4 km, 22-33: 27.8 km), so ``A(B)`` reads as "on link
      A-B". With ``ambiguous_node="nearest"`` (default) the site goes to the candidate that is
      closer great-circle to its coordinates: Obama Plaza (Moneygall) is 10.9 km from 52
      Roscrea and 21.0 km from 50 Nenagh -> 52; Ballinalack is 12.0 km from 22
      Edgeworthstown and 14.5 km from 33 Mullingar -> 22. ``"first"`` always takes A.
      Single-node entries are kept as written even when another node is closer (the authors
      seem to map along the highway: Laghey is 4.9 km from node 6 but listed at node 7).
"""

from __future__ import annotations

import csv
import logging
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from solver_core.errors import LoaderError, ModelError
from solver_core.loaders.text import finite_number
from solver_core.network import Edge, Network, Node, Station

__all__ = [
    "IRISH_FOLDER",
    "ChargingSite",
    "IrishNetwork",
    "dms_to_degrees",
    "load_ireland",
    "parse_power",
]

log = logging.getLogger(__name__)

#: Sub-folder of the Ireland-Highway data set holding the Irish instance.
IRISH_FOLDER = "Irish Highway Network Instance"
NODES_FILE = "Irish_Highway_Nodes.csv"
LINKS_FILE = "Irish_Highway_Links.csv"
FLOW_FILE = "Irish_Highway_Traffic_Flow.csv"
SITES_FILE = "Existing charging stations in Ireland for Nordic.csv"

_EARTH_RADIUS_KM = 6371.0088
# degrees, optional minutes (' or prime U+2032), optional seconds (" or '' or double prime U+2033), hemisphere
_DMS = re.compile(r"""^\s*(\d+(?:\.\d+)?)\s*°\s*(?:(\d+(?:\.\d+)?)\s*['\u2032]\s*)?"""
                  r"""(?:(\d+(?:\.\d+)?)\s*(?:"|\u2033|'')\s*)?([NSEWnsew])\s*$""")
_POWER_PART = re.compile(r"^(\d+(?:\.\d+)?)\s*(?:kW)?\s*(?:\(\s*(\d+)\s*\))?$", re.IGNORECASE)
_NEAREST = re.compile(r"^\s*(\d+)\s*(?:\(\s*(\d+)\s*\))?\s*$")
_SITE_COLUMNS = (
    "Location", "Nearest Node", "Latitude", "Longitude", "Max. CCS", "CCS kW", "Max. CHAdeMO",
    "CHAdeMO kW", "Max. Fast AC", "AC Fast kW", "AC Socket kW", "Max. AC Socket", "Open Hours",
)

PowerList = tuple[tuple[float, int], ...]


@dataclass(frozen=True)
class ChargingSite:
    """One row of the existing-stations file; plug lists are ((kW, count), ...)."""

    location: str
    node: str  # the network node the site is mapped onto
    nearest_node_text: str  # as written in the file, e.g. "50(52)"
    lat: float
    lon: float
    ccs: PowerList
    chademo: PowerList
    ac_fast: PowerList
    ac_socket: PowerList
    open_hours: str
    line: int  # 1-based line number in the file

    @property
    def dc_chargers(self) -> int:
        """DC posts: CCS and CHAdeMO connectors on one post share it, so the larger count."""
        return max(sum(n for _, n in self.ccs), sum(n for _, n in self.chademo))

    @property
    def dc_power_kw(self) -> float:
        """Highest DC power at the site (0 if it has no DC plug)."""
        return max((kw for kw, _ in self.ccs + self.chademo), default=0.0)

    @property
    def ac_chargers(self) -> int:
        return sum(n for _, n in self.ac_fast + self.ac_socket)

    @property
    def ac_power_kw(self) -> float:
        return max((kw for kw, _ in self.ac_fast + self.ac_socket), default=0.0)


@dataclass(frozen=True)
class IrishNetwork:
    """The Irish network, its existing charging sites and the EV OD flows keyed (origin, dest)."""

    network: Network
    sites: list[ChargingSite]
    od: dict[tuple[str, str], float]


def dms_to_degrees(text: str, where: str = "coordinate") -> float:
    """Decimal degrees from a DMS string like ``54°57'01"N``; S and W are negative."""
    m = _DMS.match(text)
    if m is None:
        raise LoaderError(where, f"not a DMS coordinate like 54°57'01\"N: {text!r}")
    deg, minutes, seconds = float(m[1]), float(m[2] or 0), float(m[3] or 0)
    if minutes >= 60 or seconds >= 60:
        raise LoaderError(where, f"minutes and seconds must be < 60: {text!r}")
    value = deg + minutes / 60.0 + seconds / 3600.0
    hemi = m[4].upper()
    if value > (90 if hemi in "NS" else 180):
        raise LoaderError(where, f"out of range: {text!r}")
    return -value if hemi in "SW" else value


def parse_power(text: str, plugs: int, where: str = "power") -> PowerList:
    """((kW, count), ...) from a kW cell and its plug count (rules in the module docstring)."""
    cleaned = text.replace("\uff0c", ",").replace("\u3001", ",").strip()  # full-width / ideographic commas
    if plugs == 0 and cleaned in ("", "0"):
        return ()
    parts = [p.strip() for p in cleaned.split(",") if p.strip()]
    if not parts:
        raise LoaderError(where, f"{plugs} plugs but no kW given")
    parsed: list[tuple[float, int | None]] = []
    for part in parts:
        m = _POWER_PART.match(part)
        if m is None:
            raise LoaderError(where, f"cannot read power {part!r} in {text!r} (expected kW or kW(count))")
        parsed.append((float(m[1]), int(m[2]) if m[2] else None))
    if len(parsed) == 1 and parsed[0][1] is None:
        parsed = [(parsed[0][0], plugs)]
    out = tuple((kw, 1 if n is None else n) for kw, n in parsed)
    if any(kw <= 0 for kw, _ in out) or any(n <= 0 for _, n in out):
        raise LoaderError(where, f"kW and counts must be > 0: {text!r}")
    total = sum(n for _, n in out)
    if total != plugs:
        raise LoaderError(where, f"{text!r} lists {total} plugs but the Max. column says {plugs}")
    return out


def _haversine_km(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance in km."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * _EARTH_RADIUS_KM * math.asin(math.sqrt(h))


def _rows(path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, stripped cells) of a BOM/CRLF CSV file, header included, blank rows skipped."""
    try:
        with path.open(encoding="utf-8-sig", newline="") as f:
            reader = csv.reader(f)
            for row in reader:
                cells = [c.strip() for c in row]
                if any(cells):
                    yield reader.line_num, cells
    except OSError as exc:
        raise LoaderError(str(path), f"cannot read: {exc}") from exc
    except (csv.Error, UnicodeDecodeError) as exc:
        raise LoaderError(str(path), f"not a readable CSV file: {exc}") from exc


def _table(path: Path, required: tuple[str, ...]) -> tuple[dict[str, int], list[tuple[int, list[str]]]]:
    """Header name -> column position (names stripped) and the data rows; checks `required`."""
    rows = list(_rows(path))
    if not rows:
        raise LoaderError(str(path), "empty file")
    header = {name: i for i, name in enumerate(rows[0][1])}
    missing = [c for c in required if c not in header]
    if missing:
        raise LoaderError(f"{path}:1", f"missing columns {missing}; found {list(header)}")
    return header, rows[1:]


def _cell(row: list[str], col: int) -> str:
    return row[col] if col < len(row) else ""


def _count(text: str, where: str) -> int:
    try:
        value = int(text or "0")
    except ValueError:
        raise LoaderError(where, f"not an integer plug count: {text!r}") from None
    if value < 0:
        raise LoaderError(where, f"must be >= 0, got {value}")
    return value


def _read_nodes(path: Path) -> list[Node]:
    """Nodes with decimal-degree coordinates and the settlement as name."""
    lon_col = "Longtitude"
    header, rows = _table(path, ("Nodes", "Latitude"))
    if lon_col not in header:
        lon_col = "Longitude"
        if lon_col not in header:
            raise LoaderError(f"{path}:1", "missing column Longtitude/Longitude")
    nodes: list[Node] = []
    seen: set[str] = set()
    for line, row in rows:
        node_id = _cell(row, header["Nodes"])
        if not node_id.isdigit():
            raise LoaderError(f"{path}:{line}:Nodes", f"not a node number: {node_id!r}")
        node_id = str(int(node_id))
        if node_id in seen:
            raise LoaderError(f"{path}:{line}:Nodes", f"duplicate node {node_id}")
        seen.add(node_id)
        lat = dms_to_degrees(_cell(row, header["Latitude"]), f"{path}:{line}:Latitude")
        lon = dms_to_degrees(_cell(row, header[lon_col]), f"{path}:{line}:{lon_col}")
        name = _cell(row, header["Settlement"]) if "Settlement" in header else ""
        nodes.append(Node(node_id, None, name, lat, lon))
    return nodes


def _read_links(path: Path, known: set[str], speed_kmh: float) -> list[Edge]:
    """One directed edge per row; unknown nodes, loops, duplicates and bad lengths are errors."""
    length_col = "Edge Length (km)"
    header, rows = _table(path, ("Origin", "Destination", length_col))
    edges: list[Edge] = []
    seen: set[tuple[str, str]] = set()
    for line, row in rows:
        ends = []
        for col in ("Origin", "Destination"):
            text = _cell(row, header[col])
            if not text.isdigit() or str(int(text)) not in known:
                raise LoaderError(f"{path}:{line}:{col}", f"unknown node {text!r}")
            ends.append(str(int(text)))
        tail, head = ends
        length = finite_number(_cell(row, header[length_col]), f"{path}:{line}:{length_col}")
        if length <= 0:
            raise LoaderError(f"{path}:{line}:{length_col}", f"must be > 0, got {length}")
        if tail == head:
            raise LoaderError(f"{path}:{line}", f"self-loop at node {tail}")
        if (tail, head) in seen:
            raise LoaderError(f"{path}:{line}", f"duplicate link {tail}->{head}")
        seen.add((tail, head))
        edges.append(Edge(tail, head, length, speed_kmh=speed_kmh))
    return edges


def _read_od(path: Path, known: set[str]) -> dict[tuple[str, str], float]:
    """Positive entries of the OD matrix (header row = destinations, first column = origins)."""
    rows = list(_rows(path))
    if not rows:
        raise LoaderError(str(path), "empty file")
    dests = rows[0][1][1:]
    for i, d in enumerate(dests, start=2):
        if d not in known:
            raise LoaderError(f"{path}:1:column {i}", f"unknown destination node {d!r}")
    od: dict[tuple[str, str], float] = {}
    for line, row in rows[1:]:
        origin = row[0]
        if origin not in known:
            raise LoaderError(f"{path}:{line}:column 1", f"unknown origin node {origin!r}")
        if len(row) - 1 != len(dests):
            raise LoaderError(f"{path}:{line}", f"{len(row) - 1} values for {len(dests)} destinations")
        for i, (dest, text) in enumerate(zip(dests, row[1:], strict=True), start=2):
            value = finite_number(text, f"{path}:{line}:column {i}")
            if value < 0:
                raise LoaderError(f"{path}:{line}:column {i}", f"negative flow {value}")
            if value > 0 and origin != dest:
                od[(origin, dest)] = value
    return od


def _read_sites(
    path: Path, nodes: dict[str, Node], ambiguous_node: Literal["nearest", "first"]
) -> list[ChargingSite]:
    """All filled rows of the existing-stations file (rules in the module docstring)."""
    header, rows = _table(path, _SITE_COLUMNS)
    col = {name: header[name] for name in _SITE_COLUMNS}
    sites: list[ChargingSite] = []
    for line, row in rows:
        at = {name: f"{path}:{line}:{name}" for name in _SITE_COLUMNS}

        def cell(name: str, row: list[str] = row) -> str:
            return _cell(row, col[name])

        location = cell("Location")
        if not location:
            raise LoaderError(at["Location"], "empty location in a non-empty row")
        lat = finite_number(cell("Latitude"), at["Latitude"])
        lon = finite_number(cell("Longitude"), at["Longitude"])
        written = cell("Nearest Node")
        m = _NEAREST.match(written)
        if m is None:
            raise LoaderError(at["Nearest Node"], f"expected N or N(M), got {written!r}")
        candidates = [str(int(g)) for g in m.groups() if g is not None]
        for c in candidates:
            if c not in nodes:
                raise LoaderError(at["Nearest Node"], f"unknown node {c}")
        node = candidates[0]
        if len(candidates) > 1 and ambiguous_node == "nearest":
            dist = {c: _haversine_km(lat, lon, nodes[c].lat or 0.0, nodes[c].lon or 0.0) for c in candidates}
            node = min(candidates, key=lambda c: dist[c])
            log.info("%s:%d: %r -> node %s (distances %s km)", path, line, written, node, dist)
        # positional (count, kW) pairs; the last pair's header labels are swapped in the file
        socket_n, socket_kw = cell("AC Socket kW"), cell("Max. AC Socket")
        sites.append(
            ChargingSite(
                location=location,
                node=node,
                nearest_node_text=written,
                lat=lat,
                lon=lon,
                ccs=parse_power(cell("CCS kW"), _count(cell("Max. CCS"), at["Max. CCS"]), at["CCS kW"]),
                chademo=parse_power(
                    cell("CHAdeMO kW"), _count(cell("Max. CHAdeMO"), at["Max. CHAdeMO"]), at["CHAdeMO kW"]
                ),
                ac_fast=parse_power(
                    cell("AC Fast kW"), _count(cell("Max. Fast AC"), at["Max. Fast AC"]), at["AC Fast kW"]
                ),
                ac_socket=parse_power(socket_kw, _count(socket_n, at["AC Socket kW"]), at["Max. AC Socket"]),
                open_hours=cell("Open Hours"),
                line=line,
            )
        )
    return sites


def _stations(sites: list[ChargingSite], ac_only: Literal["station", "skip"]) -> dict[str, Station]:
    """Node id -> merged station (DC chargers summed at max kW; AC-only nodes per `ac_only`)."""
    by_node: dict[str, list[ChargingSite]] = {}
    for s in sites:
        by_node.setdefault(s.node, []).append(s)
    out: dict[str, Station] = {}
    for node, group in by_node.items():
        dc = [s for s in group if s.dc_chargers > 0]
        if dc:
            out[node] = Station(sum(s.dc_chargers for s in dc), max(s.dc_power_kw for s in dc))
        elif ac_only == "station":
            ac = [s for s in group if s.ac_chargers > 0]
            if ac:
                out[node] = Station(sum(s.ac_chargers for s in ac), max(s.ac_power_kw for s in ac))
    return out


def _find_folder(folder: Path) -> Path:
    """The instance folder: `folder` itself, or its "Irish Highway Network Instance" child."""
    if (folder / NODES_FILE).is_file():
        return folder
    if (folder / IRISH_FOLDER / NODES_FILE).is_file():
        return folder / IRISH_FOLDER
    raise LoaderError(str(folder), f"no {NODES_FILE} here or in {IRISH_FOLDER!r}")


def load_ireland(
    folder: str | Path,
    *,
    station_mode: Literal["existing", "every_node"] = "existing",
    chargers_per_node: int = 2,
    power_kw: float = 50.0,
    speed_kmh: float = 100.0,
    ac_only: Literal["station", "skip"] = "station",
    ambiguous_node: Literal["nearest", "first"] = "nearest",
) -> IrishNetwork:
    """Load the Irish highway instance from `folder` (the instance folder or its parent).

    ``station_mode="existing"`` puts the merged existing charging sites on their nodes;
    ``"every_node"`` gives every node ``Station(chargers_per_node, power_kw)`` (candidate
    sites for location studies; the existing sites are still returned in `sites`).
    `speed_kmh` is the speed of every link (the file has none). Parsing rules are in the
    module docstring. Raises `LoaderError` naming the file, line and column.
    """
    if station_mode not in ("existing", "every_node"):
        raise LoaderError("station_mode", f"must be 'existing' or 'every_node', got {station_mode!r}")
    if ac_only not in ("station", "skip"):
        raise LoaderError("ac_only", f"must be 'station' or 'skip', got {ac_only!r}")
    if ambiguous_node not in ("nearest", "first"):
        raise LoaderError("ambiguous_node", f"must be 'nearest' or 'first', got {ambiguous_node!r}")
    base = _find_folder(Path(folder))
    nodes = _read_nodes(base / NODES_FILE)
    by_id = {n.id: n for n in nodes}
    edges = _read_links(base / LINKS_FILE, set(by_id), speed_kmh)
    sites = _read_sites(base / SITES_FILE, by_id, ambiguous_node)
    od = _read_od(base / FLOW_FILE, set(by_id))
    try:
        if station_mode == "every_node":
            uniform = Station(chargers_per_node, power_kw)
            stations = {n.id: uniform for n in nodes}
        else:
            stations = _stations(sites, ac_only)
        placed = tuple(Node(n.id, stations.get(n.id), n.name, n.lat, n.lon) for n in nodes)
        network = Network(placed, tuple(edges), "Irish highway")
    except ModelError as exc:
        if isinstance(exc, LoaderError):
            raise
        raise LoaderError(f"{base}:{exc.field}", exc.reason) from exc
    return IrishNetwork(network, sites, od)
