"""README's main command: `evsched serve` on embedded defaults (SQLite file in the working folder,
the bundled network, accelerated clock) answers on loopback and plans a submitted car."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


def test_evsched_serve_on_embedded_defaults(tmp_path: Path) -> None:
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    log = (tmp_path / "serve.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "evsched.cli", "serve", "--port", str(port)], cwd=tmp_path,
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                assert _get(f"{base}/healthz")["status"] == "ok"
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    pytest.fail(f"server did not start: {(tmp_path / 'serve.log').read_text()[-2000:]}")
                time.sleep(0.3)
        body = json.dumps({"origin": "1", "destination": "4", "energy_kwh": 20}).encode()
        req = urllib.request.Request(f"{base}/v1/cars", data=body, headers={"content-type": "application/json"})
        with urllib.request.urlopen(req, timeout=5) as r:
            assert r.status == 201
            car_id = json.loads(r.read())["id"]
        deadline = time.monotonic() + 40  # accelerated clock: a 5-minute period lasts 5 s
        plan: dict = {}
        while time.monotonic() < deadline:
            plan = _get(f"{base}/v1/cars/{car_id}/plan")
            if plan.get("plan_version") is not None:
                break
            time.sleep(0.5)
        assert plan.get("plan_version") is not None, plan
        assert plan["route"] and plan["route"][0]["node"] in {"1", "2", "3"}
        assert (tmp_path / "evsched.sqlite3").exists()
    finally:
        proc.terminate()
        proc.wait(timeout=15)
        log.close()
