"""Plain-text summaries of a Schedule for the terminal (routes, charging slots, costs)."""

from __future__ import annotations

from solver_core.problem import Problem
from solver_core.schedule import COST_TERMS, Schedule


def _clock(problem: Problem, step: int | None) -> str:
    if step is None:
        return "-"
    minutes = problem.start_hour * 60 + step * problem.step_minutes
    return f"{int(minutes // 60) % 24:02d}:{int(minutes % 60):02d}"


def summary(problem: Problem, schedule: Schedule) -> str:
    """A readable multi-line report of a schedule."""
    lines: list[str] = []
    gap = "-" if schedule.gap is None else f"{schedule.gap:.2e}"
    obj = "-" if schedule.objective is None else f"{schedule.objective:.2f}"
    bound = "-" if schedule.bound is None else f"{schedule.bound:.2f}"
    lines.append(f"solver {schedule.solver}: {schedule.status.termination.value}  objective ${obj}  "
                 f"bound ${bound}  gap {gap}  wall {schedule.wall_seconds:.2f} s")
    lines.append(f"horizon {schedule.horizon} x {schedule.step_minutes:g} min from {_clock(problem, 0)}, "
                 f"energy step {schedule.energy_step_kwh:g} kWh")
    lines.append("")
    lines.append(f"{'car':<12} {'route (node@time)':<44} {'arrival':>8} {'kWh left':>8} {'cost $':>8}")
    for plan in schedule.cars:
        route = " > ".join(f"{r.node}@{_clock(problem, r.arrival_step)}" for r in plan.route)
        if plan.final_edge is not None:
            route += f" > on {plan.final_edge[0]}->{plan.final_edge[1]}"
        arrival = _clock(problem, plan.arrival_step) if plan.arrived else "later"
        left = plan.arrival_energy_kwh if plan.arrival_energy_kwh is not None else plan.final_energy_kwh
        lines.append(f"{plan.car_id:<12} {route:<44} {arrival:>8} {left:>8.1f} {plan.cost.total:>8.2f}")
    for u in schedule.unserved:
        lines.append(f"{u.car_id:<12} UNSERVED: {u.reason}")
    lines.append("")
    lines.append(f"{'car':<12} {'station':<10} {'from':>6} {'to':>6} {'kWh':>6} {'elec $':>7}")
    for plan in schedule.cars:
        for s in plan.charging_slots:
            lines.append(f"{plan.car_id:<12} {s.station:<10} {_clock(problem, s.start_step):>6} "
                         f"{_clock(problem, s.end_step):>6} {s.energy_kwh:>6.1f} {s.cost:>7.2f}")
    lines.append("")
    lines.append("cost by term:  " + "  ".join(f"{t} {getattr(schedule.costs, t):.2f}" for t in COST_TERMS))
    lines.append("by stakeholder: " + "  ".join(f"{k} {v:.2f}" for k, v in schedule.costs.by_stakeholder().items())
                 + f"  total {schedule.costs.total:.2f}")
    return "\n".join(lines)
