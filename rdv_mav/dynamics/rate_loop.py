"""An idealised inner body-rate loop (what an autopilot's rate controller does).

``τ = J k (ω_cmd - ω) + ω × J ω`` gives first-order rate tracking ``ω̇ = k (ω_cmd - ω)`` with time
constant ``1/k``. Used by the in-process simulator in rate mode and by the SITL's autopilot.
"""

from __future__ import annotations

from collections.abc import Sequence

from rdv_mav.geometry import Vec3


def rate_loop_torque(J: Sequence[float], k_per_s: float, omega_cmd: Vec3, omega: Vec3) -> Vec3:
    """Torque (N·m, body) for inertia ``J`` (row-major 3x3), gain ``k`` (1/s), rates in rad/s."""
    e0 = k_per_s * (omega_cmd[0] - omega[0])
    e1 = k_per_s * (omega_cmd[1] - omega[1])
    e2 = k_per_s * (omega_cmd[2] - omega[2])
    w0, w1, w2 = omega
    Jw0 = J[0] * w0 + J[1] * w1 + J[2] * w2
    Jw1 = J[3] * w0 + J[4] * w1 + J[5] * w2
    Jw2 = J[6] * w0 + J[7] * w1 + J[8] * w2
    return (
        J[0] * e0 + J[1] * e1 + J[2] * e2 + w1 * Jw2 - w2 * Jw1,
        J[3] * e0 + J[4] * e1 + J[5] * e2 + w2 * Jw0 - w0 * Jw2,
        J[6] * e0 + J[7] * e1 + J[8] * e2 + w0 * Jw1 - w1 * Jw0,
    )
