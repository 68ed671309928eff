"""schemathesis against the live OpenAPI document of a real uvicorn process on 127.0.0.1.

Every operation gets positive and negative generated cases (>= 1000 in total); each response must not be a 5xx and must
match the documented schema, status codes and content types. Excluded: GET /v1/schedule/events
(an endless event stream by design; covered by the contract tests). Bounded: a small time budget
for solves, a fixed example count per operation.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable

from tests.service.live import LiveServer

pytestmark = pytest.mark.slow
PER_OPERATION = int(os.environ.get("EVSCHED_SCHEMATHESIS_EXAMPLES", "50"))  # per operation and mode
MIN_TOTAL = 1000


def test_live_openapi_fuzz(tmp_path: Path) -> None:
    import schemathesis
    from schemathesis.checks import (
        content_type_conformance,
        not_a_server_error,
        response_schema_conformance,
        status_code_conformance,
    )

    checks = [not_a_server_error, response_schema_conformance, status_code_conformance, content_type_conformance]
    with LiveServer(f"sqlite:///{tmp_path}/fuzz.sqlite3", tmp_path, time_budget_s=1, kill_grace_s=3,
                    max_solve_cars=5, max_solve_horizon=24, max_body_bytes=200_000) as srv:
        schema = schemathesis.openapi.from_url(srv.url + "/openapi.json")
        failures: list[str] = []
        ops = []
        for result in schema.get_all_operations():
            op = result.ok()
            if op.path == "/v1/schedule/events":
                continue
            ops.append(op)
        assert len(ops) >= 18
        import requests

        session = requests.Session()
        modes = [schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE]
        counts: list[int] = []

        def make_run(op: schemathesis.APIOperation, mode: schemathesis.GenerationMode) -> None:
            @given(case=op.as_strategy(generation_mode=mode))
            @settings(max_examples=PER_OPERATION, deadline=None, database=None, derandomize=True,
                      phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
            def run(case: schemathesis.Case) -> None:
                counts.append(1)
                try:
                    case.call_and_validate(base_url=srv.url, session=session, checks=checks, timeout=30)
                except (Exception, BaseExceptionGroup) as exc:  # collect, report all at the end
                    failures.append(f"{op.method.upper()} {op.path} ({mode.value}): {str(exc)[:600]}")

            with contextlib.suppress(Unsatisfiable):  # nothing to negate (an operation without parameters)
                run()

        for op in ops:
            for mode in modes:
                make_run(op, mode)
        total = len(counts)
        print(f"\nschemathesis: {total} generated cases over {len(ops)} operations, {len(failures)} failures")
        assert not failures, "\n\n".join(failures[:10])
        assert total >= MIN_TOTAL, f"only {total} cases"
