"""`evsched serve`: the service on embedded defaults."""

from __future__ import annotations

from typing import Any

from service.settings import Settings


def run(host: str = "127.0.0.1", port: int = 8000, **overrides: Any) -> None:
    """Run the service with uvicorn (one worker; the loop runs in this process when elected).

    Defaults: SQLite file `evsched.sqlite3` in the working folder, the bundled 5-node example
    network, the accelerated clock. `EVSCHED_*` environment variables apply first; keyword
    overrides win over them. Keywords are Settings field names, e.g.:

    - database_url: SQLAlchemy URL (`sqlite:///file` or `postgresql+psycopg://user@host/db`);
    - network_file: network JSON loaded when the store has none;
    - clock: "realtime" | "accelerated" | "manual"; accel_factor: simulated seconds per second;
    - step_minutes, horizon, energy_step_kwh, time_budget_s, solver, api_key, loop_enabled, ...
      (see service.settings.Settings).

    None values are ignored. Unknown names raise a pydantic ValidationError.
    """
    import uvicorn

    from service.app import create_app

    settings = Settings(**{k: v for k, v in overrides.items() if v is not None})
    uvicorn.run(create_app(settings), host=host, port=port, log_level="info")


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(description="run the evsched service")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8000)
    args = ap.parse_args()
    run(args.host, args.port)
