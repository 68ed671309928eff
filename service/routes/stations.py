from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query

from service.deps import Admin, StoreDep
from service.schemas import ERRORS, OcppStationOut, StationOut, StationPatch, StationScheduleOut

router = APIRouter(prefix="/v1/stations", tags=["stations"], responses={404: ERRORS[404], 422: ERRORS[422]})
StationId = Annotated[str, Path(description="node id of the station", examples=["1"])]


@router.get("", response_model=list[StationOut], summary="Stations and chargers in service")
def list_stations(store: StoreDep) -> Any:
    """GET /v1/stations."""
    return store.stations()


@router.get("/{station_id}", response_model=StationOut, summary="One station")
def get_station(station_id: StationId, store: StoreDep) -> Any:
    """GET /v1/stations/{id}."""
    return store.station(station_id)


@router.patch("/{station_id}", response_model=StationOut, dependencies=[Admin],
              summary="Set the chargers in service (used from the next tick)")
def patch_station(station_id: StationId, body: StationPatch, store: StoreDep) -> Any:
    """PATCH /v1/stations/{id}: chargers in service."""
    return store.set_chargers(station_id, body.chargers_in_service)


@router.get("/{station_id}/schedule", response_model=StationScheduleOut | OcppStationOut,
            summary="Occupancy per step in the latest plan; ?format=ocpp: OCPP 2.0.1 SetChargingProfile requests")
def station_schedule(station_id: StationId, store: StoreDep,
                     format: Annotated[Literal["json", "ocpp"], Query(description="json or ocpp")] = "json") -> Any:
    """GET /v1/stations/{id}/schedule: occupancy per step, or OCPP charging profiles."""
    from service.convert import ocpp_profiles

    st = store.station(station_id)
    row = store.latest_plan()
    _, clock = store.clock_state()
    if format == "ocpp":
        if row is None:
            return OcppStationOut(station=station_id, plan_version=None, requests=[])
        sched = store.schedule_of(row)
        reqs = ocpp_profiles(sched, station_id, chargers=st["chargers_in_service"], base_step=row.base_step,
                             clock=clock, version=row.version)
        return OcppStationOut.model_validate({"station": station_id, "plan_version": row.version, "requests": reqs})
    steps: list[dict[str, Any]] = []
    if row is not None:
        sched = store.schedule_of(row)
        occ = next((o for o in sched.stations if o.station == station_id), None)
        who: dict[int, list[str]] = {}
        for p in sched.cars:
            for t in p.timeline:
                if t.mode.value == "charging" and t.node == station_id:
                    who.setdefault(t.k, []).append(p.car_id)
        for k in range(sched.horizon):
            steps.append({"step": row.base_step + k, "start": clock.at(row.base_step + k),
                          "charging": occ.charging[k] if occ and k < len(occ.charging) else len(who.get(k, [])),
                          "cars": sorted(who.get(k, []))})
    return StationScheduleOut(station=station_id, chargers=st["chargers"],
                              chargers_in_service=st["chargers_in_service"],
                              plan_version=None if row is None else row.version,
                              base_step=None if row is None else row.base_step, steps=steps)
