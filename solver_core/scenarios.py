"""Seeded, reproducible scenarios on the real networks in ../shared/data (issue 3).

Every generator returns a `Problem`; the same arguments and seed give the same problem.

Cars: origin-destination pairs are sampled with probability proportional to the network's OD
table; initial energy is uniform in [energy_min, energy_max] x capacity (default 20-80 %); the
earliest departure is uniform over the first `departure_window_min` minutes (whole minutes);
vehicles are drawn from `vehicles` (default: one standard 75 kWh car).

Networks:
- **Irish** (`irish`): the Irish highway instance (90 nodes, 304 links, km, 100 km/h). Trips come
  from its 60 x 60 EV OD matrix. Stations: the existing charging sites (`stations="existing"`, 19
  nodes, 34 DC/AC plugs) or a station with `chargers` plugs of `power_kw` at every node
  (`stations="every_node"`).
- **Sioux Falls** (`sioux_falls`): the TNTP network (24 nodes, 76 links) and its OD trip table. Its
  link "lengths" equal the free-flow times in 0.01 h; read as miles at 60 mph they give a 10-mile
  city. Lengths are scaled by `length_scale` (default 10, so links become 24-160 km and trips
  100-400 km, highway distances, at the same 96.6 km/h), documented in the network name.
- **Chicago-Sketch** (`chicago_sketch`): the TNTP network (933 nodes, 2950 links, miles) and its
  OD trip table over 387 zones; lengths scaled by `length_scale` (default 4: the 60-mile metro
  area becomes a 240-mile region). Zone connectors without a speed get 100 km/h. Only trips to the
  `max_destinations` zones with the largest inflow are sampled (default 20), which bounds the
  scalable solver's value tensors (one per destination).
For Sioux Falls and Chicago a seeded `station_fraction` of nodes (default 0.5; Chicago 0.1) gets a
station with `chargers` plugs of `power_kw` (the data sets have no charging stations).
"""

from __future__ import annotations

import dataclasses
import random
import re
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np

from solver_core.costs import CostWeights
from solver_core.loaders.ireland import load_ireland
from solver_core.loaders.tntp import load_tntp
from solver_core.network import Network, Node, Station
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.vehicle import Vehicle

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TN = DATA / "TransportationNetworks"

#: A small mix of vehicle types for heterogeneous fleets (`vehicles=VEHICLE_MIX`).
VEHICLE_MIX: tuple[Vehicle, ...] = (
    Vehicle(),
    Vehicle(capacity_kwh=60.0, max_power_kw=100.0, consumption_kwh_per_km=0.16),
    Vehicle(capacity_kwh=90.0, max_power_kw=200.0, consumption_kwh_per_km=0.21),
)


def read_trips(path: str | Path) -> dict[tuple[str, str], float]:
    """A TNTP `_trips.tntp` OD table as {(origin, destination): trips > 0}."""
    od: dict[tuple[str, str], float] = {}
    origin: str | None = None
    for line in Path(path).read_text(encoding="utf-8-sig").splitlines():
        s = line.strip()
        if not s or s.startswith("<") or s.startswith("~"):
            continue
        m = re.match(r"Origin\s+(\d+)", s)
        if m:
            origin = m.group(1)
            continue
        if origin is None:
            continue
        for dest, val in re.findall(r"(\d+)\s*:\s*([-+0-9.eE]+)\s*;", s):
            v = float(val)
            if v > 0 and dest != origin:
                od[(origin, dest)] = v
    return od


def _sample_cars(network: Network, od: dict[tuple[str, str], float], n_cars: int, rng: np.random.Generator, *,
                 vehicles: Sequence[Vehicle], energy_min: float, energy_max: float,
                 departure_window_min: float) -> tuple[Car, ...]:
    pairs = sorted(od)
    w = np.array([od[p] for p in pairs], dtype=float)
    idx = rng.choice(len(pairs), size=n_cars, p=w / w.sum())
    veh = rng.integers(0, len(vehicles), size=n_cars)
    frac = rng.uniform(energy_min, energy_max, size=n_cars)
    dep = rng.integers(0, int(departure_window_min) + 1, size=n_cars) if departure_window_min > 0 else np.zeros(
        n_cars, dtype=int)
    cars = []
    for i in range(n_cars):
        o, d = pairs[int(idx[i])]
        v = vehicles[int(veh[i])]
        e = round(float(frac[i]) * v.capacity_kwh, 3)
        cars.append(Car(f"car-{i}", d, CarState(Position.AT_NODE, e, node=o), v, origin=o,
                        earliest_departure_min=float(dep[i])))
    return tuple(cars)


def _problem(network: Network, cars: tuple[Car, ...], horizon: int, step_minutes: float, start_hour: float,
             energy_step_kwh: float, weights: CostWeights | None) -> Problem:
    return Problem(network, cars, horizon=horizon, step_minutes=step_minutes, start_hour=start_hour,
                   energy_step_kwh=energy_step_kwh, weights=weights or CostWeights())


@lru_cache(maxsize=8)
def _irish(stations: str, chargers: int, power_kw: float):  # type: ignore[no-untyped-def]
    mode = "every_node" if stations == "every_node" else "existing"
    return load_ireland(DATA / "Ireland-Highway", station_mode=mode, chargers_per_node=chargers, power_kw=power_kw)


def irish(n_cars: int, seed: int = 0, *, stations: str = "existing", chargers: int = 2, power_kw: float = 150.0,
          horizon: int = 48, step_minutes: float = 5.0, start_hour: float = 8.0, energy_step_kwh: float = 2.0,
          vehicles: Sequence[Vehicle] = (Vehicle(),), energy_min: float = 0.2, energy_max: float = 0.8,
          departure_window_min: float = 60.0, weights: CostWeights | None = None) -> Problem:
    """Irish highway scenario: trips from the EV OD matrix (see the module docstring)."""
    ir = _irish(stations, chargers, power_kw)
    rng = np.random.default_rng(seed)
    cars = _sample_cars(ir.network, ir.od, n_cars, rng, vehicles=vehicles, energy_min=energy_min,
                        energy_max=energy_max, departure_window_min=departure_window_min)
    return _problem(ir.network, cars, horizon, step_minutes, start_hour, energy_step_kwh, weights)


def _with_stations(net: Network, fraction: float, chargers: int, power_kw: float, seed: int) -> Network:
    rng = np.random.default_rng(10_000 + seed)
    n = len(net.nodes)
    k = max(1, int(round(fraction * n)))
    chosen = set(rng.choice(n, size=k, replace=False).tolist())
    nodes = tuple(Node(x.id, Station(chargers, power_kw) if i in chosen else None, x.name, x.lat, x.lon)
                  for i, x in enumerate(net.nodes))
    return Network(nodes, net.edges, net.name)


@lru_cache(maxsize=8)
def _tntp(name: str, length_scale: float):  # type: ignore[no-untyped-def]
    folder = TN / name
    stem = {"SiouxFalls": "SiouxFalls", "Chicago-Sketch": "ChicagoSketch"}[name]
    net = load_tntp(folder / f"{stem}_net.tntp", length_unit="mile", time_unit="min", length_scale=length_scale,
                    name=f"{name} (lengths x{length_scale:g})")
    od = read_trips(folder / f"{stem}_trips.tntp")
    return net, od


def sioux_falls(n_cars: int, seed: int = 0, *, length_scale: float = 10.0, station_fraction: float = 0.5,
                chargers: int = 2, power_kw: float = 150.0, horizon: int = 48, step_minutes: float = 5.0,
                start_hour: float = 8.0, energy_step_kwh: float = 2.0, vehicles: Sequence[Vehicle] = (Vehicle(),),
                energy_min: float = 0.2, energy_max: float = 0.8, departure_window_min: float = 60.0,
                weights: CostWeights | None = None) -> Problem:
    """Sioux Falls with highway-scaled lengths (see the module docstring)."""
    net, od = _tntp("SiouxFalls", float(length_scale))
    net = _with_stations(net, station_fraction, chargers, power_kw, seed)
    rng = np.random.default_rng(seed)
    cars = _sample_cars(net, od, n_cars, rng, vehicles=vehicles, energy_min=energy_min, energy_max=energy_max,
                        departure_window_min=departure_window_min)
    return _problem(net, cars, horizon, step_minutes, start_hour, energy_step_kwh, weights)


def chicago_sketch(n_cars: int, seed: int = 0, *, length_scale: float = 4.0, station_fraction: float = 0.1,
                   chargers: int = 2, power_kw: float = 150.0, max_destinations: int = 20, horizon: int = 48,
                   step_minutes: float = 5.0, start_hour: float = 8.0, energy_step_kwh: float = 2.0,
                   vehicles: Sequence[Vehicle] = (Vehicle(),), energy_min: float = 0.2, energy_max: float = 0.8,
                   departure_window_min: float = 60.0, weights: CostWeights | None = None) -> Problem:
    """Chicago-Sketch with scaled lengths, trips to the busiest destination zones (module docstring)."""
    net, od = _tntp("Chicago-Sketch", float(length_scale))
    net = _with_stations(net, station_fraction, chargers, power_kw, seed)
    inflow: dict[str, float] = {}
    for (_, d), v in od.items():
        inflow[d] = inflow.get(d, 0.0) + v
    top = set(sorted(inflow, key=lambda d: (-inflow[d], int(d)))[:max_destinations])
    od = {p: v for p, v in od.items() if p[1] in top}
    rng = np.random.default_rng(seed)
    cars = _sample_cars(net, od, n_cars, rng, vehicles=vehicles, energy_min=energy_min, energy_max=energy_max,
                        departure_window_min=departure_window_min)
    return _problem(net, cars, horizon, step_minutes, start_hour, energy_step_kwh, weights)


#: name -> generator, for the benchmark and the CLI.
SCENARIOS = {"irish": irish, "sioux_falls": sioux_falls, "chicago_sketch": chicago_sketch}


def with_cars(base: Problem, n: int, seed: int = 7) -> Problem:
    """The bundled example (`base`) with n cars: its own first, then seeded random trips between
    distinct nodes with 14-40 kWh (the scaling benchmark's car sweep)."""
    rng = random.Random(seed)
    ids = [node.id for node in base.network.nodes]
    cars = list(base.cars[:n])
    while len(cars) < n:
        o, d = rng.sample(ids, 2)
        cars.append(Car(f"car-{len(cars) + 1}", d, CarState(Position.AT_NODE, rng.uniform(14, 40), node=o), origin=o))
    return dataclasses.replace(base, cars=tuple(cars))
