"""Store and loop edge cases: network replacement against car states, telemetry or a new network
arriving while a tick solves (SQLite; the manual clock)."""

from __future__ import annotations

import copy
from datetime import datetime
from typing import Any

from fastapi.testclient import TestClient

from service.app import create_app
from service.db import NetworkRow
from service.store import Store
from solver_core.loaders.json_format import NetworkDoc
from solver_core.problem import CarState, Position
from solver_core.rhc import Arrival
from tests.service.conftest import settings_for, wait_leader

CAR = {"origin": "1", "destination": "4", "energy_kwh": 22.0}


def _drop_station(net: dict[str, Any], node: str) -> dict[str, Any]:
    out = copy.deepcopy(net)
    for n in out["nodes"]:
        if n["id"] == node:
            n.pop("station", None)
    return out


def _shorten(net: dict[str, Any], tail: str, head: str, km: float) -> dict[str, Any]:
    out = copy.deepcopy(net)
    for e in out["edges"]:
        if (e["tail"], e["head"]) == (tail, head):
            e["length_km"] = km
    return out


def test_put_network_rejects_states_invalid_on_it(tmp_path: Any) -> None:
    app = create_app(settings_for(f"sqlite:///{tmp_path}/v.sqlite3"))
    with TestClient(app) as c:
        wait_leader(app)
        net = c.get("/v1/network").json()
        assert c.post("/v1/cars", json={**CAR, "id": "plug"}).status_code == 201
        assert c.post("/v1/cars/plug/telemetry", json={"position": "charging", "node": "2",
                                                       "energy_kwh": 20.0}).status_code == 202
        r = c.put("/v1/network", json=_drop_station(net, "2"))
        assert r.status_code == 409 and r.headers["content-type"].startswith("application/problem+json")
        body = r.json()
        assert body["code"] == "network_in_use" and body["field"] == "cars[plug].state.node"
        assert "plug" in body["detail"]
        c.delete("/v1/cars/plug")
        assert c.post("/v1/cars", json={**CAR, "id": "road"}).status_code == 201
        assert c.post("/v1/cars/road/telemetry", json={"position": "on_edge", "edge": ["1", "2"], "progress_km": 30,
                                                       "energy_kwh": 20.0}).status_code == 202
        body = c.put("/v1/network", json=_shorten(net, "1", "2", 25.0)).json()
        assert body["status"] == 409 and body["field"] == "cars[road].state.progress_km", body
        assert c.put("/v1/network", json=_shorten(net, "1", "2", 80.0)).status_code == 200


def test_tick_survives_a_car_invalid_on_the_network(tmp_path: Any) -> None:
    """A state the network cannot hold (written behind put_network's back) does not wedge the loop."""
    app = create_app(settings_for(f"sqlite:///{tmp_path}/w.sqlite3"))
    with TestClient(app) as c:
        wait_leader(app)
        net = c.get("/v1/network").json()
        assert c.post("/v1/cars", json={**CAR, "id": "good"}).status_code == 201
        assert c.post("/v1/cars", json={**CAR, "id": "bad"}).status_code == 201
        c.post("/v1/cars/bad/telemetry", json={"position": "charging", "node": "2", "energy_kwh": 20.0})
        store: Store = app.state.store
        with store.session.begin() as s:
            s.add(NetworkRow(doc=NetworkDoc.model_validate(_drop_station(net, "2")).model_dump(mode="json")))
        for _ in range(2):
            t = c.post("/v1/rhc/tick")
            assert t.status_code == 200 and t.json()["status"] == "ok", t.text
            assert t.json()["n_cars"] == 1
        plan = c.get("/v1/cars/bad/plan").json()
        assert plan["status"] == "unserved" and "state.node" in plan["reason"]
        assert c.get("/v1/cars/good/plan").json()["status"] == "planned"
        assert "evsched_invalid_cars_total 2.0" in c.get("/metrics").text


def _store(tmp_path: Any) -> Store:
    store = Store(settings_for(f"sqlite:///{tmp_path}/p.sqlite3"))
    store.init()
    return store


def _publish(store: Store, snap: Any, arrivals: list[Arrival], states: dict[str, CarState]) -> Any:
    return store.publish(snap, None, stale=False, reason="", new_states=states, waited={}, arrivals=arrivals,
                         started_at=datetime.now().astimezone(), solve_s=0.0, status="ok")


def test_publish_skips_arrivals_overtaken_by_telemetry(tmp_path: Any) -> None:
    from solver_core.problem import Car
    from solver_core.vehicle import Vehicle

    store = _store(tmp_path)
    try:
        for cid in ("a", "b"):
            car = Car(cid, "4", CarState(Position.AT_NODE, 22.0, node="1"), Vehicle(), "1")
            store.create_car(car, idem=None, build_body=lambda *a: {})
        snap = store.snapshot(12, 2.0)
        store.add_telemetry("a", CarState(Position.AT_NODE, 30.0, node="3"), {})  # during the solve
        pub = _publish(store, snap, [Arrival("a", 1, 10.0, "4"), Arrival("b", 1, 10.0, "4")], {})
        assert [a.car_id for a in pub.arrivals] == ["b"]
        assert store.car("a")["status"] == "active" and store.car("a")["state"]["source"] == "telemetry"
        assert store.car("b")["status"] == "arrived"
    finally:
        store.dispose()


def test_publish_after_network_change_commits_nothing(tmp_path: Any) -> None:
    from solver_core.problem import Car
    from solver_core.vehicle import Vehicle

    store = _store(tmp_path)
    try:
        car = Car("a", "4", CarState(Position.AT_NODE, 22.0, node="1"), Vehicle(), "1")
        store.create_car(car, idem=None, build_body=lambda *a: {})
        snap = store.snapshot(12, 2.0)
        _, _, doc = store.network()
        store.put_network(NetworkDoc.model_validate(doc))  # replaced while the tick solves
        pub = _publish(store, snap, [Arrival("a", 1, 10.0, "4")], {"a": CarState(Position.AT_NODE, 20.0, node="2")})
        assert pub.superseded and pub.version is None and not pub.arrivals
        view = store.car("a")
        assert view["status"] == "active" and view["state"]["node"] == "1" and view["state"]["source"] == "submitted"
        assert store.clock_state()[0] == 0 and store.ticks(1)[0].status == "superseded"
    finally:
        store.dispose()
