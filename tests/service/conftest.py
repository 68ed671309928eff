"""Fixtures for the service tests: apps on SQLite tmp files and on a throwaway PostgreSQL database."""

from __future__ import annotations

import os
import socket
import time
import uuid
from collections.abc import Iterator
from typing import Any

import pytest

PG_HOST, PG_PORT = "127.0.0.1", 5432
PG_ADMIN_URL = os.environ.get("EVSCHED_TEST_PG_ADMIN", f"postgresql://postgres@{PG_HOST}:{PG_PORT}/test")


def _pg_reason() -> str | None:
    """None when PostgreSQL answers, else why the PostgreSQL tests skip."""
    try:
        with socket.create_connection((PG_HOST, PG_PORT), timeout=2):
            pass
    except OSError as exc:
        return f"PostgreSQL is NOT reachable at {PG_HOST}:{PG_PORT} ({exc}); the PostgreSQL tests are SKIPPED"
    try:
        import psycopg

        with psycopg.connect(PG_ADMIN_URL, connect_timeout=3) as conn:
            conn.execute("SELECT 1")
    except Exception as exc:
        return f"PostgreSQL at {PG_HOST}:{PG_PORT} refused {PG_ADMIN_URL} ({exc}); the PostgreSQL tests are SKIPPED"
    return None


@pytest.fixture(scope="session")
def pg_database() -> Iterator[str]:
    """A throwaway database for this test run (dropped at the end); yields its SQLAlchemy URL."""
    reason = _pg_reason()
    if reason:
        print("\n" + "!" * 100 + f"\n{reason}\n" + "!" * 100)
        pytest.skip(reason)
    import psycopg

    name = f"evsched_test_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    with psycopg.connect(PG_ADMIN_URL, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://postgres@{PG_HOST}:{PG_PORT}/{name}"
    finally:
        with psycopg.connect(PG_ADMIN_URL, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def reset_pg(url: str) -> None:
    """Drop every evsched table (a fresh store for the next app)."""
    from sqlalchemy import create_engine
    from sqlalchemy.pool import NullPool

    from service.db import Base

    eng = create_engine(url, poolclass=NullPool)
    Base.metadata.drop_all(eng)
    eng.dispose()


def wait_leader(app: Any, timeout: float = 90.0) -> None:
    """Until the app's loop is leader: elected, and its worker spawned and its solvers imported (a
    busy 2-core machine has taken over 30 s for the two workers of an app)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if app.state.loop.leader:
            return
        time.sleep(0.05)
    raise AssertionError("the app was not elected loop leader in time")


def settings_for(url: str, **kw: Any) -> Any:
    from service.settings import Settings

    base: dict[str, Any] = dict(database_url=url, clock="manual", horizon=12, time_budget_s=5.0, kill_grace_s=5.0,
                                election_retry_s=0.2)
    base.update(kw)
    return Settings(**base)


@pytest.fixture(params=["sqlite", "postgres"])
def db_url(request: pytest.FixtureRequest, tmp_path: Any) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path}/store.sqlite3"
        return
    url = request.getfixturevalue("pg_database")
    reset_pg(url)
    yield url
    reset_pg(url)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
