"""Setpoint guard: nothing non-finite or out of limits ever reaches the autopilot."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rdv_mav.control.demand import DemandBounds, DemandLimits, DemandPeaks
from rdv_mav.geometry import Vec3

if TYPE_CHECKING:
    from rdv_mav.config import Scenario

FLAG_SENT, FLAG_NONFINITE, FLAG_CLIPPED, FLAG_OFFBOARD = 1, 2, 4, 8


@dataclass(frozen=True)
class GuardLimits:
    max_rate_radps: float
    thrust_min: float
    thrust_max: float
    max_torque_Nm: float
    hover_thrust: float  # normalised; the safe setpoint


@dataclass
class GuardStats:
    nonfinite: int = 0
    clipped: int = 0
    # what the law asked for before the guard clipped it, against the vehicle's [limits] (opt-in, D75)
    demand: DemandPeaks | None = None
    demand_limits: DemandLimits | None = None
    demand_bounds: DemandBounds | None = None

    @classmethod
    def for_scenario(cls, sc: Scenario, vehicle: int) -> GuardStats:
        """Stats for 1-based ``vehicle``; demand peaks recorded only when the scenario has ``[limits]``."""
        if sc.limits is None:  # [limits] as parse_scenario kept it (D84)
            return cls()
        return cls(demand=DemandPeaks(), demand_limits=sc.limits, demand_bounds=sc.demand_bounds[vehicle - 1])

    def demand_report(self) -> dict | None:
        return self.demand.report(self.demand_limits, self.demand_bounds) if self.demand is not None else None


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _guard(v: Vec3, bound: float, thrust: float, lim: GuardLimits, stats: GuardStats) -> tuple[Vec3, float, int]:
    """Clip each component of ``v`` to ±``bound`` and thrust to the limits; a NaN/inf anywhere gives
    the hover setpoint (zero vector, hover thrust)."""
    if not all(math.isfinite(x) for x in (*v, thrust)):
        stats.nonfinite += 1
        return (0.0, 0.0, 0.0), lim.hover_thrust, FLAG_NONFINITE
    out = (_clip(v[0], -bound, bound), _clip(v[1], -bound, bound), _clip(v[2], -bound, bound))
    t = _clip(thrust, lim.thrust_min, lim.thrust_max)
    if out != tuple(v) or t != thrust:
        stats.clipped += 1
        return out, t, FLAG_CLIPPED
    return out, t, 0


def guard_rate(rates: Vec3, thrust: float, lim: GuardLimits, stats: GuardStats) -> tuple[Vec3, float, int]:
    """Body rates (rad/s) and normalised thrust for SET_ATTITUDE_TARGET."""
    return _guard(rates, lim.max_rate_radps, thrust, lim, stats)


def guard_torque(torque: Vec3, thrust: float, lim: GuardLimits, stats: GuardStats) -> tuple[Vec3, float, int]:
    """Body torque (N·m) and normalised thrust for SET_ACTUATOR_CONTROL_TARGET."""
    return _guard(torque, lim.max_torque_Nm, thrust, lim, stats)
