"""Cost weights: the one place where every default price of the aggregate objective lives.

All costs are in dollars. Per-step terms use the step length Ts in hours.

| weight | default | meaning |
|---|---|---|
| value_of_time_driving | 20 $/h | driver's time while driving |
| value_of_time_charging | 20 $/h | driver's time while plugged in |
| waiting_quadratic | 0.10 $/step^2 | w_wait * W_c^2 per car, W_c its waiting steps (paper: quadratic) |
| congestion_quadratic | 0.05 $/(car.step)^2 | w_cong * (cars on edge at step)^2, per edge and step |
| station_deviation | 0.10 $/(car.step) | C_bar * abs(U - rho*chargers), per station and step |
| preferred_utilisation | 0.5 | rho, the station operators' preferred share of plugs in use |

Electricity is priced by each station's time-of-use table; battery degradation by the vehicle's
a, b, c. Both are per kWh / per charging hour and need no weight here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from solver_core.errors import ModelError


@dataclass(frozen=True)
class CostWeights:
    """Weights of the aggregate objective (see the module docstring for units and defaults)."""

    value_of_time_driving: float = 20.0
    value_of_time_charging: float = 20.0
    waiting_quadratic: float = 0.10
    congestion_quadratic: float = 0.05
    station_deviation: float = 0.10
    preferred_utilisation: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ModelError(f"weights.{f.name}", "must be a finite number >= 0")
        if self.preferred_utilisation > 1:
            raise ModelError("weights.preferred_utilisation", "must be in [0, 1]")


#: Which stakeholder bears each cost term (for the per-stakeholder breakdown).
STAKEHOLDER_OF_TERM: dict[str, str] = {
    "driving": "drivers",
    "congestion": "drivers",
    "charging_time": "drivers",
    "waiting": "drivers",
    "degradation": "drivers",
    "terminal": "drivers",
    "station": "operators",
    "electricity": "utility",
}
