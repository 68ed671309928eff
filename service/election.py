"""One loop per deployment: every process (uvicorn worker, replica) runs the lifespan, but only
the holder of the loop lock runs the RHC loop; the others serve HTTP from the shared store and
retry the election every `election_retry_s`, so a new leader takes over when the old one dies.

- PostgreSQL: a session-level advisory lock, `pg_try_advisory_lock(LOCK_KEY)`, taken on one
  dedicated connection kept open for the life of the leader. The server releases it when that
  session ends, including when the process is killed (the socket closes).
- SQLite: an exclusive, non-blocking `flock` on `<database file>.loop.lock`; the kernel releases
  it when the holding process exits or is killed.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
from typing import Any

from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

log = logging.getLogger("service.election")
LOCK_KEY = 0x65_76_73_63_68_65_64  # "evsched"


class LoopLock:
    def __init__(self, database_url: str, lock_file: str | None = None) -> None:
        self.url = make_url(database_url)
        self.backend = self.url.get_backend_name()
        self._conn: Any = None
        self._engine: Any = None
        self._fd: int | None = None
        self.lock_file = lock_file
        if self.backend == "sqlite" and lock_file is None:
            db = self.url.database or ""
            if not db or db == ":memory:":
                raise ValueError("the SQLite store must be a file (the loop election locks next to it)")
            self.lock_file = os.path.abspath(db) + ".loop.lock"

    @property
    def held(self) -> bool:
        return self._conn is not None or self._fd is not None

    def try_acquire(self) -> bool:
        if self.held:
            return self.check()
        if self.backend == "postgresql":
            return self._pg_acquire()
        if self.backend == "sqlite":
            return self._file_acquire()
        raise ValueError(f"no loop election for database backend {self.backend!r}")

    def _pg_acquire(self) -> bool:
        if self._engine is None:
            self._engine = create_engine(self.url, poolclass=NullPool)
        conn = self._engine.connect()
        try:
            got = bool(conn.execute(text("SELECT pg_try_advisory_lock(:k)"), {"k": LOCK_KEY}).scalar())
            conn.commit()
        except Exception:
            conn.close()
            raise
        if not got:
            conn.close()
            return False
        self._conn = conn
        return True

    def _file_acquire(self) -> bool:
        assert self.lock_file is not None
        fd = os.open(self.lock_file, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return True

    def check(self) -> bool:
        """Still the leader? (the PostgreSQL session may have been lost)"""
        if self._fd is not None:
            return True
        if self._conn is None:
            return False
        try:
            self._conn.execute(text("SELECT 1")).scalar()
            self._conn.commit()
            return True
        except Exception:
            log.warning("lost the PostgreSQL session holding the loop lock")
            with contextlib.suppress(Exception):
                self._conn.close()
            self._conn = None
            return False

    def release(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": LOCK_KEY})
                self._conn.commit()
            with contextlib.suppress(Exception):
                self._conn.close()
            self._conn = None
        if self._fd is not None:
            with contextlib.suppress(Exception):
                fcntl.flock(self._fd, fcntl.LOCK_UN)
                os.close(self._fd)
            self._fd = None
        if self._engine is not None:
            self._engine.dispose()
            self._engine = None
