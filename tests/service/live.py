"""A real uvicorn process on 127.0.0.1 serving the app factory with EVSCHED_* settings."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from tests.service.conftest import free_port

ROOT = Path(__file__).resolve().parents[2]


class LiveServer:
    def __init__(self, database_url: str, workdir: Path, port: int | None = None, **settings: Any) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.workdir = workdir
        env = {k: v for k, v in os.environ.items() if not k.startswith("EVSCHED_")}
        env.update({"EVSCHED_DATABASE_URL": database_url, "EVSCHED_CLOCK": "manual", "EVSCHED_HORIZON": "12",
                    "EVSCHED_TIME_BUDGET_S": "8", "EVSCHED_ELECTION_RETRY_S": "0.3", "PYTHONPATH": str(ROOT)})
        env.update({f"EVSCHED_{k.upper()}": str(v) for k, v in settings.items()})
        self.env = env
        self.proc: subprocess.Popen[bytes] | None = None
        self.log = workdir / f"uvicorn-{self.port}.log"

    def start(self, timeout: float = 60.0) -> LiveServer:
        logf = open(self.log, "ab")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "service.app:create_app", "--factory", "--host", "127.0.0.1",
             "--port", str(self.port), "--log-level", "warning"],
            cwd=self.workdir, env=self.env, stdout=logf, stderr=subprocess.STDOUT, start_new_session=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log.read_text()[-3000:]}")
            with contextlib.suppress(httpx.HTTPError):
                r = httpx.get(self.url + "/readyz", timeout=2)
                if r.status_code == 200 and r.json()["leader"]:
                    return self
            time.sleep(0.2)
        raise RuntimeError(f"server not ready in {timeout} s:\n{self.log.read_text()[-3000:]}")

    def client(self, timeout: float = 60.0) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=timeout)

    def kill(self) -> None:
        """SIGKILL the server process group (the server and its solver worker), no clean-up."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.kill()
        # the worker runs in its own process group (it calls setpgrp); it dies with its parent (PDEATHSIG)

    def __enter__(self) -> LiveServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
