"""End to end against a real uvicorn process: 20 cars on the bundled network, manual ticks until
every car arrives. Every published plan passes the checker, no station is over capacity, each
car's reported arrival is the one its plan promised."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from solver_core.check import check_schedule
from solver_core.loaders.json_format import ProblemDoc, schedule_from_json
from tests.service.live import LiveServer

pytestmark = pytest.mark.slow


def test_twenty_cars_until_all_arrive(tmp_path: Path) -> None:
    rng = random.Random(7)
    nodes = ["1", "2", "3", "4", "5"]
    with LiveServer(f"sqlite:///{tmp_path}/e2e.sqlite3", tmp_path) as srv, srv.client() as c:
        ids = []
        for i in range(20):
            o, d = rng.sample(nodes, 2)
            r = c.post("/v1/cars", json={"id": f"c{i:02d}", "origin": o, "destination": d,
                                         "energy_kwh": round(rng.uniform(20, 60), 1),
                                         "earliest_departure_min": rng.choice([0, 5, 10, 15, 20, 30])})
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
        versions: list[int] = []
        for _ in range(80):
            if c.get("/v1/cars", params={"status": "active"}).json()["total"] == 0:
                break
            t = c.post("/v1/rhc/tick")
            assert t.status_code == 200, t.text
            tick = t.json()
            assert tick["status"] == "ok", tick  # no stale fallback on this easy instance
            versions.append(tick["plan_version"])
            v = c.get(f"/v1/schedule/versions/{tick['plan_version']}").json()
            problem = ProblemDoc.model_validate(v["problem"]).to_problem()
            sched = schedule_from_json(__import__("json").dumps(v["schedule"]))
            bad = check_schedule(problem, sched)
            assert not bad, f"plan {tick['plan_version']}: {bad[:3]}"
            chargers = {n.id: n.station.chargers for n in problem.network.nodes if n.station}
            for occ in sched.stations:
                assert max(occ.charging, default=0) <= chargers[occ.station]
        else:
            pytest.fail("cars still active after 80 ticks")
        assert len(versions) >= 5 and versions == sorted(versions)
        runs = c.get("/v1/rhc/runs", params={"limit": 1000}).json()["items"]
        assert all(r["status"] == "ok" for r in runs)
        for car_id in ids:
            car = c.get(f"/v1/cars/{car_id}").json()
            assert car["status"] == "arrived", car
            arr = car["arrival"]
            assert arr["node"] == car["destination"]
            # the plan whose first step completed the trip promised exactly this arrival
            v = c.get(f"/v1/schedule/versions/{arr['plan_version']}").json()
            plan = next(p for p in v["schedule"]["cars"] if p["car_id"] == car_id)
            assert plan["arrived"] and v["base_step"] + plan["arrival_step"] == arr["step"]
            assert abs(plan["arrival_energy_kwh"] - arr["energy_kwh"]) < 1e-9
            # and the first plan that saw the car arrive within its horizon agreed on where
            assert plan["route"][-1]["node"] == car["destination"]
