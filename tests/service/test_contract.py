"""Contract tests against the ASGI app (lifespan running, manual clock), on SQLite and PostgreSQL."""

from __future__ import annotations

import json
import time
from typing import Any

from fastapi.testclient import TestClient

from service.app import create_app
from tests.service.conftest import settings_for, wait_leader

EXAMPLE_CAR = {"origin": "1", "destination": "4", "energy_kwh": 22.0}


def _problem(r: Any, status: int, code: str | None = None, field: str | None = None) -> dict[str, Any]:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["status"] == status and body["code"] and body["title"]
    if code:
        assert body["code"] == code, body
    if field:
        assert body["field"] == field, body
    return body


def test_cars_plans_ticks(db_url: str) -> None:
    app = create_app(settings_for(db_url))
    with TestClient(app) as c:
        wait_leader(app)
        assert c.get("/healthz").json() == {"status": "ok"}
        ready = c.get("/readyz").json()
        assert ready["ready"] and ready["leader"] and ready["clock"] == "manual"
        net = c.get("/v1/network")
        assert net.status_code == 200 and len(net.json()["nodes"]) == 5
        _problem(c.get("/v1/schedule"), 404, "no_plan_yet")

        # validation errors name the field
        _problem(c.post("/v1/cars", json={**EXAMPLE_CAR, "origin": "nowhere"}), 422, "invalid_model", "origin")
        _problem(c.post("/v1/cars", json={**EXAMPLE_CAR, "destination": "99"}), 422, "invalid_model", "destination")
        body = _problem(c.post("/v1/cars", json={"origin": "1", "destination": "4"}), 422, "validation_error")
        assert "energy_kwh" in body["detail"]
        _problem(c.post("/v1/cars", json={**EXAMPLE_CAR, "energy_kwh": -1}), 422, field="energy_kwh")
        _problem(c.post("/v1/cars", json={**EXAMPLE_CAR, "energy_kwh": 500}), 422, field="state.energy_kwh")
        _problem(c.post("/v1/cars", json={**EXAMPLE_CAR, "colour": "red"}), 422, field="colour")
        _problem(c.post("/v1/cars", content=b"{not json", headers={"content-type": "application/json"}), 422,
                 "invalid_json")
        _problem(c.post("/v1/cars", json={**EXAMPLE_CAR, "vehicle": {"cv_end_power_kw": 500, "max_power_kw": 100}}),
                 422, field="vehicle.cv_end_power_kw")

        # create, idempotency, conflicts
        r = c.post("/v1/cars", json={**EXAMPLE_CAR, "id": "car-a"})
        assert r.status_code == 201 and r.json()["id"] == "car-a" and r.headers["location"] == "/v1/cars/car-a"
        _problem(c.post("/v1/cars", json={**EXAMPLE_CAR, "id": "car-a"}), 409, "car_exists", "id")
        k = {"Idempotency-Key": "k-1"}
        r1 = c.post("/v1/cars", json={"origin": "5", "destination": "1", "energy_kwh": 18.0}, headers=k)
        r2 = c.post("/v1/cars", json={"origin": "5", "destination": "1", "energy_kwh": 18.0}, headers=k)
        assert r1.status_code == r2.status_code == 201
        assert r1.json() == r2.json() and r2.headers.get("idempotent-replayed") == "true"
        _problem(c.post("/v1/cars", json={"origin": "5", "destination": "2", "energy_kwh": 18.0}, headers=k), 409,
                 "idempotency_key_reused")
        cars = c.get("/v1/cars").json()
        assert cars["total"] == 2 and {x["id"] for x in cars["items"]} == {"car-a", r1.json()["id"]}
        _problem(c.get("/v1/cars/ghost"), 404, "car_not_found")
        _problem(c.get("/v1/cars/ghost/plan"), 404, "car_not_found")
        _problem(c.delete("/v1/cars/ghost"), 404, "car_not_found")
        assert c.get("/v1/cars/car-a/plan").json()["status"] == "awaiting_first_solve"

        # a tick publishes version 1 and moves the cars
        t = c.post("/v1/rhc/tick")
        assert t.status_code == 200, t.text
        tick = t.json()
        assert tick["status"] == "ok" and tick["plan_version"] == 1 and tick["step"] == 0, tick
        plan = c.get("/v1/cars/car-a/plan").json()
        assert plan["status"] == "planned" and plan["plan_version"] == 1 and not plan["stale"]
        assert plan["route"][0]["node"] in ("1", "2", "3") and plan["base_step"] == 0
        car = c.get("/v1/cars/car-a").json()
        assert car["state"]["step"] == 1 and car["state"]["source"] == "plan"

        # ETag / 304
        s = c.get("/v1/schedule")
        assert s.status_code == 200 and s.headers["etag"] == '"plan-1"'
        sj = s.json()
        assert sj["version"] == 1 and sj["status"] == "ok" and sj["cars_planned"] == 2
        assert set(sj["costs_by_stakeholder"]) == {"drivers", "operators", "utility"}
        assert abs(sum(sj["costs_by_term"].values()) - sj["total_cost"]) < 1e-6
        nm = c.get("/v1/schedule", headers={"If-None-Match": '"plan-1"'})
        assert nm.status_code == 304 and nm.headers["etag"] == '"plan-1"' and nm.content == b""
        assert c.get("/v1/schedule", headers={"If-None-Match": '"plan-0"'}).status_code == 200
        v = c.get("/v1/schedule/versions/1").json()
        assert v["version"] == 1 and len(v["problem"]["cars"]) == 2
        _problem(c.get("/v1/schedule/versions/999"), 404, "plan_not_found")

        # telemetry: re-planned from it next tick
        _problem(c.post("/v1/cars/car-a/telemetry", json={"position": "at_node", "node": "9", "energy_kwh": 10}),
                 422, field="state.node")
        _problem(c.post("/v1/cars/car-a/telemetry", json={"position": "on_edge", "edge": ["1", "5"],
                                                           "energy_kwh": 10}), 422, field="state.edge")
        r = c.post("/v1/cars/car-a/telemetry", json={"position": "on_edge", "edge": ["1", "2"], "progress_km": 30,
                                                      "energy_kwh": 20.0})
        assert r.status_code == 202 and r.json()["step"] == 1
        assert c.post("/v1/rhc/tick").json()["plan_version"] == 2
        plan = c.get("/v1/cars/car-a/plan").json()
        assert plan["plan_version"] == 2 and plan["route"][0]["node"] == "2"
        st = c.get("/v1/cars/car-a").json()["state"]
        assert st["position"] == "on_edge" and st["progress_km"] > 30

        # stations: occupancy, OCPP, PATCH
        stations = c.get("/v1/stations").json()
        assert {x["id"] for x in stations} == {"1", "2", "3", "4", "5"}
        occ = c.get("/v1/stations/2/schedule").json()
        assert occ["plan_version"] == 2 and len(occ["steps"]) == 12
        assert all(x["charging"] <= occ["chargers_in_service"] for x in occ["steps"])
        ocpp = c.get("/v1/stations/2/schedule", params={"format": "ocpp"}).json()
        for req in ocpp["requests"]:
            prof = req["chargingProfile"]
            assert prof["chargingProfilePurpose"] == "TxProfile" and prof["chargingProfileKind"] == "Absolute"
            sch = prof["chargingSchedule"][0]
            assert sch["chargingRateUnit"] == "W" and sch["duration"] == 12 * 300
            periods = sch["chargingSchedulePeriod"]
            assert periods[0]["startPeriod"] == 0 and 1 <= len(periods) <= 1024
            assert all(round(p["limit"], 1) == p["limit"] for p in periods)
            assert any(p["limit"] > 0 for p in periods) and 1 <= req["evseId"] <= 1
        _problem(c.get("/v1/stations/nope/schedule"), 404, "station_not_found")
        _problem(c.get("/v1/stations/2/schedule", params={"format": "xml"}), 422, field="format")
        _problem(c.patch("/v1/stations/2", json={"chargers_in_service": 5}), 422, "too_many_chargers")
        _problem(c.patch("/v1/stations/2", json={"chargers_in_service": -1}), 422, field="chargers_in_service")
        _problem(c.patch("/v1/stations/nope", json={"chargers_in_service": 0}), 404)
        r = c.patch("/v1/stations/2", json={"chargers_in_service": 0})
        assert r.status_code == 200 and r.json()["chargers_in_service"] == 0 and r.json()["chargers"] == 1
        assert c.post("/v1/rhc/tick").json()["status"] == "ok"
        occ = c.get("/v1/stations/2/schedule").json()
        assert all(x["charging"] == 0 for x in occ["steps"])

        # delete
        assert c.delete(f"/v1/cars/{r1.json()['id']}").status_code == 204
        _problem(c.get(f"/v1/cars/{r1.json()['id']}"), 404)
        assert c.get("/v1/cars").json()["total"] == 1

        runs = c.get("/v1/rhc/runs").json()["items"]
        assert [x["step"] for x in runs] == [2, 1, 0] and all(x["status"] == "ok" for x in runs)
        m = c.get("/metrics").text
        assert 'evsched_ticks_total{status="ok"} 3.0' in m and "evsched_solve_duration_seconds_bucket" in m
        assert 'evsched_cars{state="active"} 1.0' in m

        # errors for unknown routes and methods are problem+json too
        _problem(c.get("/v1/nothing"), 404, "not_found")
        _problem(c.put("/v1/cars"), 405, "method_not_allowed")
        _problem(c.get("/v1/cars", params={"limit": 0}), 422, field="limit")


def test_sizes_and_one_shot_solve(tmp_path: Any) -> None:
    app = create_app(settings_for(f"sqlite:///{tmp_path}/s.sqlite3", max_body_bytes=20_000, max_solve_cars=3))
    with TestClient(app) as c:
        big = {**EXAMPLE_CAR, "pad": "x" * 30_000}
        _problem(c.post("/v1/cars", json=big), 413, "body_too_large")
        doc = json.loads((__import__("pathlib").Path(__file__).parents[2] / "solver_core/data/example.json")
                         .read_text())
        doc["horizon"] = 12
        r = c.post("/v1/solve", json=doc)
        assert r.status_code == 200, r.text
        sched = r.json()
        assert sched["status"]["termination"] == "optimal" and len(sched["cars"]) == 2
        too_many = {**doc, "cars": [{**doc["cars"][0], "id": f"c{i}"} for i in range(4)]}
        _problem(c.post("/v1/solve", json=too_many), 413, "problem_too_large", "cars")
        bad = {**doc, "cars": [{**doc["cars"][0], "destination": "zz"}]}
        _problem(c.post("/v1/solve", json=bad), 422, "invalid_model", "cars[0].destination")
        _problem(c.post("/v1/solve", json={**doc, "horizon": 0}), 422, field="horizon")


def test_admin_key(tmp_path: Any) -> None:
    app = create_app(settings_for(f"sqlite:///{tmp_path}/k.sqlite3", api_key="s3cret"))
    with TestClient(app) as c:
        wait_leader(app)
        _problem(c.post("/v1/rhc/tick"), 401, "unauthorized", "X-API-Key")
        _problem(c.patch("/v1/stations/1", json={"chargers_in_service": 1}), 401)
        assert c.post("/v1/rhc/tick", headers={"X-API-Key": "s3cret"}).json()["status"] == "idle"
        assert c.get("/v1/cars").status_code == 200  # reads stay open


def test_network_upload(tmp_path: Any) -> None:
    app = create_app(settings_for(f"sqlite:///{tmp_path}/n.sqlite3"))
    with TestClient(app) as c:
        wait_leader(app)
        net = c.get("/v1/network").json()
        body = _problem(c.put("/v1/network", json={**net, "edges": [{"tail": "1", "head": "7", "length_km": 3}]}),
                        422, "invalid_model")
        assert body["field"] == "edges[0].head"
        _problem(c.put("/v1/network", json={"nodes": []}), 422, field="nodes")
        assert c.post("/v1/cars", json={**EXAMPLE_CAR, "id": "x"}).status_code == 201
        small = {"name": "two", "nodes": [{"id": "1"}, {"id": "2"}], "edges": []}
        _problem(c.put("/v1/network", json=small), 409, "network_in_use")
        c.delete("/v1/cars/x")
        r = c.put("/v1/network", json=small)
        assert r.status_code == 200 and r.json()["version"] == 2
        assert c.get("/v1/network").json()["name"] == "two"


def _versions_streamed(leader: TestClient, reader: TestClient) -> list[int]:
    """Submit a car and tick once on `leader`, tick again while `reader` streams two SSE events;
    return the plan versions the events carry."""
    import threading

    leader.post("/v1/cars", json={**EXAMPLE_CAR, "id": "sse-car"})
    assert leader.post("/v1/rhc/tick").status_code == 200

    def later() -> None:
        time.sleep(0.5)
        leader.post("/v1/rhc/tick")

    ticker = threading.Thread(target=later, daemon=True)
    ticker.start()
    with reader.stream("GET", "/v1/schedule/events", params={"max_events": 2}) as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        text = "".join(r.iter_text())
    # the tick's response read before the caller closes the client (its portal closed under the thread
    # once: an unhandled ClosedResourceError in the thread, a warning in CI)
    ticker.join(timeout=60)
    assert not ticker.is_alive()
    return [json.loads(line[6:])["plan_version"] for line in text.splitlines() if line.startswith("data: ")]


def test_sse_reports_new_versions(tmp_path: Any) -> None:
    app = create_app(settings_for(f"sqlite:///{tmp_path}/e.sqlite3"))
    with TestClient(app) as c:
        wait_leader(app)
        assert _versions_streamed(c, c) == [1, 2]


def test_sse_on_a_follower_reports_the_leaders_versions(tmp_path: Any) -> None:
    """A worker that does not run the loop still streams every new plan version (it polls the store)."""
    url = f"sqlite:///{tmp_path}/f.sqlite3"
    a, b = create_app(settings_for(url)), create_app(settings_for(url, sse_heartbeat_s=1.0))
    with TestClient(a) as ca, TestClient(b) as cb:
        wait_leader(a)
        assert not b.state.loop.leader
        assert _versions_streamed(ca, cb) == [1, 2]


def test_one_loop_per_store(db_url: str) -> None:
    """Two processes' worth of apps on one store: exactly one runs the loop; the other takes over."""
    a = create_app(settings_for(db_url))
    b = create_app(settings_for(db_url))
    with TestClient(a) as ca:
        wait_leader(a)
        with TestClient(b) as cb:
            time.sleep(0.6)
            assert not b.state.loop.leader
            _problem(cb.post("/v1/rhc/tick"), 409, "not_leader")
            assert cb.get("/readyz").json()["leader"] is False
            ca.post("/v1/cars", json={**EXAMPLE_CAR, "id": "shared"})
            assert cb.get("/v1/cars/shared").status_code == 200  # one store
            ca.__exit__(None, None, None)  # the leader goes away
            wait_leader(b)
            assert cb.post("/v1/rhc/tick").json()["plan_version"] == 1


def test_one_shot_solve_busy(tmp_path: Any) -> None:
    """A second one-shot solve while one runs gets 503 'busy' (it does not queue without limit)."""
    import threading

    app = create_app(settings_for(f"sqlite:///{tmp_path}/b.sqlite3", loop_enabled=False))
    doc = json.loads((__import__("pathlib").Path(__file__).parents[2] / "solver_core/data/example.json")
                     .read_text())
    doc["horizon"] = 12
    with TestClient(app) as c:
        real = app.state.oneshot.solve

        def slow(*a: Any, **kw: Any) -> Any:
            time.sleep(2.5)
            return real(*a, **kw)

        app.state.oneshot.solve = slow
        first: dict[str, Any] = {}
        t = threading.Thread(target=lambda: first.update(r=c.post("/v1/solve", json=doc)))
        t.start()
        time.sleep(0.5)
        _problem(c.post("/v1/solve", json=doc), 503, "busy")
        t.join()
        assert first["r"].status_code == 200 and first["r"].json()["status"]["termination"] == "optimal"
