"""Kill the server hard (SIGKILL) between ticks, start it again on the same store: all cars, their
states and the last plan version are back and the loop resumes where it stopped."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.service.live import LiveServer

pytestmark = pytest.mark.slow


def _snapshot(c) -> dict:
    cars = c.get("/v1/cars", params={"limit": 1000}).json()["items"]
    return {
        "cars": {x["id"]: (x["status"], x["state"]) for x in cars},
        "plans": {x["id"]: c.get(f"/v1/cars/{x['id']}/plan").json() for x in cars},
        "version": c.get("/v1/schedule").json()["version"],
        "runs": c.get("/v1/rhc/runs").json()["items"],
    }


def test_sigkill_and_resume(db_url: str, tmp_path: Path) -> None:
    srv = LiveServer(db_url, tmp_path).start()
    try:
        with srv.client() as c:
            for i, (o, d, e) in enumerate([("1", "4", 22.0), ("5", "1", 18.0), ("2", "5", 40.0), ("3", "1", 30.0)]):
                assert c.post("/v1/cars", json={"id": f"r{i}", "origin": o, "destination": d,
                                                "energy_kwh": e}).status_code == 201
            for _ in range(3):
                assert c.post("/v1/rhc/tick").json()["status"] == "ok"
            before = _snapshot(c)
    finally:
        srv.kill()  # SIGKILL between ticks
    assert before["version"] == 3 and len(before["cars"]) == 4
    srv2 = LiveServer(db_url, tmp_path, port=srv.port).start()
    try:
        with srv2.client() as c:
            after = _snapshot(c)
            assert after == before
            t = c.post("/v1/rhc/tick").json()
            assert t["status"] == "ok" and t["plan_version"] == 4 and t["step"] == 3
            runs = c.get("/v1/rhc/runs").json()["items"]
            assert [r["step"] for r in runs] == [3, 2, 1, 0]
            # the cars moved on from the states they had before the kill
            moved = c.get("/v1/cars/r0").json()["state"]
            assert moved["step"] == 4
    finally:
        srv2.stop()
