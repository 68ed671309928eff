"""The `evsched` command line: solve problem files, inspect networks, print schemas, run the demo
and the service. Bad input exits with code 2 and a message naming the field."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Annotated

import typer

from solver_core.errors import ModelError
from solver_core.problem import Problem

app = typer.Typer(help="evsched: aggregate-cost EV charge scheduling on highway networks.", no_args_is_help=True)
network_app = typer.Typer(help="Inspect road networks.", no_args_is_help=True)
app.add_typer(network_app, name="network")


def example_path() -> Path:
    """The bundled 5-node example problem (package data)."""
    return Path(str(resources.files("solver_core") / "data" / "example.json"))


def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=2)


def _load_problem(path: Path) -> Problem:
    from solver_core.loaders.json_format import load_problem_json

    try:
        return load_problem_json(path)
    except ModelError as exc:
        raise _fail(str(exc)) from exc


def _run(problem: Problem, solver: str, time_limit: float, out: Path | None) -> None:
    from evsched.report import summary
    from solver_core.loaders.json_format import schedule_to_json
    from solver_core.solvers.registry import SOLVERS, get_solver

    if solver not in SOLVERS:
        raise _fail(f"--solver: unknown solver {solver!r}; known: {', '.join(SOLVERS)}")
    try:
        schedule = get_solver(solver)(problem, time_limit=time_limit)
    except ModelError as exc:
        raise _fail(str(exc)) from exc
    typer.echo(summary(problem, schedule))
    if out is not None:
        out.write_text(schedule_to_json(schedule), encoding="utf-8")
        typer.echo(f"\nschedule written to {out}")


@app.command()
def solve(
    problem_file: Annotated[Path, typer.Argument(help="problem JSON (see `evsched schema problem`)")],
    solver: Annotated[str, typer.Option(help="solver name (exact, exact-scip, mld, brute, ...)")] = "exact",
    time_limit: Annotated[float, typer.Option(min=0.1, help="wall-clock limit, seconds")] = 60.0,
    out: Annotated[Path | None, typer.Option(help="write the Schedule JSON here")] = None,
) -> None:
    """Plan every car of PROBLEM_FILE and print a summary."""
    _run(_load_problem(problem_file), solver, time_limit, out)


@app.command()
def demo(
    solver: Annotated[str, typer.Option(help="solver name")] = "exact",
    horizon: Annotated[int | None, typer.Option(min=1, max=2000, help="override the horizon (steps)")] = None,
    out: Annotated[Path | None, typer.Option(help="write the Schedule JSON here")] = None,
) -> None:
    """Plan the bundled 5-node example (the paper's network and two cars)."""
    import dataclasses

    problem = _load_problem(example_path())
    if horizon is not None:
        problem = dataclasses.replace(problem, horizon=horizon)
    _run(problem, solver, 60.0, out)


@app.command()
def schema(kind: Annotated[str, typer.Argument(help="problem | schedule | network")]) -> None:
    """Print the JSON Schema of a document type."""
    from solver_core.loaders.json_format import json_schema

    if kind not in ("problem", "schedule", "network"):
        raise _fail(f"kind: expected problem, schedule or network, got {kind!r}")
    typer.echo(json.dumps(json_schema(kind), indent=2))  # type: ignore[arg-type]


@network_app.command("info")
def network_info(
    file: Annotated[Path, typer.Argument(help="JSON, GraphML, TNTP _net.tntp, or the Irish data folder")],
) -> None:
    """Counts and ranges of a network file."""
    import networkx as nx

    from solver_core.loaders import load_network

    try:
        net = load_network(file)
    except ModelError as exc:
        raise _fail(str(exc)) from exc
    except (OSError, ValueError) as exc:
        raise _fail(f"{file}: {exc}") from exc
    lengths = [e.length_km for e in net.edges]
    g = net.to_networkx()
    typer.echo(f"network {net.name}: {len(net.nodes)} nodes, {len(net.edges)} directed edges, "
               f"{net.station_count} stations ({sum(n.station.chargers for n in net.nodes if n.station)} chargers)")
    if lengths:
        typer.echo(f"edge length km: min {min(lengths):.1f}  mean {sum(lengths) / len(lengths):.1f}  "
                   f"max {max(lengths):.1f}")
    typer.echo(f"strongly connected: {nx.is_strongly_connected(g)}")


@app.command()
def serve(
    host: Annotated[str, typer.Option(help="bind address")] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=1, max=65535)] = 8000,
    database_url: Annotated[str | None, typer.Option(help="SQLAlchemy URL (default: SQLite file here)")] = None,
    network_file: Annotated[Path | None, typer.Option(help="network file (default: the bundled example)")] = None,
    clock: Annotated[str | None, typer.Option(help="realtime | accelerated | manual")] = None,
) -> None:
    """Run the REST service and its receding-horizon loop (embedded defaults: SQLite, bundled network)."""
    try:
        from service.main import run
    except ImportError as exc:  # the service extra is not installed
        raise _fail(f"the service is not available: {exc}") from exc
    overrides: dict[str, object] = {}
    if database_url is not None:
        overrides["database_url"] = database_url
    if network_file is not None:
        overrides["network_file"] = str(network_file)
    if clock is not None:
        overrides["clock"] = clock
    run(host=host, port=port, **overrides)


if __name__ == "__main__":  # pragma: no cover
    app()
