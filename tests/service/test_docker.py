"""The container files are not built here (no Docker daemon): read them and check what they run."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

DOCKER = Path(__file__).resolve().parents[2] / "docker"


def _instructions(text: str) -> list[tuple[str, str]]:
    joined = re.sub(r"\\\n", " ", text)
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            op, _, rest = line.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def _argv(rest: str) -> list[str]:
    return json.loads(rest) if rest.startswith("[") else shlex.split(rest)


def test_dockerfile_shape() -> None:
    ins = _instructions((DOCKER / "Dockerfile").read_text())
    froms = [r for op, r in ins if op == "FROM"]
    assert len(froms) >= 2 and all("slim" in f for f in froms)  # multi-stage, slim base
    assert any(op == "COPY" and "--from=" in r for op, r in ins)
    users = [r for op, r in ins if op == "USER"]
    assert users and users[-1] not in ("root", "0")
    health = [r for op, r in ins if op == "HEALTHCHECK"]
    assert health and "/healthz" in health[0]
    cmd = _argv([r for op, r in ins if op == "CMD"][-1])
    assert cmd == ["evsched", "serve", "--host", "0.0.0.0"]
    assert _cli_accepts(cmd)


def test_compose_runs_service_and_postgres() -> None:
    yaml = pytest.importorskip("yaml", reason="PyYAML is not installed: compose.yaml is read as text only")
    doc = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = doc["services"]
    assert "postgres" in services["db"]["image"]
    svc = services["evsched"]
    assert svc["environment"]["EVSCHED_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert svc["build"]["dockerfile"] == "docker/Dockerfile"
    assert _cli_accepts(svc["command"])


def test_compose_text() -> None:
    text = (DOCKER / "compose.yaml").read_text()
    assert "postgres" in text and "EVSCHED_DATABASE_URL: postgresql+psycopg://" in text
    m = re.search(r"command:\s*(\[.*\])", text)
    assert m and _cli_accepts(json.loads(m.group(1)))


def _cli_accepts(argv: list[str]) -> bool:
    """The entrypoint is `evsched <args>`: the CLI must parse those args (checked with --help)."""
    assert argv[0] == "evsched"
    try:
        from evsched.cli import app
    except ImportError as exc:
        pytest.skip(f"evsched/cli.py is not importable yet ({exc}): entrypoint not checked")
    from typer.testing import CliRunner

    runner = CliRunner()
    res = runner.invoke(app, [argv[1], "--help"])
    assert res.exit_code == 0, res.output
    for opt in [a for a in argv[2:] if a.startswith("--")]:
        assert opt in res.output, f"{opt} is not an option of `evsched {argv[1]}`"
    # the options parse (serve is not run: the callback is replaced)
    import service.main as main

    seen = {}
    orig = main.run
    main.run = lambda **kw: seen.update(kw)  # type: ignore[assignment]
    try:
        res = runner.invoke(app, argv[1:])
    finally:
        main.run = orig
    assert res.exit_code == 0, res.output
    assert seen.get("host") == argv[argv.index("--host") + 1]
    return True
