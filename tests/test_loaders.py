"""Tests of the network loaders on the real data in ../shared/data and on small bad files."""

from __future__ import annotations

import logging
import math
import sys
import types
from pathlib import Path

import pytest

from solver_core.errors import LoaderError
from solver_core.loaders import (
    IrishNetwork,
    dms_to_degrees,
    load_graphml,
    load_ireland,
    load_network,
    load_tntp,
    parse_power,
    save_graphml,
)
from solver_core.network import DEFAULT_TOU, Edge, Network, Node, Station

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TN = DATA / "TransportationNetworks"
SIOUX = TN / "SiouxFalls"
CHICAGO = TN / "Chicago-Sketch"
IRELAND = DATA / "Ireland-Highway"
IRISH = IRELAND / "Irish Highway Network Instance"

needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared data folder {DATA} is missing")

TNTP_HEADER = (
    "<NUMBER OF ZONES> 3\n<NUMBER OF NODES> 3\n<FIRST THRU NODE> 1\n<NUMBER OF LINKS> {links}\n"
    "<END OF METADATA>\n\n"
    "~ init_node term_node capacity length free_flow_time b power speed toll link_type ;\n"
)


def _write_tntp(tmp_path: Path, rows: list[str], name: str = "bad_net.tntp") -> Path:
    path = tmp_path / name
    path.write_text(TNTP_HEADER.format(links=len(rows)) + "".join(f"\t{r}\t;\n" for r in rows))
    return path


@pytest.fixture(scope="module")
def irish() -> IrishNetwork:
    if not IRISH.is_dir():
        pytest.skip(f"Irish data folder {IRISH} is missing")
    return load_ireland(IRELAND)


# --- TNTP -------------------------------------------------------------------------------------


@needs_data
def test_sioux_falls_counts_units_and_coordinates() -> None:
    net = load_tntp(SIOUX / "SiouxFalls_net.tntp", SIOUX / "SiouxFalls_node.tntp")
    assert (len(net.nodes), len(net.edges)) == (24, 76)
    assert [n.id for n in net.nodes] == [str(i) for i in range(1, 25)]
    e = net.edges[net.edge_index[("1", "2")]]
    assert e.length_km == pytest.approx(6 * 1.609344)  # 6 "miles", free-flow time 6 "minutes"
    assert e.speed_kmh == pytest.approx(60 * 1.609344)
    assert e.capacity == pytest.approx(25900.20064)
    assert (e.bpr_b, e.bpr_power) == (0.15, 4.0)
    assert net.edges[net.edge_index[("4", "5")]].length_km == pytest.approx(2 * 1.609344)
    assert (net.nodes[0].lon, net.nodes[0].lat) == pytest.approx((-96.77041974, 43.61282792))
    assert net.name == "SiouxFalls"
    assert net.station_count == 0


@needs_data
@pytest.mark.parametrize("scale", [1.0, 2.5])
def test_tntp_length_unit_and_scale(scale: float) -> None:
    miles = load_tntp(SIOUX / "SiouxFalls_net.tntp", length_scale=scale)
    km = load_tntp(SIOUX / "SiouxFalls_net.tntp", length_unit="km", time_unit="h")
    for em, ek in zip(miles.edges, km.edges, strict=True):
        assert em.length_km == pytest.approx(ek.length_km * 1.609344 * scale)  # km run: raw numbers
        assert em.speed_kmh == pytest.approx(60 * 1.609344)  # scale keeps the speed
        assert ek.speed_kmh == pytest.approx(1.0)  # 6 km in 6 h
    assert sum(e.length_km for e in km.edges) == pytest.approx(
        sum(float(line.split()[3]) for line in (SIOUX / "SiouxFalls_net.tntp").read_text().splitlines()
            if line.strip()[:1].isdigit())
    )


@needs_data
def test_chicago_sketch_counts_and_speeds() -> None:
    station = Station(4, 150.0)
    net = load_tntp(CHICAGO / "ChicagoSketch_net.tntp", default_station=station)
    assert (len(net.nodes), len(net.edges)) == (933, 2950)
    assert all(n.station == station for n in net.nodes)
    first = net.edges[0]  # 1 547 49500 0.86267 0 ...: zone connector without time or speed
    assert (first.tail, first.head) == ("1", "547")
    assert first.length_km == pytest.approx(0.86267 * 1.609344)
    assert first.speed_kmh == 100.0
    last = net.edges[-1]  # 933 534 3500 6.10762 5.96
    assert last.length_km == pytest.approx(6.10762 * 1.609344)
    assert last.speed_kmh == pytest.approx(6.10762 / (5.96 / 60) * 1.609344)
    assert sum(1 for e in net.edges if e.speed_kmh == 100.0) == 774


def test_tntp_speed_column_and_drops(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = _write_tntp(tmp_path, [
        "1 2 100 2 0 0.15 4 30 0 1",  # no time: speed column in miles per minute
        "1 2 100 9 9 0.15 4 0 0 1",  # duplicate: dropped
        "2 2 100 1 1 0.15 4 0 0 1",  # self-loop: dropped
        "2 3 100 0 1 0.15 4 0 0 1",  # zero length: dropped
        "3 1 100 1.5 3 0.5 2",  # short row: b, power given, speed/toll/type missing
    ])
    with caplog.at_level(logging.WARNING):
        net = load_tntp(path, length_unit="km")
    assert [(e.tail, e.head) for e in net.edges] == [("1", "2"), ("3", "1")]
    assert net.edges[0].speed_kmh == pytest.approx(30 * 60)
    assert net.edges[1].speed_kmh == pytest.approx(30.0)
    assert (net.edges[1].bpr_b, net.edges[1].bpr_power) == (0.5, 2.0)
    assert "1 zero-length links, 1 self-loops, 1 duplicate links" in caplog.text


@pytest.mark.parametrize(
    ("row", "field"),
    [
        ("1 2 100 abc 1 0.15 4 0 0 1", ":8:length"),
        ("1 7 100 1 1 0.15 4 0 0 1", ":8:term_node"),
        ("1 2 0 1 1 0.15 4 0 0 1", ":8:capacity"),
        ("1 2 100 -1 1 0.15 4 0 0 1", ":8:length"),
        ("1 2 100", ":8"),
    ],
)
def test_tntp_bad_rows_name_file_line_field(tmp_path: Path, row: str, field: str) -> None:
    path = _write_tntp(tmp_path, [row])
    with pytest.raises(LoaderError) as info:
        load_tntp(path)
    assert info.value.field.startswith(str(path))
    assert info.value.field.endswith(field)


def test_tntp_bad_metadata(tmp_path: Path) -> None:
    no_end = tmp_path / "a_net.tntp"
    no_end.write_text("<NUMBER OF NODES> 3\n")
    with pytest.raises(LoaderError, match="END OF METADATA") as info:
        load_tntp(no_end)
    assert str(no_end) in info.value.field
    no_count = tmp_path / "b_net.tntp"
    no_count.write_text("<NUMBER OF LINKS> 0\n<END OF METADATA>\n")
    with pytest.raises(LoaderError) as info:
        load_tntp(no_count)
    assert info.value.field == f"{no_count}:<NUMBER OF NODES>"
    with pytest.raises(LoaderError):
        load_tntp(tmp_path / "missing_net.tntp")
    with pytest.raises(LoaderError) as info:
        load_tntp(_write_tntp(tmp_path, ["1 2 1 1 1"]), length_unit="furlong")  # type: ignore[arg-type]
    assert info.value.field == "length_unit"


def test_tntp_bad_node_file(tmp_path: Path) -> None:
    net = _write_tntp(tmp_path, ["1 2 100 1 1"])
    nodes = tmp_path / "bad_node.tntp"
    nodes.write_text("node X Y ;\n1 -96.7 43.6 ;\n2 north 43.6 ;\n")
    with pytest.raises(LoaderError) as info:
        load_tntp(net, nodes)
    assert info.value.field == f"{nodes}:3:X"


# --- Irish highway ------------------------------------------------------------------------------


def test_dms_conversion() -> None:
    assert dms_to_degrees("54°57'01\"N") == pytest.approx(54 + 57 / 60 + 1 / 3600)
    assert dms_to_degrees("8°21'30\"W") == pytest.approx(-8.358333333)
    assert dms_to_degrees("33°52'10\"S") < 0
    with pytest.raises(LoaderError):
        dms_to_degrees("54.95")
    with pytest.raises(LoaderError):
        dms_to_degrees("54°61'00\"N")


def test_parse_power_formats() -> None:
    assert parse_power("200(2), 150(5)", 7) == ((200.0, 2), (150.0, 5))
    assert parse_power("150, 50", 2) == parse_power("150,50", 2) == ((150.0, 1), (50.0, 1))
    assert parse_power("150\uff0c 50", 2) == ((150.0, 1), (50.0, 1))  # full-width comma
    assert parse_power("200(8)", 8) == ((200.0, 8),)
    assert parse_power("200", 4) == ((200.0, 4),)  # a lone value covers all plugs
    assert parse_power("150(2), 50", 3) == ((150.0, 2), (50.0, 1))
    assert parse_power("0", 0) == ()
    with pytest.raises(LoaderError, match="lists 2 plugs"):
        parse_power("150, 50", 3, "x")
    with pytest.raises(LoaderError, match="cannot read power"):
        parse_power("fast", 1)


def test_irish_counts_and_coordinates(irish: IrishNetwork) -> None:
    net = irish.network
    assert (len(net.nodes), len(net.edges), len(irish.sites)) == (90, 304, 21)
    dungloe = net.nodes[net.node_index("1")]
    assert dungloe.name == "Dungloe"
    assert dungloe.lat == pytest.approx(54 + 57 / 60 + 1 / 3600)  # 54°57'01"N
    assert dungloe.lon == pytest.approx(-(8 + 21 / 60 + 30 / 3600))  # 8°21'30"W
    assert all(51 < n.lat < 56 and -11 < n.lon < -5 for n in net.nodes)  # type: ignore[operator]
    e = net.edges[net.edge_index[("1", "2")]]
    assert (e.length_km, e.speed_kmh) == (79.1, 100.0)
    assert net.edges[net.edge_index[("90", "61")]].length_km == 52.0
    assert sum(e.length_km for e in net.edges) == pytest.approx(11015.4)
    # every link is two-way with the same length
    assert all(net.edges[net.edge_index[(e.head, e.tail)]].length_km == e.length_km for e in net.edges)


def test_irish_sites(irish: IrishNetwork) -> None:
    sites = {s.location.split(",")[0]: s for s in irish.sites}
    mayfield = sites["Mayfield Services"]
    assert mayfield.ccs == ((200.0, 2), (150.0, 5))
    assert (mayfield.dc_chargers, mayfield.dc_power_kw) == (7, 200.0)
    assert mayfield.chademo == ((70.0, 2), (50.0, 1))  # shares posts: does not add chargers
    athlone = sites["Kilmartin N6 Service Station"]  # full-width commas
    assert athlone.ccs == ((150.0, 1), (50.0, 1)) and athlone.chademo == ((70.0, 1), (50.0, 1))
    assert sites["Texaco (Mace & Supermacs)"].ccs == ((150.0, 1), (50.0, 1))
    obama = sites["Obama Plaza"]
    assert (obama.nearest_node_text, obama.node) == ("50(52)", "52")  # 10.9 km to 52, 21.0 km to 50
    assert sites["Texaco (Mace & Supermacs)"].node == "22"  # 22(33): 12.0 km vs 14.5 km
    clonakilty = sites["Deasy's Public Car Park"]
    assert clonakilty.ac_socket == ((22.0, 2),)  # swapped header: (count, kW) = (2, 22)
    assert clonakilty.dc_chargers == 0 and clonakilty.ccs == ()
    assert sum(1 for s in irish.sites if s.dc_chargers == 0) == 5
    assert [s.line for s in irish.sites] == list(range(2, 23))


def test_irish_stations_and_od(irish: IrishNetwork) -> None:
    net = irish.network
    st = {n.id: n.station for n in net.nodes if n.station is not None}
    assert len(st) == 19
    assert st["54"] == Station(9, 200.0)  # Mayfield 7 + Portlaoise Plaza 2, max 200 kW
    assert st["52"] == Station(8, 200.0)
    assert st["37"] == Station(1, 50.0)  # Maxol DC; the AC-only Irish Rail site does not add
    assert st["76"] == Station(2, 22.0)  # AC-only site
    assert "50" not in st
    assert len(irish.od) == 3540
    assert irish.od[("1", "2")] == pytest.approx(572.8820086)
    assert irish.od[("2", "1")] == pytest.approx(179.8825266)
    assert ("1", "1") not in irish.od
    assert sum(irish.od.values()) == pytest.approx(1528812.0, rel=1e-9)


@needs_data
def test_irish_options() -> None:
    first = load_ireland(IRISH, ambiguous_node="first", ac_only="skip")
    assert {s.location.split(",")[0]: s.node for s in first.sites}["Obama Plaza"] == "50"
    assert first.network.station_count == 19 - 5 + 1  # 5 AC-only nodes gone, node 50 gained
    every = load_ireland(
        IRISH, station_mode="every_node", chargers_per_node=3, power_kw=120.0, speed_kmh=80.0
    )
    assert all(n.station == Station(3, 120.0) for n in every.network.nodes)
    assert all(e.speed_kmh == 80.0 for e in every.network.edges)
    with pytest.raises(LoaderError):
        load_ireland(IRISH, station_mode="some")  # type: ignore[arg-type]


def _irish_copy(tmp_path: Path) -> Path:
    """A writable copy of the Irish instance in tmp_path (for corrupting one file)."""
    out = tmp_path / "irish"
    out.mkdir()
    for name in ("Irish_Highway_Nodes.csv", "Irish_Highway_Links.csv", "Irish_Highway_Traffic_Flow.csv",
                 "Existing charging stations in Ireland for Nordic.csv"):
        (out / name).write_bytes((IRISH / name).read_bytes())
    return out


@needs_data
@pytest.mark.parametrize(
    ("name", "old", "new", "field"),
    [
        ("Irish_Highway_Nodes.csv", "54°57'01\"\"N", "54.95N", ":2:Latitude"),
        ("Irish_Highway_Links.csv", "1,7,43.0", "1,7,forty", ":3:Edge Length (km)"),
        ("Irish_Highway_Links.csv", "1,7,43.0", "1,97,43.0", ":3:Destination"),
        ("Existing charging stations in Ireland for Nordic.csv", "\"200(2), 150(5)\"", "\"200(2), 150(4)\"",
         ":9:CCS kW"),
        ("Existing charging stations in Ireland for Nordic.csv", "50(52)", "50(99)", ":18:Nearest Node"),
        ("Irish_Highway_Traffic_Flow.csv", "1,0,572.8820086", "1,0,lots", ":2:column 3"),
    ],
)
def test_irish_bad_files(tmp_path: Path, name: str, old: str, new: str, field: str) -> None:
    folder = _irish_copy(tmp_path)
    path = folder / name
    text = path.read_text(encoding="utf-8-sig")
    assert old in text
    path.write_text(text.replace(old, new, 1), encoding="utf-8-sig")
    with pytest.raises(LoaderError) as info:
        load_ireland(folder)
    assert info.value.field == f"{path}{field}"


# --- GraphML ------------------------------------------------------------------------------------


def _small_network() -> Network:
    nodes = (
        Node("a", Station(3, 150.0), "Alpha", 53.1, -7.2),
        Node("b", None, "", None, None),
        Node("c", Station(0, 22.0), "Gamma", 52.0, -6.0),
    )
    edges = (
        Edge("c", "a", 12.25, 80.0, 1800.0, 0.2, 3.0),
        Edge("a", "b", 0.1 + 0.2, 100.0),
        Edge("b", "c", 7.0),
        Edge("a", "c", 1 / 3, 90.5, 2100.0, 0.15, 4.0),
    )
    return Network(nodes, edges, "small")


def test_graphml_round_trip_small(tmp_path: Path) -> None:
    net = _small_network()
    path = tmp_path / "small.graphml"
    save_graphml(net, path)
    back = load_graphml(path)
    assert back == net
    assert back.nodes[0].station is not None and back.nodes[0].station.prices is DEFAULT_TOU
    assert load_network(path) == net


@needs_data
def test_graphml_round_trip_real(tmp_path: Path, irish: IrishNetwork) -> None:
    for net in (irish.network, load_tntp(SIOUX / "SiouxFalls_net.tntp", SIOUX / "SiouxFalls_node.tntp",
                                         length_scale=1.7, default_station=Station(2, 50.0))):
        path = tmp_path / f"{net.name}.graphml"
        save_graphml(net, path)
        assert load_graphml(path) == net


def test_graphml_undirected_length_unit_and_defaults(tmp_path: Path) -> None:
    path = tmp_path / "u.graphml"
    path.write_text(
        '<?xml version="1.0" encoding="utf-8"?>\n'
        '<graphml xmlns="http://graphml.graphdrawing.org/xmlns">\n'
        '<key id="u" for="graph" attr.name="length_unit" attr.type="string"/>\n'
        '<key id="len" for="edge" attr.name="length" attr.type="double"/>\n'
        '<key id="ch" for="node" attr.name="chargers" attr.type="int"/>\n'
        '<graph edgedefault="undirected"><data key="u">mile</data>\n'
        '<node id="x"><data key="ch">2</data></node><node id="y"/>\n'
        '<edge source="x" target="y"><data key="len">10</data></edge>\n'
        "</graph></graphml>\n"
    )
    net = load_graphml(path)
    assert [(e.tail, e.head) for e in net.edges] == [("x", "y"), ("y", "x")]
    assert all(e.length_km == pytest.approx(16.09344) and e.speed_kmh == 100.0 for e in net.edges)
    assert net.nodes[0].station == Station(2, 50.0)
    assert net.nodes[1].station is None
    assert net.name == "u"


def test_graphml_bad_files(tmp_path: Path) -> None:
    broken = tmp_path / "broken.graphml"
    broken.write_text("<graphml><graph>")
    with pytest.raises(LoaderError) as info:
        load_graphml(broken)
    assert info.value.field == str(broken)
    no_len = tmp_path / "nolen.graphml"
    no_len.write_text(
        '<graphml xmlns="http://graphml.graphdrawing.org/xmlns"><graph edgedefault="directed">'
        '<node id="1"/><node id="2"/><edge source="1" target="2"/></graph></graphml>'
    )
    with pytest.raises(LoaderError) as info:
        load_graphml(no_len)
    assert info.value.field == f"{no_len}:edge 1->2.length_km"
    bad_power = tmp_path / "power.graphml"
    net = _small_network()
    save_graphml(net, bad_power)
    bad_power.write_text(bad_power.read_text().replace(">150.0<", ">-5<"))
    with pytest.raises(LoaderError) as info:
        load_graphml(bad_power)
    assert info.value.field == f"{bad_power}:node a.station.power_kw"


# --- dispatcher ---------------------------------------------------------------------------------


@needs_data
def test_load_network_dispatch(tmp_path: Path) -> None:
    sioux = load_network(SIOUX / "SiouxFalls_net.tntp", length_unit="km")
    assert len(sioux.edges) == 76 and sioux.edges[0].length_km == 6.0
    assert len(load_network(IRISH).nodes) == 90
    assert len(load_network(IRELAND, station_mode="every_node").nodes) == 90
    with pytest.raises(LoaderError):
        load_network(tmp_path)  # a directory without the Irish files
    with pytest.raises(LoaderError):
        load_network(tmp_path / "x.csv")


def test_load_network_json_dispatch_is_lazy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """.json goes to json_format.load_network_json, imported at call time; its absence is a LoaderError."""
    path = tmp_path / "n.json"
    path.write_text("{}")
    sentinel = _small_network()
    fake = types.ModuleType("solver_core.loaders.json_format")
    fake.load_network_json = lambda p, **opts: sentinel if Path(p) == path else None  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "solver_core.loaders.json_format", fake)
    assert load_network(path) is sentinel
    monkeypatch.setitem(sys.modules, "solver_core.loaders.json_format", None)  # import now fails
    with pytest.raises(LoaderError, match="json_format"):
        load_network(path)


def test_haversine_justifies_obama_plaza_rule() -> None:
    """The distances quoted in the ireland module docstring, recomputed from the raw coordinates."""
    from solver_core.loaders.ireland import _haversine_km

    site = (52.883989, -7.944274)
    nenagh = (dms_to_degrees("52°50'43\"N"), dms_to_degrees("8°14'59\"W"))
    roscrea = (dms_to_degrees("52°55'18\"N"), dms_to_degrees("7°47'38\"W"))
    assert _haversine_km(*site, *roscrea) == pytest.approx(10.9, abs=0.05)
    assert _haversine_km(*site, *nenagh) == pytest.approx(21.0, abs=0.05)
    assert math.isclose(_haversine_km(*site, *site), 0.0)
