"""Setpoint guard: nothing non-finite or out of limits ever reaches the autopilot."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rdv_mav.geometry import Vec3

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


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def guard_rate(rates: Vec3, thrust: float, lim: GuardLimits, stats: GuardStats) -> tuple[Vec3, float, int]:
    """Clip body rates and thrust; a NaN/inf anywhere gives the hover setpoint (level rates 0)."""
    if not all(math.isfinite(x) for x in (*rates, thrust)):
        stats.nonfinite += 1
        return (0.0, 0.0, 0.0), lim.hover_thrust, FLAG_NONFINITE
    r = lim.max_rate_radps
    out = (_clip(rates[0], -r, r), _clip(rates[1], -r, r), _clip(rates[2], -r, r))
    t = _clip(thrust, lim.thrust_min, lim.thrust_max)
    if out != tuple(rates) or t != thrust:
        stats.clipped += 1
        return out, t, FLAG_CLIPPED
    return out, t, 0


def guard_torque(torque: Vec3, thrust: float, lim: GuardLimits, stats: GuardStats) -> tuple[Vec3, float, int]:
    if not all(math.isfinite(x) for x in (*torque, thrust)):
        stats.nonfinite += 1
        return (0.0, 0.0, 0.0), lim.hover_thrust, FLAG_NONFINITE
    m = lim.max_torque_Nm
    out = (_clip(torque[0], -m, m), _clip(torque[1], -m, m), _clip(torque[2], -m, m))
    t = _clip(thrust, lim.thrust_min, lim.thrust_max)
    if out != tuple(torque) or t != thrust:
        stats.clipped += 1
        return out, t, FLAG_CLIPPED
    return out, t, 0
