"""Request and response bodies of the HTTP API (their descriptions and examples feed the OpenAPI)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from solver_core.loaders.json_format import VehicleDoc, check_observed_state
from solver_core.schedule import Schedule

_STRICT = ConfigDict(extra="forbid")
NodeId = Annotated[str, Field(min_length=1, max_length=64, description="a node id of the network", examples=["1"])]
Kwh = Annotated[float, Field(ge=0, le=1000, allow_inf_nan=False)]


class ProblemDetail(BaseModel):
    """RFC 9457 problem details, with a stable `code` and the offending `field`."""

    type: str = Field(description="URI naming the problem type", examples=["https://evsched.dev/problems/car_not_found"])
    title: str
    status: int
    code: str = Field(description="stable machine-readable error code", examples=["validation_error"])
    detail: str
    field: str | None = Field(None, description="the offending field (dotted path), when one is to blame")
    errors: list[dict[str, str]] = Field(default_factory=list, description="every (field, reason) found")
    instance: str | None = None


ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ProblemDetail, "content": {"application/problem+json": {}}, "description": desc}
    for code, desc in ((404, "unknown id"), (409, "conflict"), (413, "too large"), (422, "invalid request"))
}


class CarCreate(BaseModel):
    """A trip request: the car waits at `origin` with `energy_kwh` (or `soc`) and goes to `destination`."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"id": "car-42", "origin": "1", "destination": "4", "energy_kwh": 22.0, "earliest_departure_min": 10}]})
    id: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._:-]+$")] | None = Field(
        None, description="client-chosen id; the server makes one when omitted")
    origin: NodeId
    destination: NodeId
    energy_kwh: Kwh | None = Field(None, description="battery energy now, kWh (or give soc)")
    soc: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None = Field(
        None, description="state of charge in [0, 1] (or give energy_kwh)")
    vehicle: VehicleDoc | None = Field(None, description="battery parameters; the standard long-range EV if omitted")
    earliest_departure_min: Annotated[float, Field(ge=0, le=100_000, allow_inf_nan=False)] = Field(
        0.0, description="minutes from now before which the car does not leave")
    min_arrival_energy_kwh: Kwh | None = Field(None, description="energy wanted on arrival (default: the reserve)")

    @model_validator(mode="after")
    def _one_energy(self) -> CarCreate:
        check_observed_state("at_node", None, self.origin, "origin", self.energy_kwh, self.soc)
        return self


class CarCreated(BaseModel):
    id: str
    status: Literal["active"] = "active"
    created_step: int = Field(description="simulated step at which the car entered the store")
    next_solve_at: datetime | None = Field(None, description="when the loop solves next (null: manual clock)")
    plan_url: str = Field(description="where the car's plan appears after the next tick")


class StateOut(BaseModel):
    position: Literal["at_node", "charging", "on_edge"]
    node: str | None
    edge: list[str] | None
    progress_km: float
    energy_kwh: float
    waited_steps: int
    step: int = Field(description="simulated step the state holds at")
    at: datetime
    source: Literal["submitted", "plan", "telemetry"]


class ArrivalOut(BaseModel):
    step: int
    at: datetime
    energy_kwh: float | None
    node: str | None
    plan_version: int | None = Field(None, description="plan version whose first step completed the trip")


class CarOut(BaseModel):
    id: str
    origin: str
    destination: str
    status: Literal["active", "arrived"]
    vehicle: dict[str, float]
    min_arrival_energy_kwh: float | None
    earliest_departure_step: int
    earliest_departure_at: datetime
    created_at: datetime
    created_step: int
    state: StateOut | None
    arrival: ArrivalOut | None


class CarList(BaseModel):
    items: list[CarOut]
    total: int
    limit: int
    offset: int


class Telemetry(BaseModel):
    """Where the car is now and how much energy it has; the next tick re-plans from it."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"position": "on_edge", "edge": ["1", "2"], "progress_km": 20.0, "energy_kwh": 18.5}]})
    position: Literal["at_node", "charging", "on_edge"] = "at_node"
    node: NodeId | None = Field(None, description="the node (at_node, charging)")
    edge: tuple[NodeId, NodeId] | None = Field(None, description="[tail, head] (on_edge)")
    progress_km: Annotated[float, Field(ge=0, le=100_000, allow_inf_nan=False)] = 0.0
    energy_kwh: Kwh | None = None
    soc: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _shape(self) -> Telemetry:
        check_observed_state(self.position, self.edge, self.node, "node", self.energy_kwh, self.soc)
        return self


class TelemetryAccepted(BaseModel):
    car_id: str
    step: int = Field(description="simulated step the state was recorded at")
    replanned_from_next_tick: bool = True


class RouteStopOut(BaseModel):
    node: str
    eta_step: int
    eta: datetime
    departure_step: int | None
    departure_at: datetime | None
    energy_kwh: float


class SlotOut(BaseModel):
    station: str
    start_step: int
    end_step: int = Field(description="first step after the slot")
    start: datetime
    end: datetime
    energy_kwh: float
    cost: float = Field(description="electricity cost of the slot, $")


class CarPlanOut(BaseModel):
    """A car's part of the latest plan version that includes it."""

    car_id: str
    plan_version: int | None
    base_step: int | None = Field(description="simulated step the plan starts at")
    solved_at: datetime | None
    stale: bool = Field(description="true when the loop reused the previous plan shifted (no fresh solve)")
    status: Literal["planned", "unserved", "unplanned", "arrived", "awaiting_first_solve"]
    reason: str | None = Field(description="why the car is not planned, when it is not")
    route: list[RouteStopOut]
    charging_slots: list[SlotOut]
    expected_arrival_step: int | None
    expected_arrival_at: datetime | None
    expected_arrival_energy_kwh: float | None
    final_energy_kwh: float | None = Field(description="energy at the end of the horizon")
    arrives_within_horizon: bool
    cost: dict[str, float] | None = Field(description="this car's cost by term, $")


class ScheduleOut(BaseModel):
    """The whole plan of one version: status, objective, bound, gap and costs."""

    version: int
    base_step: int
    solved_at: datetime
    stale: bool
    reason: str
    solver: str
    status: Literal["ok", "warning", "error"]
    termination: str
    message: str
    objective: float | None
    bound: float | None
    gap: float | None
    wall_seconds: float
    total_cost: float
    costs_by_term: dict[str, float]
    costs_by_stakeholder: dict[str, float]
    cars_planned: int
    cars_unserved: int
    horizon: int
    schedule: Schedule | None = Field(None, description="the solver's full schedule (steps relative to base_step)")


class PlanVersionOut(BaseModel):
    version: int
    base_step: int
    stale: bool
    problem: dict[str, Any] = Field(description="the Problem document the plan answers")
    schedule: Schedule


class StationOut(BaseModel):
    id: str
    name: str
    chargers: int = Field(description="installed")
    chargers_in_service: int
    power_kw: float


class StationPatch(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"chargers_in_service": 1}]})
    chargers_in_service: Annotated[int, Field(ge=0, le=10_000, description="plugs in service (<= installed)")]


class OccupancyStep(BaseModel):
    step: int
    start: datetime
    charging: int
    cars: list[str]


class StationScheduleOut(BaseModel):
    station: str
    chargers: int
    chargers_in_service: int
    plan_version: int | None
    base_step: int | None
    steps: list[OccupancyStep]


class OcppPeriod(BaseModel):
    startPeriod: int
    limit: float
    numberPhases: int | None = None


class OcppSchedule(BaseModel):
    id: int
    startSchedule: datetime
    duration: int
    chargingRateUnit: Literal["W", "A"]
    chargingSchedulePeriod: Annotated[list[OcppPeriod], Field(min_length=1, max_length=1024)]


class OcppProfile(BaseModel):
    id: int
    stackLevel: int
    chargingProfilePurpose: Literal["TxProfile"]
    chargingProfileKind: Literal["Absolute"]
    transactionId: str | None = None
    chargingSchedule: Annotated[list[OcppSchedule], Field(min_length=1, max_length=3)]


class SetChargingProfileRequest(BaseModel):
    """OCPP 2.0.1 SetChargingProfileRequest."""

    evseId: int
    chargingProfile: OcppProfile


class OcppStationOut(BaseModel):
    station: str
    plan_version: int | None
    requests: list[SetChargingProfileRequest]


class TickOut(BaseModel):
    tick_id: int
    step: int
    plan_version: int | None
    status: Literal["ok", "stale", "idle", "superseded"]
    stale: bool
    reason: str
    n_cars: int
    n_arrived: int
    solve_seconds: float
    duration_seconds: float
    gap: float | None
    termination: str | None


class RunOut(BaseModel):
    id: int
    step: int
    started_at: datetime
    finished_at: datetime
    duration_s: float
    solve_s: float
    status: Literal["ok", "stale", "idle", "superseded"]
    plan_version: int | None
    n_cars: int
    n_arrived: int
    gap: float | None
    message: str


class RunList(BaseModel):
    items: list[RunOut]


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Ready(BaseModel):
    ready: bool
    leader: bool = Field(description="this process runs the loop")
    clock: str
    step: int
    checks: dict[str, bool]
    plan_version: int | None
    detail: str = ""


class NetworkPut(BaseModel):
    version: int
