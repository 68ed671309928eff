"""Service settings (pydantic-settings): every field can be set by an `EVSCHED_<NAME>` variable.

Defaults are the embedded ones `evsched serve` uses: a SQLite file in the working folder, the
bundled 5-node example network, an accelerated clock.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="EVSCHED_", extra="forbid")

    database_url: str = Field("sqlite:///evsched.sqlite3",
                              description="SQLAlchemy URL: sqlite:///file or postgresql+psycopg://user@host/db")
    network_file: str | None = Field(None, description="network JSON file loaded when the store has none; "
                                     "default: the bundled example network")
    step_minutes: float = Field(5.0, gt=0, le=240, description="sampling period Ts of the loop, minutes")
    horizon: int = Field(24, ge=1, le=2000, description="prediction horizon, steps")
    energy_step_kwh: float = Field(2.0, gt=0, le=100, description="energy quantum of the model")
    start_hour: float = Field(8.0, ge=0, lt=24, description="hour of day of simulated step 0 (non-realtime clocks)")
    time_budget_s: float = Field(10.0, gt=0, le=3600, description="solver time limit per tick, seconds")
    kill_grace_s: float = Field(10.0, ge=0, le=600,
                                description="extra seconds before a solve that overran its budget is killed")
    solver: str = Field("default", description="solver name; 'default' = 'auto' when available, else 'exact'")
    clock: Literal["realtime", "accelerated", "manual"] = Field("accelerated", description="loop clock mode")
    max_catchup_steps: int = Field(12, ge=1, le=2000, description="realtime clock: most steps one tick commits "
                                   "to catch up with the wall clock after a slow tick or a restart")
    accel_factor: float = Field(60.0, gt=0, le=100_000, description="accelerated clock: simulated s per real s")
    api_key: str | None = Field(None, description="when set, admin endpoints need header X-API-Key")
    loop_enabled: bool = Field(True, description="run the background loop (when elected)")
    lock_file: str | None = Field(None, description="SQLite election lock file; default <database file>.loop.lock")
    election_retry_s: float = Field(2.0, gt=0, le=600, description="how often a follower retries the election")
    max_body_bytes: int = Field(2_000_000, ge=1024, description="larger request bodies get 413")
    max_solve_cars: int = Field(50, ge=1, description="POST /v1/solve: more cars get 413")
    max_solve_horizon: int = Field(288, ge=1, description="POST /v1/solve: longer horizons get 413")
    max_solve_nodes: int = Field(500, ge=1, description="POST /v1/solve: larger networks get 413")
    max_cars: int = Field(5000, ge=1, description="active cars the store accepts; more get 409")
    ready_max_age_periods: float = Field(3.0, gt=0,
                                         description="/readyz: last good solve at most this many periods ago")
    sse_heartbeat_s: float = Field(15.0, gt=0, description="server-sent events keep-alive comment interval")
