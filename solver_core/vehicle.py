"""The vehicle: battery, CC-CV charging curve, consumption and battery degradation."""

from __future__ import annotations

import math
from dataclasses import dataclass

from solver_core.errors import ModelError


@dataclass(frozen=True)
class Vehicle:
    """A battery EV.

    Charging curve (paper eq. P(E)): P(E) = min(P_max, m - n*E), with P_max the lower of the car's
    and the charger's power. m and n are fixed per vehicle by three readable numbers: the car's
    own `max_power_kw`, the state of charge `cv_knee_fraction` where constant voltage starts (at the
    car's own P_max) and the power `cv_end_power_kw` left when the battery is full.
    Degradation (paper eq. C_degrade): (a*P^2 + b*P + c) $ per hour of charging at power P kW.
    """

    capacity_kwh: float = 75.0
    reserve_fraction: float = 0.10
    max_power_kw: float = 150.0
    cv_knee_fraction: float = 0.80
    cv_end_power_kw: float = 20.0
    consumption_kwh_per_km: float = 0.18
    degradation_a: float = 2.0e-4
    degradation_b: float = 2.0e-3
    degradation_c: float = 0.05

    def __post_init__(self) -> None:
        positive = ("capacity_kwh", "max_power_kw", "consumption_kwh_per_km", "cv_end_power_kw")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ModelError(f"vehicle.{name}", "must be a finite number > 0")
        if not 0 <= self.reserve_fraction < 1:
            raise ModelError("vehicle.reserve_fraction", "must be in [0, 1)")
        if not 0 < self.cv_knee_fraction < 1:
            raise ModelError("vehicle.cv_knee_fraction", "must be in (0, 1)")
        if self.cv_end_power_kw > self.max_power_kw:
            raise ModelError("vehicle.cv_end_power_kw", "must not exceed max_power_kw")
        for name in ("degradation_a", "degradation_b", "degradation_c"):
            if getattr(self, name) < 0:
                raise ModelError(f"vehicle.{name}", "must be >= 0")

    @property
    def reserve_kwh(self) -> float:
        """E_min: the energy that must stay in the battery at every step."""
        return self.reserve_fraction * self.capacity_kwh

    @property
    def knee_kwh(self) -> float:
        """E_c for the car's own maximum power."""
        return self.cv_knee_fraction * self.capacity_kwh

    @property
    def cv_n(self) -> float:
        """n of P = m - n*E, in 1/h."""
        return (self.max_power_kw - self.cv_end_power_kw) / (self.capacity_kwh - self.knee_kwh)

    @property
    def cv_m(self) -> float:
        """m of P = m - n*E, in kW (continuity at the knee: m - n*E_c = P_max)."""
        return self.max_power_kw + self.cv_n * self.knee_kwh

    def p_max(self, charger_kw: float) -> float:
        """Constant-current power at a charger of `charger_kw`."""
        return min(self.max_power_kw, charger_kw)

    def charge_power(self, energy_kwh: float, charger_kw: float) -> float:
        """P(E) = min(P_max, m - n*E) in kW (never below 0)."""
        return max(0.0, min(self.p_max(charger_kw), self.cv_m - self.cv_n * energy_kwh))

    def knee_at(self, charger_kw: float) -> float:
        """E_c where m - n*E_c equals P_max at this charger."""
        return (self.cv_m - self.p_max(charger_kw)) / self.cv_n

    def charge_hours(self, e_from: float, e_to: float, charger_kw: float) -> float:
        """Closed-form time to charge from e_from to e_to kWh (paper eq. charge_cost), hours."""
        if e_to <= e_from:
            return 0.0
        p, m, n = self.p_max(charger_kw), self.cv_m, self.cv_n
        ec = self.knee_at(charger_kw)
        if m - n * e_to <= 0:
            return math.inf
        if e_from < ec:
            if e_to <= ec:
                return (e_to - e_from) / p
            return (ec - e_from) / p + math.log((m - n * ec) / (m - n * e_to)) / n
        return math.log((m - n * e_from) / (m - n * e_to)) / n

    def degradation_per_hour(self, power_kw: float) -> float:
        """Battery wear in $ per hour of charging at `power_kw`."""
        if power_kw <= 0:
            return 0.0
        return self.degradation_a * power_kw**2 + self.degradation_b * power_kw + self.degradation_c
