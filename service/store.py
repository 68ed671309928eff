"""The store: every read and write the API and the loop make, in short sync transactions."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import delete, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.convert import Clock, car_plan_view, problem_to_doc, schedule_summary
from service.db import (
    Base,
    CarPlanRow,
    CarRow,
    CarStateRow,
    IdempotencyRow,
    Meta,
    NetworkRow,
    PlanRow,
    StationRow,
    TelemetryRow,
    TickRow,
    make_engine,
    utcnow,
)
from service.errors import ApiError
from service.settings import Settings
from solver_core.costs import CostWeights
from solver_core.errors import ModelError
from solver_core.loaders.json_format import NetworkDoc, schedule_from_json, schedule_to_json
from solver_core.network import Network
from solver_core.problem import Car, CarState, Position, Problem
from solver_core.rhc import Arrival
from solver_core.schedule import Schedule
from solver_core.vehicle import Vehicle

BUNDLED_NETWORK = Path(__file__).resolve().parents[1] / "solver_core" / "data" / "example.json"


def request_hash(body: Any) -> str:
    """SHA-256 of the canonical JSON of a request body (idempotency keys)."""
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


@dataclass
class Snapshot:
    """What one tick plans for: the Problem at `step` and the state rows it was built from."""

    step: int
    problem: Problem
    state_ids: dict[str, int]
    network_version: int
    previous: tuple[int, int, Schedule] | None = None  # (version, base_step, schedule)
    invalid: list[tuple[Car, str]] = field(default_factory=list)  # active cars left out: (car, why)


@dataclass
class Published:
    version: int | None
    tick_id: int
    arrivals: list[Arrival] = field(default_factory=list)
    superseded: bool = False


class Store:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.engine = make_engine(settings.database_url)
        self.session = sessionmaker(self.engine, expire_on_commit=False)
        self._network_cache: tuple[int, Network, dict[str, Any]] | None = None
        self._schedule_cache: tuple[int, Schedule] | None = None

    # --- setup ------------------------------------------------------------------------------------
    def init(self) -> None:
        """Create the tables and, on a fresh store, the clock and the initial network."""
        Base.metadata.create_all(self.engine)
        with self.session.begin() as s:
            if s.get(Meta, "clock") is None:
                if self.settings.clock == "realtime":
                    epoch = datetime.now(UTC).replace(microsecond=0)
                else:
                    today = datetime.now(UTC).replace(hour=0, minute=0, second=0, microsecond=0)
                    epoch = today.replace(hour=int(self.settings.start_hour),
                                          minute=int(round((self.settings.start_hour % 1) * 60)) % 60)
                s.add(Meta(key="clock", value={"epoch": epoch.isoformat(), "step": 0,
                                               "step_minutes": self.settings.step_minutes}))
            if s.scalar(select(func.count()).select_from(NetworkRow)) == 0:
                path = Path(self.settings.network_file) if self.settings.network_file else BUNDLED_NETWORK
                data = json.loads(path.read_text(encoding="utf-8"))
                if isinstance(data, dict) and "network" in data:
                    data = data["network"]
                doc = NetworkDoc.model_validate(data)
                doc.to_network()
                s.add(NetworkRow(doc=doc.model_dump(mode="json")))

    def dispose(self) -> None:
        """Close the engine's connections."""
        self.engine.dispose()

    # --- clock --------------------------------------------------------------------------------------
    def clock_state(self, s: Session | None = None) -> tuple[int, Clock]:
        """(current step, Clock) of the loop."""
        if s is None:
            with self.session() as s2:
                return self.clock_state(s2)
        row = s.get(Meta, "clock")
        assert row is not None
        v = row.value
        return int(v["step"]), Clock(datetime.fromisoformat(v["epoch"]), float(v.get("step_minutes",
                                                                                        self.settings.step_minutes)))

    # --- network ------------------------------------------------------------------------------------
    def network(self, s: Session | None = None) -> tuple[int, Network, dict[str, Any]]:
        """(version, Network with chargers in service applied, document as uploaded)."""
        if s is None:
            with self.session() as s2:
                return self.network(s2)
        row = s.scalars(select(NetworkRow).order_by(NetworkRow.version.desc()).limit(1)).first()
        assert row is not None
        overrides = {r.node_id: r.chargers_in_service for r in s.scalars(select(StationRow))}
        cache = self._network_cache
        key = (row.version, tuple(sorted(overrides.items())))
        if cache is not None and cache[0] == key:  # type: ignore[comparison-overlap]
            return row.version, cache[1], cache[2]
        net = NetworkDoc.model_validate(row.doc).to_network()
        for node_id, n in overrides.items():
            if net.has_node(node_id) and net.nodes[net.node_index(node_id)].station is not None:
                net = net.with_chargers(node_id, n)
        self._network_cache = (key, net, row.doc)  # type: ignore[assignment]
        return row.version, net, row.doc

    def put_network(self, doc: NetworkDoc) -> int:
        """Store a new network version; 409 when an active car's latest state is invalid on it."""
        net = doc.to_network()
        with self.session.begin() as s:
            step, clock = self.clock_state(s)
            cars = [car for car, _ in self._active_cars(s, step)]
            for car in cars:
                try:
                    self._problem(net, (car,), step, clock)
                except ModelError as exc:
                    sub = exc.field.split(".", 1)[1] if exc.field.startswith("cars[") and "." in exc.field \
                        else exc.field
                    raise ApiError(409, "network_in_use", f"active car {car.id!r} cannot stay on the new network: "
                                   f"{sub}: {exc.reason}", field=f"cars[{car.id}].{sub}",
                                   errors=[{"field": f"cars[{car.id}].{sub}", "reason": exc.reason,
                                            "car_id": car.id}]) from None
            row = NetworkRow(doc=doc.model_dump(mode="json"))
            s.add(row)
            s.execute(delete(StationRow))
            s.flush()
            return row.version

    def set_chargers(self, node_id: str, chargers: int) -> dict[str, Any]:
        """Set a station's chargers in service (at most the installed ones); returns the station."""
        _, net, _ = self.network()
        if not net.has_node(node_id) or net.nodes[net.node_index(node_id)].station is None:
            raise ApiError(404, "station_not_found", f"no station at node {node_id!r}", field="station_id")
        installed = self.installed_chargers(node_id)
        if chargers > installed:
            raise ApiError(422, "too_many_chargers", f"the station has {installed} chargers installed",
                           field="chargers_in_service")
        with self.session.begin() as s:
            row = s.get(StationRow, node_id)
            if row is None:
                s.add(StationRow(node_id=node_id, chargers_in_service=chargers))
            else:
                row.chargers_in_service = chargers
                row.updated_at = utcnow()
        return self.station(node_id)

    def installed_chargers(self, node_id: str) -> int:
        """Chargers installed at a node according to the uploaded network document."""
        _, _, doc = self.network()
        for n in doc["nodes"]:
            if n["id"] == node_id and n.get("station"):
                return int(n["station"]["chargers"])
        return 0

    def station(self, node_id: str) -> dict[str, Any]:
        """One station with installed and in-service chargers; 404 when there is none."""
        _, net, _ = self.network()
        if not net.has_node(node_id) or net.nodes[net.node_index(node_id)].station is None:
            raise ApiError(404, "station_not_found", f"no station at node {node_id!r}", field="station_id")
        node = net.nodes[net.node_index(node_id)]
        st = node.station
        assert st is not None
        return {"id": node.id, "name": node.name, "chargers": self.installed_chargers(node_id),
                "chargers_in_service": st.chargers, "power_kw": st.power_kw}

    def stations(self) -> list[dict[str, Any]]:
        """Every station of the current network."""
        _, net, _ = self.network()
        return [self.station(n.id) for n in net.nodes if n.station is not None]

    # --- cars ---------------------------------------------------------------------------------------
    def _latest_state(self, s: Session, car_id: str) -> CarStateRow | None:
        return s.scalars(select(CarStateRow).where(CarStateRow.car_id == car_id)
                         .order_by(CarStateRow.id.desc()).limit(1)).first()

    def idempotent(self, key: str, body_hash: str) -> tuple[int, dict[str, Any]] | None:
        """The stored (status, body) for an Idempotency-Key; 409 when reused with another body."""
        with self.session() as s:
            row = s.get(IdempotencyRow, key)
            if row is None:
                return None
            if row.request_hash != body_hash:
                raise ApiError(409, "idempotency_key_reused",
                               "this Idempotency-Key was used with a different request body", field="Idempotency-Key")
            return row.status_code, row.body

    def create_car(self, car: Car, *, idem: tuple[str, str] | None, build_body: Any) -> tuple[int, dict[str, Any],
                                                                                               bool]:
        """Insert a car and its first state; returns (status, body, replayed)."""
        if idem is not None:
            hit = self.idempotent(*idem)
            if hit is not None:
                return hit[0], hit[1], True
        try:
            with self.session.begin() as s:
                step, clock = self.clock_state(s)
                n_active = s.scalar(select(func.count()).select_from(CarRow).where(CarRow.status == "active")) or 0
                if n_active >= self.settings.max_cars:
                    raise ApiError(409, "too_many_cars", f"the store holds {n_active} active cars (max_cars)")
                if s.get(CarRow, car.id) is not None:
                    raise ApiError(409, "car_exists", f"a car with id {car.id!r} exists", field="id")
                s.add(CarRow(id=car.id, origin=car.origin or car.state.node or "", destination=car.destination,
                             vehicle=_vehicle_dict(car.vehicle), min_arrival_energy_kwh=car.min_arrival_energy_kwh,
                             depart_abs_min=step * self.settings.step_minutes + car.earliest_departure_min,
                             created_step=step))
                s.flush()
                s.add(_state_row(car.id, step, car.state, car.waited_steps, "submitted"))
                body = build_body(car, step, clock)
                if idem is not None:
                    s.add(IdempotencyRow(key=idem[0], request_hash=idem[1], status_code=201, body=body))
            return 201, body, False
        except IntegrityError:
            if idem is not None:  # a concurrent request with the same key won the race
                hit = self.idempotent(*idem)
                if hit is not None:
                    return hit[0], hit[1], True
            raise ApiError(409, "car_exists", f"a car with id {car.id!r} exists", field="id") from None

    def car(self, car_id: str) -> dict[str, Any]:
        """The view of one car; 404 when unknown or deleted."""
        with self.session() as s:
            row = _live_car(s, car_id)
            _, clock = self.clock_state(s)
            return self._car_view(s, row, clock)

    def _car_view(self, s: Session, row: CarRow, clock: Clock) -> dict[str, Any]:
        st = self._latest_state(s, row.id)
        state = None if st is None else {
            "position": st.position, "node": st.node, "edge": None if st.edge_tail is None else [st.edge_tail,
                                                                                                  st.edge_head],
            "progress_km": st.progress_km, "energy_kwh": st.energy_kwh, "waited_steps": st.waited_steps,
            "step": st.step, "at": clock.at(st.step).isoformat(), "source": st.source}
        arrival = None
        if row.status == "arrived" and row.arrived_step is not None:
            arrival = {"step": row.arrived_step, "at": clock.at(row.arrived_step).isoformat(),
                       "energy_kwh": row.arrival_energy_kwh, "node": row.arrival_node,
                       "plan_version": row.arrival_plan_version}
        return {"id": row.id, "origin": row.origin, "destination": row.destination, "status": row.status,
                "vehicle": row.vehicle, "min_arrival_energy_kwh": row.min_arrival_energy_kwh,
                "earliest_departure_step": math.ceil(row.depart_abs_min / self.settings.step_minutes - 1e-9),
                "earliest_departure_at": clock.at(row.depart_abs_min / self.settings.step_minutes).isoformat(),
                "created_at": _iso(row.created_at), "created_step": row.created_step, "state": state,
                "arrival": arrival}

    def cars(self, status: str | None, limit: int, offset: int) -> tuple[int, list[dict[str, Any]]]:
        """(total, page of car views), optionally filtered by status."""
        with self.session() as s:
            q = select(CarRow).where(CarRow.status != "deleted")
            if status:
                q = q.where(CarRow.status == status)
            total = s.scalar(select(func.count()).select_from(q.subquery())) or 0
            rows = s.scalars(q.order_by(CarRow.created_at, CarRow.id).limit(limit).offset(offset)).all()
            _, clock = self.clock_state(s)
            return total, [self._car_view(s, r, clock) for r in rows]

    def delete_car(self, car_id: str) -> None:
        """Mark a car deleted; 404 when unknown."""
        with self.session.begin() as s:
            row = _live_car(s, car_id)
            row.status = "deleted"

    def add_telemetry(self, car_id: str, state: CarState, payload: dict[str, Any]) -> int:
        """Record telemetry as the car's latest state; returns the current step."""
        with self.session.begin() as s:
            row = _live_car(s, car_id)
            if row.status != "active":
                raise ApiError(409, "car_not_active", f"car {car_id!r} is {row.status}", field="car_id")
            step, _ = self.clock_state(s)
            prev = self._latest_state(s, car_id)
            s.add(TelemetryRow(car_id=car_id, step=step, payload=payload))
            if state.position is not Position.ON_EDGE and row.depart_abs_min > step * self.settings.step_minutes \
                    and state.node != row.origin:
                row.depart_abs_min = step * self.settings.step_minutes  # it has left: no longer pending
            if state.position is Position.ON_EDGE:
                row.depart_abs_min = min(row.depart_abs_min, step * self.settings.step_minutes)
            s.add(_state_row(car_id, step, state, prev.waited_steps if prev else 0, "telemetry"))
            return step

    def car_vehicle(self, car_id: str) -> tuple[Vehicle, CarRow]:
        """The car's Vehicle and row; 404 when unknown or deleted."""
        with self.session() as s:
            row = _live_car(s, car_id)
            return Vehicle(**row.vehicle), row

    # --- plans --------------------------------------------------------------------------------------
    def car_plan(self, car_id: str) -> dict[str, Any]:
        """The car's latest plan view (or an awaiting-first-solve placeholder)."""
        with self.session() as s:
            row = _live_car(s, car_id)
            plan = s.scalars(select(CarPlanRow).where(CarPlanRow.car_id == car_id)
                             .order_by(CarPlanRow.version.desc()).limit(1)).first()
            if plan is None:
                step, _ = self.clock_state(s)
                return {"car_id": car_id, "plan_version": None, "base_step": None, "solved_at": None, "stale": False,
                        "status": "awaiting_first_solve", "route": [], "charging_slots": [],
                        "expected_arrival_step": None, "expected_arrival_at": None,
                        "expected_arrival_energy_kwh": None, "final_energy_kwh": None,
                        "arrives_within_horizon": False,
                        "reason": f"submitted at step {step}; planned at the next tick",
                        "cost": None}
            body = dict(plan.body)
            if row.status == "arrived":
                body["status"] = "arrived"
            return body

    def latest_plan(self) -> PlanRow | None:
        """The newest plan row, if any."""
        with self.session() as s:
            return s.scalars(select(PlanRow).order_by(PlanRow.version.desc()).limit(1)).first()

    def latest_version(self) -> int | None:
        """The newest plan version, if any."""
        with self.session() as s:
            return s.scalar(select(func.max(PlanRow.version)))

    def plan(self, version: int) -> PlanRow:
        """The plan row of `version`; 404 when unknown."""
        with self.session() as s:
            row = s.get(PlanRow, version)
            if row is None:
                raise ApiError(404, "plan_not_found", f"no plan version {version}", field="version")
            return row

    def schedule_of(self, row: PlanRow) -> Schedule:
        """The Schedule stored in a plan row (the last one is cached)."""
        cache = self._schedule_cache
        if cache is not None and cache[0] == row.version:
            return cache[1]
        sched = schedule_from_json(row.schedule)
        self._schedule_cache = (row.version, sched)
        return sched

    def ticks(self, limit: int) -> list[TickRow]:
        """The most recent tick rows, newest first."""
        with self.session() as s:
            return list(s.scalars(select(TickRow).order_by(TickRow.id.desc()).limit(limit)))

    def last_good_tick(self) -> TickRow | None:
        """The newest tick that was ok or idle."""
        with self.session() as s:
            return s.scalars(select(TickRow).where(TickRow.status.in_(("ok", "idle")))
                             .order_by(TickRow.id.desc()).limit(1)).first()

    def car_counts(self) -> dict[str, int]:
        """Number of cars by status."""
        with self.session() as s:
            rows = s.execute(select(CarRow.status, func.count()).group_by(CarRow.status)).all()
            return {str(k): int(v) for k, v in rows}

    # --- the loop -----------------------------------------------------------------------------------
    def _active_cars(self, s: Session, step: int) -> list[tuple[Car, int]]:
        """Every active car with a state, as the model sees it at `step`, with its latest state row id."""
        out: list[tuple[Car, int]] = []
        ts = self.settings.step_minutes
        for row in s.scalars(select(CarRow).where(CarRow.status == "active").order_by(CarRow.id)):
            st = self._latest_state(s, row.id)
            if st is None:
                continue
            state = CarState(Position(st.position), st.energy_kwh, node=st.node,
                             edge=None if st.edge_tail is None else (st.edge_tail, str(st.edge_head)),
                             progress_km=st.progress_km)
            dep = 0.0 if state.position is Position.ON_EDGE else max(0.0, row.depart_abs_min - step * ts)
            out.append((Car(row.id, row.destination, state, Vehicle(**row.vehicle), row.origin, dep,
                            row.min_arrival_energy_kwh, st.waited_steps), st.id))
        return out

    def _problem(self, net: Network, cars: tuple[Car, ...], step: int, clock: Clock, horizon: int | None = None,
                 energy_step_kwh: float | None = None, weights: CostWeights | None = None) -> Problem:
        return Problem(net, cars, horizon or self.settings.horizon, self.settings.step_minutes,
                       clock.hour_of_day(step), energy_step_kwh or self.settings.energy_step_kwh,
                       weights or CostWeights())

    def snapshot(self, horizon: int, energy_step_kwh: float, weights: CostWeights | None = None) -> Snapshot:
        """The Problem the next tick plans for; cars invalid on the current network are left out (`invalid`)."""
        with self.session() as s:
            step, clock = self.clock_state(s)
            version, net, _ = self.network(s)
            found = self._active_cars(s, step)
            invalid: list[tuple[Car, str]] = []
            try:
                problem = self._problem(net, tuple(c for c, _ in found), step, clock, horizon, energy_step_kwh,
                                        weights)
            except ModelError:  # find the offending cars one by one; the others are planned
                good: list[tuple[Car, int]] = []
                for car, sid in found:
                    try:
                        self._problem(net, (car,), step, clock, horizon, energy_step_kwh, weights)
                        good.append((car, sid))
                    except ModelError as exc:
                        sub = exc.field.split(".", 1)[1] if "." in exc.field else exc.field
                        invalid.append((car, f"invalid on network version {version}: {sub}: {exc.reason}"))
                found = good
                problem = self._problem(net, tuple(c for c, _ in found), step, clock, horizon, energy_step_kwh,
                                        weights)
            ids = {c.id: sid for c, sid in found}
            prev = s.scalars(select(PlanRow).order_by(PlanRow.version.desc()).limit(1)).first()
            previous = None if prev is None else (prev.version, prev.base_step, self.schedule_of(prev))
            return Snapshot(step, problem, ids, version, previous, invalid)

    def publish(self, snap: Snapshot, schedule: Schedule | None, *, stale: bool, reason: str,
                new_states: dict[str, CarState], waited: dict[str, int], arrivals: list[Arrival],
                started_at: datetime, solve_s: float, status: str, steps: int = 1) -> Published:
        """One transaction: plan version, per-car views, committed states, arrivals, clock, tick row.

        `steps` steps of the plan were committed (the clock moves on by as many). When the network
        was replaced during the solve nothing is committed: the tick is recorded as 'superseded'
        and the same step is planned again on the new network.
        """
        with self.session.begin() as s:
            step, clock = self.clock_state(s)
            if step != snap.step:
                raise RuntimeError(f"clock moved from {snap.step} to {step} during the tick (two loops?)")
            version = None
            now = utcnow()
            current_net = s.scalar(select(func.max(NetworkRow.version)))
            if current_net != snap.network_version:
                tick = TickRow(step=step, started_at=started_at, finished_at=now,
                               duration_s=(now - started_at).total_seconds(), solve_s=solve_s, status="superseded",
                               plan_version=None, n_cars=len(snap.problem.cars), n_arrived=0, gap=None,
                               message=f"network replaced during the tick (version {snap.network_version} -> "
                                       f"{current_net}); nothing committed, re-planned next tick")
                s.add(tick)
                s.flush()
                return Published(None, tick.id, [], superseded=True)
            if schedule is not None:
                summary = schedule_summary(schedule)
                plan = PlanRow(base_step=step, stale=stale, reason=reason, summary=summary,
                               schedule=schedule_to_json(schedule, indent=None),
                               problem=problem_to_doc(snap.problem).model_dump_json(), created_at=now)
                s.add(plan)
                s.flush()
                version = plan.version
                unserved = {u.car_id: u.reason for u in schedule.unserved}
                for car in snap.problem.cars:
                    view = car_plan_view(schedule.plan_of(car.id), car, version=version, base_step=step, clock=clock,
                                         stale=stale, solved_at=now, unserved_reason=unserved.get(car.id))
                    s.add(CarPlanRow(version=version, car_id=car.id, body=view))
                for car, why in snap.invalid:
                    view = car_plan_view(None, car, version=version, base_step=step, clock=clock, stale=stale,
                                         solved_at=now, unserved_reason=why)
                    s.add(CarPlanRow(version=version, car_id=car.id, body=view))
            arrived_ids = {a.car_id for a in arrivals}
            active = {r.id: r for r in s.scalars(select(CarRow).where(CarRow.id.in_(list(snap.state_ids))))}
            latest_ids = {car_id: (st.id if st is not None else None)
                          for car_id in snap.state_ids for st in [self._latest_state(s, car_id)]}
            arrivals = [a for a in arrivals if latest_ids.get(a.car_id) == snap.state_ids[a.car_id]]
            for a in arrivals:
                row = active.get(a.car_id)
                if row is None or row.status != "active":
                    continue
                row.status, row.arrived_step = "arrived", step + a.step
                row.arrival_energy_kwh, row.arrival_node, row.arrival_plan_version = a.energy_kwh, a.node, version
                s.add(CarStateRow(car_id=a.car_id, step=step + a.step, position="at_node", node=a.node,
                                  energy_kwh=a.energy_kwh, waited_steps=0, source="plan"))
            for car_id, state in new_states.items():
                row = active.get(car_id)
                if row is None or row.status != "active" or car_id in arrived_ids:
                    continue
                if latest_ids.get(car_id) != snap.state_ids.get(car_id):
                    continue  # telemetry arrived during the solve: it wins, re-planned next tick
                latest = self._latest_state(s, car_id)
                prev_w = latest.waited_steps if latest else 0
                s.add(_state_row(car_id, step + steps, state, prev_w + waited.get(car_id, 0), "plan"))
            meta = s.get(Meta, "clock")
            assert meta is not None
            meta.value = {**meta.value, "step": step + steps}
            summary_gap = None if schedule is None else schedule.gap
            tick = TickRow(step=step, started_at=started_at, finished_at=now,
                           duration_s=(now - started_at).total_seconds(), solve_s=solve_s, status=status,
                           plan_version=version, n_cars=len(snap.problem.cars), n_arrived=len(arrivals),
                           gap=None if summary_gap is None or not math.isfinite(summary_gap) else summary_gap,
                           message=reason[:2000])
            s.add(tick)
            s.flush()
            if version is not None:
                s.execute(update(PlanRow).where(PlanRow.version == version).values(tick_id=tick.id))
            return Published(version, tick.id, arrivals)


def _iso(t: datetime) -> str:
    if t.tzinfo is None:
        t = t.replace(tzinfo=UTC)
    return t.isoformat()


def _vehicle_dict(v: Vehicle) -> dict[str, Any]:
    import dataclasses

    return dataclasses.asdict(v)


def _state_row(car_id: str, step: int, st: CarState, waited: int, source: str) -> CarStateRow:
    return CarStateRow(car_id=car_id, step=step, position=st.position.value, node=st.node,
                       edge_tail=None if st.edge is None else st.edge[0],
                       edge_head=None if st.edge is None else st.edge[1], progress_km=st.progress_km,
                       energy_kwh=st.energy_kwh, waited_steps=waited, source=source)


def _live_car(s: Session, car_id: str) -> CarRow:
    """The car's row; 404 when unknown or deleted."""
    row = s.get(CarRow, car_id)
    if row is None or row.status == "deleted":
        raise ApiError(404, "car_not_found", f"no car {car_id!r}", field="car_id")
    return row
