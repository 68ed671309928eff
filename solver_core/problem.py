"""The immutable snapshot every solver takes: network, cars with their observed state, horizon."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from solver_core.costs import CostWeights
from solver_core.errors import ModelError
from solver_core.network import Network
from solver_core.vehicle import Vehicle


class Position(str, Enum):
    """Where a car is observed at step 0."""

    AT_NODE = "at_node"
    ON_EDGE = "on_edge"
    CHARGING = "charging"


@dataclass(frozen=True)
class CarState:
    """Observed state: at a node, plugged in at a node, or `progress_km` along `edge`."""

    position: Position
    energy_kwh: float
    node: str | None = None
    edge: tuple[str, str] | None = None
    progress_km: float = 0.0


@dataclass(frozen=True)
class Car:
    """A trip request with the car's current state.

    `earliest_departure_min` counts from the problem's step 0; `waited_steps` is waiting already
    done in earlier ticks (the quadratic waiting cost continues from it).
    """

    id: str
    destination: str
    state: CarState
    vehicle: Vehicle = field(default_factory=Vehicle)
    origin: str | None = None
    earliest_departure_min: float = 0.0
    min_arrival_energy_kwh: float | None = None
    waited_steps: int = 0

    @property
    def arrival_floor_kwh(self) -> float:
        """Energy the car must have on arrival (default: its reserve)."""
        if self.min_arrival_energy_kwh is None:
            return self.vehicle.reserve_kwh
        return max(self.min_arrival_energy_kwh, self.vehicle.reserve_kwh)


MAX_HORIZON = 2000


@dataclass(frozen=True)
class Problem:
    """One planning snapshot: `horizon` steps of `step_minutes`; step 0 starts at `start_hour`.

    `energy_step_kwh` is the energy quantum of the discrete model (docs/model.md).
    """

    network: Network
    cars: tuple[Car, ...]
    horizon: int = 48
    step_minutes: float = 5.0
    start_hour: float = 8.0
    energy_step_kwh: float = 2.0
    weights: CostWeights = field(default_factory=CostWeights)

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int):
            raise ModelError("horizon", "must be an integer")
        if not 1 <= self.horizon <= MAX_HORIZON:
            raise ModelError("horizon", f"must be between 1 and {MAX_HORIZON}")
        if not (math.isfinite(self.step_minutes) and 0 < self.step_minutes <= 240):
            raise ModelError("step_minutes", "must be in (0, 240]")
        if not (math.isfinite(self.start_hour) and 0 <= self.start_hour < 24):
            raise ModelError("start_hour", "must be in [0, 24)")
        if not (math.isfinite(self.energy_step_kwh) and self.energy_step_kwh > 0):
            raise ModelError("energy_step_kwh", "must be a finite number > 0")
        seen: set[str] = set()
        for i, car in enumerate(self.cars):
            self._validate_car(i, car)
            if car.id in seen:
                raise ModelError(f"cars[{i}].id", f"duplicate car id {car.id!r}")
            seen.add(car.id)

    def _validate_car(self, i: int, car: Car) -> None:
        where = f"cars[{i}]"
        net = self.network
        if not car.id:
            raise ModelError(f"{where}.id", "must be a non-empty string")
        if not net.has_node(car.destination):
            raise ModelError(f"{where}.destination", f"unknown node {car.destination!r}")
        if car.origin is not None and not net.has_node(car.origin):
            raise ModelError(f"{where}.origin", f"unknown node {car.origin!r}")
        st, veh = car.state, car.vehicle
        if not (math.isfinite(st.energy_kwh) and 0 <= st.energy_kwh <= veh.capacity_kwh + 1e-9):
            raise ModelError(f"{where}.state.energy_kwh", f"must be in [0, {veh.capacity_kwh}]")
        if veh.capacity_kwh < 2 * self.energy_step_kwh:
            raise ModelError(f"{where}.vehicle.capacity_kwh", "must be at least two energy steps")
        if st.position in (Position.AT_NODE, Position.CHARGING):
            if st.node is None or not net.has_node(st.node):
                raise ModelError(f"{where}.state.node", f"unknown node {st.node!r}")
            if st.position is Position.CHARGING and net.nodes[net.node_index(st.node)].station is None:
                raise ModelError(f"{where}.state.node", f"node {st.node!r} has no station to charge at")
        else:
            if st.edge is None or tuple(st.edge) not in net.edge_index:
                raise ModelError(f"{where}.state.edge", f"unknown edge {st.edge!r}")
            length = net.edges[net.edge_index[tuple(st.edge)]].length_km
            if not (math.isfinite(st.progress_km) and 0 <= st.progress_km < length):
                raise ModelError(f"{where}.state.progress_km", f"must be in [0, {length}) km")
            if car.earliest_departure_min > 0:
                raise ModelError(f"{where}.earliest_departure_min", "a car on an edge has departed")
        if not (math.isfinite(car.earliest_departure_min) and car.earliest_departure_min >= 0):
            raise ModelError(f"{where}.earliest_departure_min", "must be a finite number >= 0")
        if car.min_arrival_energy_kwh is not None and not (
            0 <= car.min_arrival_energy_kwh <= veh.capacity_kwh
        ):
            raise ModelError(f"{where}.min_arrival_energy_kwh", f"must be in [0, {veh.capacity_kwh}]")
        if isinstance(car.waited_steps, bool) or not isinstance(car.waited_steps, int) or car.waited_steps < 0:
            raise ModelError(f"{where}.waited_steps", "must be an integer >= 0")

    @property
    def step_hours(self) -> float:
        return self.step_minutes / 60.0
