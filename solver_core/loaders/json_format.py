"""evsched's own JSON format for networks and problems: pydantic models (the boundary), their JSON
Schema (`evsched schema problem`), and conversion to the solver's dataclasses."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from solver_core.costs import CostWeights
from solver_core.errors import LoaderError, ModelError
from solver_core.network import DEFAULT_TOU, Edge, Network, Node, PriceSegment, Station, TouPrices
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.schedule import Schedule
from solver_core.vehicle import Vehicle

_STRICT = ConfigDict(extra="forbid")
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class PriceSegmentDoc(BaseModel):
    """Price in $/kWh from `start_hour` until the next segment's start."""

    model_config = _STRICT
    start_hour: Annotated[float, Field(ge=0, lt=24)]
    price_per_kwh: NonNegFloat


class StationDoc(BaseModel):
    """A charging station at a node."""

    model_config = _STRICT
    chargers: Annotated[int, Field(ge=0, le=10_000, description="plugs that can charge at once")]
    power_kw: PositiveFloat = Field(50.0, description="power of each plug, kW")
    prices: list[PriceSegmentDoc] | None = Field(
        None, description="time-of-use table; the default tariff when omitted", max_length=96
    )


class NodeDoc(BaseModel):
    model_config = _STRICT
    id: Annotated[str, Field(min_length=1, max_length=64)]
    name: str = ""
    lat: Annotated[float, Field(ge=-90, le=90)] | None = None
    lon: Annotated[float, Field(ge=-180, le=180)] | None = None
    station: StationDoc | None = None


class EdgeDoc(BaseModel):
    """A directed road; `two_way` adds the reverse edge with the same attributes."""

    model_config = _STRICT
    tail: str
    head: str
    length_km: PositiveFloat
    speed_kmh: PositiveFloat = 100.0
    capacity: PositiveFloat = 2000.0
    bpr_b: NonNegFloat = 0.15
    bpr_power: NonNegFloat = 4.0
    two_way: bool = False


class NetworkDoc(BaseModel):
    model_config = _STRICT
    name: str = "network"
    nodes: Annotated[list[NodeDoc], Field(min_length=1, max_length=20_000)]
    edges: Annotated[list[EdgeDoc], Field(max_length=100_000)]

    def to_network(self) -> Network:
        nodes = tuple(
            Node(n.id, _station(n.station), n.name, n.lat, n.lon) for n in self.nodes
        )
        edges: list[Edge] = []
        for e in self.edges:
            edges.append(Edge(e.tail, e.head, e.length_km, e.speed_kmh, e.capacity, e.bpr_b, e.bpr_power))
            if e.two_way:
                edges.append(Edge(e.head, e.tail, e.length_km, e.speed_kmh, e.capacity, e.bpr_b, e.bpr_power))
        return Network(nodes, tuple(edges), self.name)

    @classmethod
    def from_network(cls, net: Network) -> NetworkDoc:
        return cls(
            name=net.name,
            nodes=[NodeDoc(id=n.id, name=n.name, lat=n.lat, lon=n.lon, station=None if n.station is None else
                           StationDoc(chargers=n.station.chargers, power_kw=n.station.power_kw,
                                      prices=[PriceSegmentDoc(start_hour=s.start_hour, price_per_kwh=s.price_per_kwh)
                                              for s in n.station.prices.segments]))
                   for n in net.nodes],
            edges=[EdgeDoc(tail=e.tail, head=e.head, length_km=e.length_km, speed_kmh=e.speed_kmh,
                           capacity=e.capacity, bpr_b=e.bpr_b, bpr_power=e.bpr_power) for e in net.edges],
        )


def _station(doc: StationDoc | None) -> Station | None:
    if doc is None:
        return None
    prices = DEFAULT_TOU if doc.prices is None else TouPrices(
        tuple(PriceSegment(p.start_hour, p.price_per_kwh) for p in doc.prices)
    )
    return Station(doc.chargers, doc.power_kw, prices)


class VehicleDoc(BaseModel):
    """Battery and charging parameters; every field defaults to the standard long-range EV."""

    model_config = _STRICT
    capacity_kwh: Annotated[float, Field(gt=0, le=1000)] = 75.0
    reserve_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.10
    max_power_kw: Annotated[float, Field(gt=0, le=2000)] = 150.0
    cv_knee_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.80
    cv_end_power_kw: Annotated[float, Field(gt=0, le=2000)] = 20.0
    consumption_kwh_per_km: Annotated[float, Field(gt=0, le=5)] = 0.18
    degradation_a: NonNegFloat = 2.0e-4
    degradation_b: NonNegFloat = 2.0e-3
    degradation_c: NonNegFloat = 0.05

    def to_vehicle(self) -> Vehicle:
        return Vehicle(**self.model_dump())


def check_observed_state(position: str, edge: object, node: object, node_field: str, energy_kwh: object,
                         soc: object) -> None:
    """The rules every observed car state obeys (trip documents and telemetry): one energy figure,
    an edge when on an edge, a node otherwise; ValueError names what is missing."""
    if (energy_kwh is None) == (soc is None):
        raise ValueError("give exactly one of energy_kwh and soc")
    if position == "on_edge" and edge is None:
        raise ValueError("position on_edge needs edge")
    if position != "on_edge" and node is None:
        raise ValueError(f"position {position} needs {node_field}")


class CarDoc(BaseModel):
    """A trip: where the car is (at `origin`, plugged in, or part-way along `edge`) and where it goes."""

    model_config = _STRICT
    id: Annotated[str, Field(min_length=1, max_length=64)]
    destination: str
    origin: str | None = Field(None, description="node the car is at (position at_node or charging)")
    position: Literal["at_node", "charging", "on_edge"] = "at_node"
    edge: tuple[str, str] | None = Field(None, description="[tail, head] when position is on_edge")
    progress_km: NonNegFloat = 0.0
    energy_kwh: NonNegFloat | None = Field(None, description="battery energy now; or give soc")
    soc: Annotated[float, Field(ge=0, le=1)] | None = Field(None, description="state of charge in [0, 1]")
    vehicle: VehicleDoc | None = None
    earliest_departure_min: NonNegFloat = 0.0
    min_arrival_energy_kwh: NonNegFloat | None = None
    waited_steps: Annotated[int, Field(ge=0)] = 0

    @model_validator(mode="after")
    def _consistent(self) -> CarDoc:
        check_observed_state(self.position, self.edge, self.origin, "origin", self.energy_kwh, self.soc)
        return self

    def to_car(self) -> Car:
        vehicle = (self.vehicle or VehicleDoc()).to_vehicle()
        energy = self.energy_kwh if self.energy_kwh is not None else float(self.soc or 0) * vehicle.capacity_kwh
        state = CarState(Position(self.position), energy, node=self.origin if self.position != "on_edge" else None,
                         edge=self.edge, progress_km=self.progress_km)
        origin = self.origin if self.origin is not None else (self.edge[0] if self.edge else None)
        return Car(self.id, self.destination, state, vehicle, origin, self.earliest_departure_min,
                   self.min_arrival_energy_kwh, self.waited_steps)


class WeightsDoc(BaseModel):
    """Cost weights (solver_core.costs documents units and defaults)."""

    model_config = _STRICT
    value_of_time_driving: NonNegFloat = 20.0
    value_of_time_charging: NonNegFloat = 20.0
    waiting_quadratic: NonNegFloat = 0.10
    congestion_quadratic: NonNegFloat = 0.05
    station_deviation: NonNegFloat = 0.10
    preferred_utilisation: Annotated[float, Field(ge=0, le=1)] = 0.5


class ProblemDoc(BaseModel):
    """A full planning problem: network, cars, horizon (steps of `step_minutes`), energy step."""

    model_config = _STRICT
    network: NetworkDoc
    cars: Annotated[list[CarDoc], Field(max_length=100_000)]
    horizon: Annotated[int, Field(ge=1, le=2000)] = 48
    step_minutes: Annotated[float, Field(gt=0, le=240)] = 5.0
    start_hour: Annotated[float, Field(ge=0, lt=24)] = 8.0
    energy_step_kwh: Annotated[float, Field(gt=0, le=100)] = 2.0
    weights: WeightsDoc = Field(default_factory=WeightsDoc)

    def to_problem(self) -> Problem:
        """The solver's snapshot; raises ModelError naming the field on semantic errors."""
        network = self.network.to_network()
        cars = tuple(c.to_car() for c in self.cars)
        return Problem(network, cars, self.horizon, self.step_minutes, self.start_hour, self.energy_step_kwh,
                       CostWeights(**self.weights.model_dump()))


def _format_loc(loc: tuple[object, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "document"


def validation_errors(exc: ValidationError) -> list[tuple[str, str]]:
    """(field, reason) pairs of a pydantic error."""
    return [(_format_loc(tuple(e["loc"])), e["msg"]) for e in exc.errors()]


def parse_problem(data: object) -> Problem:
    """A Problem from parsed JSON; LoaderError names the first bad field (all are in its reason)."""
    try:
        doc = ProblemDoc.model_validate(data)
    except ValidationError as exc:
        errs = validation_errors(exc)
        raise LoaderError(errs[0][0], "; ".join(f"{f}: {r}" for f, r in errs)) from exc
    return doc.to_problem()


def _read_json(path: str | Path) -> object:
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise LoaderError(str(p), "file not found") from exc
    except json.JSONDecodeError as exc:
        raise LoaderError(f"{p}:{exc.lineno}:{exc.colno}", f"invalid JSON: {exc.msg}") from exc


def load_problem_json(path: str | Path) -> Problem:
    return parse_problem(_read_json(path))


def load_network_json(path: str | Path) -> Network:
    """A Network from a JSON file holding either a network document or a full problem."""
    data = _read_json(path)
    if isinstance(data, dict) and "network" in data:
        data = data["network"]
    try:
        return NetworkDoc.model_validate(data).to_network()
    except ValidationError as exc:
        errs = validation_errors(exc)
        raise LoaderError(errs[0][0], "; ".join(f"{f}: {r}" for f, r in errs)) from exc


SCHEDULE_ADAPTER: TypeAdapter[Schedule] = TypeAdapter(Schedule)


def schedule_to_json(schedule: Schedule, indent: int | None = 2) -> str:
    return SCHEDULE_ADAPTER.dump_json(schedule, indent=indent).decode()


def schedule_from_json(text: str | bytes) -> Schedule:
    return SCHEDULE_ADAPTER.validate_json(text)


def json_schema(kind: Literal["problem", "schedule", "network"]) -> dict[str, object]:
    if kind == "problem":
        return ProblemDoc.model_json_schema()
    if kind == "network":
        return NetworkDoc.model_json_schema()
    return SCHEDULE_ADAPTER.json_schema()


__all__ = [
    "CarDoc",
    "ModelError",
    "NetworkDoc",
    "ProblemDoc",
    "json_schema",
    "load_network_json",
    "load_problem_json",
    "parse_problem",
    "schedule_from_json",
    "schedule_to_json",
]
