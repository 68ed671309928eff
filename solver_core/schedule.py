"""The result every solver returns: per-car timelines, routes, charging slots, station occupancy,
costs and a solver status shaped like linopy's SolverStatus / TerminationCondition."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from solver_core.costs import STAKEHOLDER_OF_TERM


class Mode(str, Enum):
    """What a car does during one step."""

    PENDING = "pending"  # before its earliest departure; costs nothing
    DRIVING = "driving"
    CHARGING = "charging"
    WAITING = "waiting"
    ARRIVED = "arrived"  # absorbing, free


class SolverStatus(str, Enum):
    """Coarse outcome of a solve (linopy's SolverStatus)."""

    OK = "ok"
    WARNING = "warning"
    ERROR = "error"


class TerminationCondition(str, Enum):
    """Why the solver stopped (linopy's TerminationCondition)."""

    OPTIMAL = "optimal"
    TARGET_GAP = "target_gap"  # stopped at the caller's target gap: certified within it of the optimum
    FEASIBLE = "feasible"  # a valid plan from a heuristic that claims no bound (the selfish baseline)
    TIME_LIMIT = "time_limit"
    ITERATION_LIMIT = "iteration_limit"  # stopped inside its budget: iterations at their cap, search done
    INFEASIBLE = "infeasible"
    NO_SOLUTION = "no_solution"
    ERROR = "error"


#: The status each termination condition implies.
STATUS_OF_TERMINATION: dict[TerminationCondition, SolverStatus] = {
    TerminationCondition.OPTIMAL: SolverStatus.OK,
    TerminationCondition.TARGET_GAP: SolverStatus.OK,
    TerminationCondition.FEASIBLE: SolverStatus.OK,
    TerminationCondition.TIME_LIMIT: SolverStatus.WARNING,
    TerminationCondition.ITERATION_LIMIT: SolverStatus.WARNING,
    TerminationCondition.INFEASIBLE: SolverStatus.WARNING,
    TerminationCondition.NO_SOLUTION: SolverStatus.ERROR,
    TerminationCondition.ERROR: SolverStatus.ERROR,
}


@dataclass(frozen=True)
class Status:
    """Solver status plus termination condition; `is_ok` when a usable plan is present."""

    termination: TerminationCondition
    message: str = ""

    @property
    def status(self) -> SolverStatus:
        return STATUS_OF_TERMINATION[self.termination]

    @property
    def is_ok(self) -> bool:
        return self.termination in (TerminationCondition.OPTIMAL, TerminationCondition.TARGET_GAP,
                                    TerminationCondition.FEASIBLE, TerminationCondition.TIME_LIMIT,
                                    TerminationCondition.ITERATION_LIMIT)


COST_TERMS: tuple[str, ...] = (
    "driving", "congestion", "charging_time", "waiting", "degradation", "electricity", "station", "terminal",
)


@dataclass
class CostBreakdown:
    """Aggregate cost by term, in dollars. `terminal` is the cost-to-go of unfinished trips."""

    driving: float = 0.0
    congestion: float = 0.0
    charging_time: float = 0.0
    waiting: float = 0.0
    degradation: float = 0.0
    electricity: float = 0.0
    station: float = 0.0
    terminal: float = 0.0

    @property
    def total(self) -> float:
        return sum(getattr(self, t) for t in COST_TERMS)

    def by_stakeholder(self) -> dict[str, float]:
        """Totals for drivers, station operators and the utility."""
        out: dict[str, float] = {}
        for term in COST_TERMS:
            who = STAKEHOLDER_OF_TERM[term]
            out[who] = out.get(who, 0.0) + getattr(self, term)
        return out

    def add(self, other: CostBreakdown) -> None:
        for t in COST_TERMS:
            setattr(self, t, getattr(self, t) + getattr(other, t))


# Not frozen (read it as a value, do not change it): a frozen one took 4.0 against 1.05 us to make, and
# a schedule makes one per car and step (at 917 Irish cars its assembly took 363 against 218-238 ms in
# the solve's finish, and the time kept for that finish is three times a timed sample of it).
@dataclass(slots=True)
class TimelineStep:
    """Step k of a car's plan: the mode during [k, k+1), where it is, energy at the start of k.

    On an edge, `energy_kwh` is interpolated linearly between departure and arrival (display only:
    the model books an edge's consumption on arrival), `progress_km` is the distance done (epsilon).
    """

    k: int
    mode: Mode
    node: str | None = None
    edge: tuple[str, str] | None = None
    energy_kwh: float = 0.0
    charge_kwh: float = 0.0
    progress_km: float = 0.0
    trip_km: float = 0.0


@dataclass(frozen=True)
class RouteStop:
    """A node the car reaches (or starts at), with the step it gets there and leaves."""

    node: str
    arrival_step: int
    departure_step: int | None
    energy_kwh: float


@dataclass(frozen=True)
class ChargingSlot:
    """Consecutive charging steps at one station: steps [start_step, end_step)."""

    station: str
    start_step: int
    end_step: int
    energy_kwh: float
    cost: float


@dataclass
class CarPlan:
    """One car's plan over the horizon and what it costs."""

    car_id: str
    timeline: list[TimelineStep]
    final_energy_kwh: float
    route: list[RouteStop]
    charging_slots: list[ChargingSlot]
    arrived: bool
    arrival_step: int | None
    arrival_energy_kwh: float | None
    cost: CostBreakdown
    final_node: str | None = None
    final_edge: tuple[str, str] | None = None
    final_remaining_steps: int = 0


@dataclass(frozen=True)
class UnservedCar:
    """A car no plan exists for, with the reason (infeasibility is data, not an error)."""

    car_id: str
    reason: str


@dataclass(frozen=True)
class StationOccupancy:
    """Cars charging at a station during each step."""

    station: str
    chargers: int
    charging: list[int]


@dataclass
class Schedule:
    """A solver's answer for one Problem."""

    solver: str
    status: Status
    objective: float | None
    bound: float | None
    gap: float | None
    wall_seconds: float
    horizon: int
    step_minutes: float
    energy_step_kwh: float
    cars: list[CarPlan] = field(default_factory=list)
    unserved: list[UnservedCar] = field(default_factory=list)
    stations: list[StationOccupancy] = field(default_factory=list)
    costs: CostBreakdown = field(default_factory=CostBreakdown)
    notes: list[str] = field(default_factory=list)

    def plan_of(self, car_id: str) -> CarPlan | None:
        for p in self.cars:
            if p.car_id == car_id:
                return p
        return None


def relative_gap(objective: float | None, bound: float | None) -> float | None:
    """|objective - bound| / max(1, |objective|), the gap convention of every solver here."""
    if objective is None or bound is None:
        return None
    return max(0.0, objective - bound) / max(1.0, abs(objective))
