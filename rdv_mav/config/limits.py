"""``[limits]``: the vehicle's rate, thrust and tilt limits, and the gains checked against them (D75).

Optional; without it nothing is checked and the summaries report the demand with no limits. With
it, the a-priori bounds of eq. 7 (rdv_mav/control/demand.py) must lie inside the limits for every
vehicle, or the file is refused naming the vehicle, the bound and the fix: the demanded thrust
``(α ± r)/max_thrust_N`` inside ``[thrust_min, thrust_max]`` and the demanded tilt ``asin(r/α)``
at most ``max_tilt_deg``. The body-rate limit has no state-free bound; it is reported against.
"""

from __future__ import annotations

from typing import Any

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.reader import Table
from rdv_mav.control.demand import DemandBounds, DemandLimits, demand_bounds

MAVLINK_MAX_VEHICLES = 255  # MAVLink system ids are 1..255: the limit of sitl, bridge and swarm
MAX_VEHICLES = 2000  # in-process (simulate, montecarlo): Scenario.weights is a dense N x N table (2000: 13 s, 280 MB)


def parse_limits(t: Table) -> DemandLimits | None:
    """Read the ``[limits]`` table (``None`` when absent)."""
    if not t.data:
        return None
    rate = t.vector("max_rate_radps", 3, None) if t.has("max_rate_radps") else None
    if rate is not None and not all(r > 0.0 for r in rate):
        raise t.fail("max_rate_radps", list(rate), "entries must be > 0 (roll, pitch, yaw rad/s)")
    lo = t.number("thrust_min", 0.0, ge=0.0)
    hi = t.number("thrust_max", 1.0, gt=0.0)
    if not (lo < hi <= 1.0):
        raise t.fail("thrust_max", hi, f"needs thrust_min = {lo:g} < thrust_max <= 1 (normalised thrust)")
    tilt = t.number("max_tilt_deg", None, gt=0.0, lt=90.0) if t.has("max_tilt_deg") else None
    t.done()
    return DemandLimits(rate, lo, hi, tilt)  # type: ignore[arg-type]


def vehicle_bounds(weights: Any, alpha_N: float, b: float, max_thrust_N: float, drift_gain_N: float,
                   anchor_gain_N: float = 0.0) -> list[DemandBounds]:  # fmt: skip
    """Each vehicle's a-priori bounds (``weights`` the dense ``a_ij`` table). The ABSOLUTE anchor's
    virtual leader (``anchor_gain_N`` = a_L, 0 when off) is one more neighbour of every vehicle (D73)."""
    return [demand_bounds(sum(row) + anchor_gain_N, b, alpha_N, max_thrust_N, drift_gain_N) for row in weights]


def check_limits(limits: DemandLimits | None, bounds: list[DemandBounds], origin: str) -> None:
    """Refuse gains whose a-priori thrust or tilt bound leaves the limits."""
    if limits is None:
        return
    for i, bd in enumerate(bounds):
        if bd.thrust_max > limits.thrust_max or bd.thrust_min < limits.thrust_min:
            raise ConfigError(
                f"{origin}: limits.thrust_max = {limits.thrust_max:g}, thrust_min = {limits.thrust_min:g}: vehicle {i + 1}'s "
                f"gains can demand thrust {bd.thrust_min:.3g}..{bd.thrust_max:.3g} of vehicle.max_thrust_N "
                "((alpha_w_N ± Σ_j a_ij (1 + 1/b)) / max_thrust_N; lower the graph weights)"
            )
        if limits.max_tilt_deg is not None and bd.tilt_max_deg > limits.max_tilt_deg:
            raise ConfigError(
                f"{origin}: limits.max_tilt_deg = {limits.max_tilt_deg:g}: vehicle {i + 1}'s gains can demand a tilt of "
                f"{bd.tilt_max_deg:.3g} deg (asin(Σ_j a_ij (1 + 1/b) / alpha_w_N); lower the graph weights)"
            )

