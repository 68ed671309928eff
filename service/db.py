"""Tables (SQLAlchemy 2 ORM) and the engine: SQLite file by default, PostgreSQL by URL."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    TypeDecorator,
    create_engine,
    event,
)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timestamp stored in UTC and always read back timezone-aware (SQLite drops the zone)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return None if value is None else value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return value


class Base(DeclarativeBase):
    type_annotation_map: ClassVar[dict[Any, Any]] = {dict[str, Any]: JSON, list[Any]: JSON}


class Meta(Base):
    """Key/value state of the deployment: the simulated clock (`step`, `epoch`)."""

    __tablename__ = "evsched_meta"
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[dict[str, Any]] = mapped_column(JSON)


class NetworkRow(Base):
    __tablename__ = "evsched_network"
    version: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    doc: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class StationRow(Base):
    """Chargers in service at a station (an override of the network's installed count)."""

    __tablename__ = "evsched_station"
    node_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    chargers_in_service: Mapped[int] = mapped_column(Integer)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class CarRow(Base):
    __tablename__ = "evsched_car"
    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    origin: Mapped[str] = mapped_column(String(64))
    destination: Mapped[str] = mapped_column(String(64))
    vehicle: Mapped[dict[str, Any]] = mapped_column(JSON)
    min_arrival_energy_kwh: Mapped[float | None] = mapped_column(Float, nullable=True)
    depart_abs_min: Mapped[float] = mapped_column(Float, default=0.0)  # minutes since simulated step 0
    status: Mapped[str] = mapped_column(String(16), default="active", index=True)  # active|arrived|deleted
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    created_step: Mapped[int] = mapped_column(Integer, default=0)
    arrived_step: Mapped[int | None] = mapped_column(Integer, nullable=True)
    arrival_energy_kwh: Mapped[float | None] = mapped_column(Float, nullable=True)
    arrival_node: Mapped[str | None] = mapped_column(String(64), nullable=True)
    arrival_plan_version: Mapped[int | None] = mapped_column(Integer, nullable=True)


class CarStateRow(Base):
    """Each car's state history; the latest row (highest id) is the current state."""

    __tablename__ = "evsched_car_state"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    car_id: Mapped[str] = mapped_column(ForeignKey("evsched_car.id", ondelete="CASCADE"))
    step: Mapped[int] = mapped_column(Integer)
    position: Mapped[str] = mapped_column(String(16))
    node: Mapped[str | None] = mapped_column(String(64), nullable=True)
    edge_tail: Mapped[str | None] = mapped_column(String(64), nullable=True)
    edge_head: Mapped[str | None] = mapped_column(String(64), nullable=True)
    progress_km: Mapped[float] = mapped_column(Float, default=0.0)
    energy_kwh: Mapped[float] = mapped_column(Float)
    waited_steps: Mapped[int] = mapped_column(Integer, default=0)
    source: Mapped[str] = mapped_column(String(16))  # submitted|plan|telemetry
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    __table_args__ = (Index("ix_evsched_car_state_car", "car_id", "id"),)


class TelemetryRow(Base):
    __tablename__ = "evsched_telemetry"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    car_id: Mapped[str] = mapped_column(ForeignKey("evsched_car.id", ondelete="CASCADE"), index=True)
    step: Mapped[int] = mapped_column(Integer)
    payload: Mapped[dict[str, Any]] = mapped_column(JSON)
    received_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class PlanRow(Base):
    """A published plan version: the solver's Schedule (JSON) and the Problem it answers."""

    __tablename__ = "evsched_plan"
    version: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    tick_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    base_step: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    stale: Mapped[bool] = mapped_column(Boolean, default=False)
    reason: Mapped[str] = mapped_column(Text, default="")
    summary: Mapped[dict[str, Any]] = mapped_column(JSON)
    schedule: Mapped[str] = mapped_column(Text)
    problem: Mapped[str] = mapped_column(Text)


class CarPlanRow(Base):
    """One car's view of a plan version (what GET /v1/cars/{id}/plan returns)."""

    __tablename__ = "evsched_car_plan"
    version: Mapped[int] = mapped_column(ForeignKey("evsched_plan.version", ondelete="CASCADE"), primary_key=True)
    car_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    body: Mapped[dict[str, Any]] = mapped_column(JSON)
    __table_args__ = (Index("ix_evsched_car_plan_car", "car_id", "version"),)


class TickRow(Base):
    __tablename__ = "evsched_tick"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    step: Mapped[int] = mapped_column(Integer)
    started_at: Mapped[datetime] = mapped_column(UTCDateTime())
    finished_at: Mapped[datetime] = mapped_column(UTCDateTime())
    duration_s: Mapped[float] = mapped_column(Float)
    solve_s: Mapped[float] = mapped_column(Float, default=0.0)
    status: Mapped[str] = mapped_column(String(16))  # ok|stale|idle|superseded
    plan_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    n_cars: Mapped[int] = mapped_column(Integer, default=0)
    n_arrived: Mapped[int] = mapped_column(Integer, default=0)
    gap: Mapped[float | None] = mapped_column(Float, nullable=True)
    message: Mapped[str] = mapped_column(Text, default="")


class IdempotencyRow(Base):
    __tablename__ = "evsched_idempotency"
    key: Mapped[str] = mapped_column(String(255), primary_key=True)
    request_hash: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int] = mapped_column(Integer)
    body: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


def make_engine(url: str) -> Engine:
    """An engine for `url`; SQLite gets WAL, a busy timeout and foreign keys."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: Any, _rec: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20)
