from __future__ import annotations

import uuid
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Header, Query, Response
from fastapi.responses import JSONResponse

from service.convert import Clock
from service.deps import LoopDep, StoreDep
from service.errors import model_error
from service.schemas import ERRORS, CarCreate, CarCreated, CarList, CarOut, CarPlanOut, Telemetry, TelemetryAccepted
from service.store import request_hash
from solver_core.errors import ModelError
from solver_core.loaders.json_format import VehicleDoc
from solver_core.problem import Car, CarState, Position, Problem

router = APIRouter(prefix="/v1/cars", tags=["cars"], responses={404: ERRORS[404], 422: ERRORS[422]})



def _validate_car(store: Any, car: Car) -> None:
    """Semantic checks against the current network (unknown nodes, energy bounds...) naming the field."""
    _, net, _ = store.network()
    try:
        Problem(net, (car,), horizon=1)
    except ModelError as exc:
        raise model_error(exc, "cars[0]") from exc


@router.post("", status_code=201, response_model=CarCreated, responses={409: ERRORS[409], 413: ERRORS[413]},
             summary="Submit a car (Idempotency-Key honoured)")
def create_car(body: CarCreate, store: StoreDep, loop: LoopDep, response: Response,
               idempotency_key: Annotated[str | None, Header(max_length=255, description=
                                                             "same key + same body replays the first answer")] = None,
               ) -> Any:
    """POST /v1/cars: validate and store a car (Idempotency-Key supported)."""
    try:
        vehicle = (body.vehicle or VehicleDoc()).to_vehicle()
    except ModelError as exc:
        raise model_error(exc) from exc
    energy = body.energy_kwh if body.energy_kwh is not None else float(body.soc or 0.0) * vehicle.capacity_kwh
    car_id = body.id or f"car-{uuid.uuid4().hex[:12]}"
    try:
        car = Car(car_id, body.destination, CarState(Position.AT_NODE, energy, node=body.origin), vehicle, body.origin,
                  body.earliest_departure_min, body.min_arrival_energy_kwh, 0)
    except ModelError as exc:
        raise model_error(exc) from exc
    _validate_car(store, car)
    idem = None
    if idempotency_key is not None:
        idem = (idempotency_key, request_hash(body.model_dump(mode="json")))

    def build(c: Car, step: int, clock: Clock) -> dict[str, Any]:
        """The response body for the stored car."""
        nxt = loop.next_solve_at()
        return CarCreated(id=c.id, created_step=step, next_solve_at=nxt,
                          plan_url=f"/v1/cars/{c.id}/plan").model_dump(mode="json")

    status, out, replayed = store.create_car(car, idem=idem, build_body=build)
    headers = {"Location": f"/v1/cars/{out['id']}"}
    if replayed:
        headers["Idempotent-Replayed"] = "true"
    return JSONResponse(out, status_code=status, headers=headers)


@router.get("", response_model=CarList, summary="List cars")
def list_cars(store: StoreDep, status: Literal["active", "arrived"] | None = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0) -> CarList:
    """GET /v1/cars: a page of cars."""
    total, items = store.cars(status, limit, offset)
    return CarList(items=[CarOut.model_validate(i) for i in items], total=total, limit=limit, offset=offset)


@router.get("/{car_id}", response_model=CarOut, summary="A car, its current state and its arrival")
def get_car(car_id: str, store: StoreDep) -> CarOut:
    """GET /v1/cars/{id}."""
    return CarOut.model_validate(store.car(car_id))


@router.delete("/{car_id}", status_code=204, summary="Withdraw a car (it is no longer planned)")
def delete_car(car_id: str, store: StoreDep) -> Response:
    """DELETE /v1/cars/{id}."""
    store.delete_car(car_id)
    return Response(status_code=204)


@router.get("/{car_id}/plan", response_model=CarPlanOut, summary="The car's plan in the latest version")
def get_plan(car_id: str, store: StoreDep) -> Any:
    """GET /v1/cars/{id}/plan: the car's latest plan."""
    return JSONResponse(store.car_plan(car_id))


@router.post("/{car_id}/telemetry", status_code=202, response_model=TelemetryAccepted,
             responses={409: ERRORS[409]}, summary="Report position and energy; re-planned from it next tick")
def telemetry(car_id: str, body: Telemetry, store: StoreDep) -> TelemetryAccepted:
    """POST /v1/cars/{id}/telemetry: the car's observed state, used by the next tick."""
    vehicle, row = store.car_vehicle(car_id)
    energy = body.energy_kwh if body.energy_kwh is not None else float(body.soc or 0.0) * vehicle.capacity_kwh
    state = CarState(Position(body.position), energy, node=body.node if body.position != "on_edge" else None,
                     edge=tuple(body.edge) if body.position == "on_edge" and body.edge else None,
                     progress_km=body.progress_km if body.position == "on_edge" else 0.0)
    _validate_car(store, Car(car_id, row.destination, state, vehicle, row.origin))
    step = store.add_telemetry(car_id, state, body.model_dump(mode="json"))
    return TelemetryAccepted(car_id=car_id, step=step)
