"""What the law asks of the vehicle: peak demanded body rate, thrust and tilt, and their a-priori bounds.

Eq. 7 gives ``T_d = α w + Σ_j a_ij (σ(x_ij) + σ(v_ij)/b)`` (``- a_0 σ(R^T v)/b`` with the opt-in
drift removal) with ``‖σ‖ < 1``, so whatever the states::

    ‖T_d - α w‖ < r := Σ_j a_ij (1 + 1/b) + a_0/b

which bounds the demanded thrust to ``α - r < u < α + r`` and the demanded tilt (the angle between
``T_d`` and the up direction ``w``) to ``asin(r/α)`` (class CC's gain condition ``2 Σ_j a_ij + a_0 <
α`` keeps ``r < α``). The body rate ``ω_cmd = ω_ref + k e3×q̃`` has no state-free bound: ``ω_ref``
grows with the relative speeds. :class:`DemandPeaks` records what a run actually asked for;
docs/vehicles.md derives the gains of the real-vehicle configs from these bounds (D75).

Pure: no clock, no I/O. The bridge (its guard stats), the in-process simulator and the swarm
summary share it, so the three report the same fields.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from rdv_mav.geometry import Vec3


@dataclass(frozen=True)
class DemandLimits:
    """The vehicle's limits the demand is reported against (``[limits]``, docs/vehicles.md).

    ``max_rate_radps`` is per body axis (roll, pitch, yaw; PX4 MC_ROLLRATE_MAX, MC_PITCHRATE_MAX,
    MC_YAWRATE_MAX), ``thrust_min``/``thrust_max`` normalised (the setpoint's 0..1),
    ``max_tilt_deg`` the tilt from level (PX4 MPC_TILTMAX_AIR). ``None``: no limit known."""

    max_rate_radps: tuple[float, float, float] | None = None
    thrust_min: float = 0.0
    thrust_max: float = 1.0
    max_tilt_deg: float | None = None


@dataclass(frozen=True)
class DemandBounds:
    """A-priori bounds of one vehicle's demand, from its gains alone (module docstring)."""

    thrust_min: float  # normalised by the thrust the normalisation assumes (vehicle.max_thrust_N)
    thrust_max: float
    tilt_max_deg: float


def demand_bounds(weight_sum_N: float, b: float, alpha_N: float, max_thrust_N: float, drift_gain_N: float = 0.0) -> DemandBounds:
    """``(α ∓ r)/T_max`` and ``asin(r/α)`` with ``r = Σ_j a_ij (1 + 1/b) + a_0/b``."""
    r = weight_sum_N * (1.0 + 1.0 / b) + drift_gain_N / b
    tilt = 90.0 if r >= alpha_N else math.degrees(math.asin(r / alpha_N))
    return DemandBounds(max(0.0, alpha_N - r) / max_thrust_N, (alpha_N + r) / max_thrust_N, tilt)


def demanded_tilt_rad(T_d: Vec3, up_body: Vec3) -> float:
    """Angle between the desired thrust vector ``T_d`` and the up direction (both body frame)."""
    n = math.sqrt(T_d[0] * T_d[0] + T_d[1] * T_d[1] + T_d[2] * T_d[2])
    if not n > 0.0:
        return 0.0
    c = (T_d[0] * up_body[0] + T_d[1] * up_body[1] + T_d[2] * up_body[2]) / n
    return math.acos(1.0 if c > 1.0 else -1.0 if c < -1.0 else c)


class DemandPeaks:
    """Running peaks of one vehicle's demand: ``|ω_cmd|`` per axis, thrust (normalised, before any
    clipping) and demanded tilt. Non-finite samples are counted, never folded into a peak."""

    __slots__ = ("rate", "thrust_hi", "thrust_lo", "tilt", "samples", "nonfinite")

    def __init__(self) -> None:
        self.rate: list[float] | None = None  # None: no body-rate demand seen (torque mode)
        self.thrust_hi = -math.inf
        self.thrust_lo = math.inf
        self.tilt = 0.0
        self.samples = 0
        self.nonfinite = 0

    def update(self, rates: Vec3 | None, thrust: float, T_d: Vec3, up_body: Vec3) -> None:
        """One tick: ``rates`` the demanded body rates (rad/s, FRD; None in torque mode), ``thrust``
        the demanded normalised thrust, ``T_d`` and ``up_body`` from the controller's input/output."""
        vals = (thrust, *T_d) if rates is None else (thrust, *T_d, *rates)
        if not all(math.isfinite(v) for v in vals):
            self.nonfinite += 1
            return
        self.samples += 1
        if rates is not None:
            r = self.rate
            if r is None:
                r = self.rate = [0.0, 0.0, 0.0]
            for k in range(3):
                a = abs(rates[k])
                if a > r[k]:
                    r[k] = a
        if thrust > self.thrust_hi:
            self.thrust_hi = thrust
        if thrust < self.thrust_lo:
            self.thrust_lo = thrust
        t = demanded_tilt_rad(T_d, up_body)
        if t > self.tilt:
            self.tilt = t

    def report(self, limits: DemandLimits | None = None, bounds: DemandBounds | None = None) -> dict:
        """The summary.json ``demand`` block (docs/outputs.md)."""
        return demand_report(
            self.rate, self.thrust_lo, self.thrust_hi, math.degrees(self.tilt), self.samples, self.nonfinite, limits, bounds
        )


def demand_report(rate: Sequence[float] | None, thrust_lo: float, thrust_hi: float, tilt_deg: float, samples: int,
                  nonfinite: int, limits: DemandLimits | None, bounds: DemandBounds | None) -> dict:  # fmt: skip
    lim = limits or DemandLimits()
    have = samples > 0
    rate_lim = list(lim.max_rate_radps) if lim.max_rate_radps is not None else None
    rate_ok = None if rate is None or rate_lim is None else all(p <= m for p, m in zip(rate, rate_lim))
    th_lo = thrust_lo if have else None
    th_hi = thrust_hi if have else None
    th_ok = (lim.thrust_min <= thrust_lo and thrust_hi <= lim.thrust_max) if have else None
    tilt_ok = None if lim.max_tilt_deg is None or not have else tilt_deg <= lim.max_tilt_deg
    oks = [x for x in (rate_ok, th_ok, tilt_ok) if x is not None]
    return {
        "samples": samples,
        "nonfinite": nonfinite,
        "body_rate_radps": {"peak": list(rate) if rate is not None else None, "limit": rate_lim, "within": rate_ok},
        "thrust_normalised": {"peak_min": th_lo, "peak_max": th_hi, "limit": [lim.thrust_min, lim.thrust_max],
                              "bound": [bounds.thrust_min, bounds.thrust_max] if bounds else None, "within": th_ok},
        "tilt_deg": {"peak": tilt_deg if have else None, "limit": lim.max_tilt_deg,
                     "bound": bounds.tilt_max_deg if bounds else None, "within": tilt_ok},
        "within_limits": all(oks) if oks else None,
    }  # fmt: skip


def merge_reports(reports: Iterable[dict | None], limits: DemandLimits | None = None) -> dict | None:
    """The group's peaks from per-vehicle ``demand`` blocks (the swarm summary, the simulator): the
    largest peak of each quantity, the widest thrust range, the loosest a-priori bound."""
    reps = [r for r in reports if r and r.get("samples")]
    if not reps:
        return None
    rates = [r["body_rate_radps"]["peak"] for r in reps if r["body_rate_radps"]["peak"] is not None]
    rate = [max(p[k] for p in rates) for k in range(3)] if rates else None
    lo = min(r["thrust_normalised"]["peak_min"] for r in reps)
    hi = max(r["thrust_normalised"]["peak_max"] for r in reps)
    tilt = max(r["tilt_deg"]["peak"] for r in reps)
    tb = [r["thrust_normalised"]["bound"] for r in reps if r["thrust_normalised"]["bound"]]
    gb = [r["tilt_deg"]["bound"] for r in reps if r["tilt_deg"]["bound"] is not None]
    bounds = DemandBounds(min(b[0] for b in tb), max(b[1] for b in tb), max(gb)) if tb and gb else None
    if limits is None:
        first = reps[0]
        rl = first["body_rate_radps"]["limit"]
        limits = DemandLimits(tuple(rl) if rl else None, *first["thrust_normalised"]["limit"], first["tilt_deg"]["limit"])  # type: ignore[arg-type]
    out = demand_report(rate, lo, hi, tilt, sum(r["samples"] for r in reps), sum(r["nonfinite"] for r in reps), limits, bounds)
    out["vehicles"] = len(reps)
    return out
