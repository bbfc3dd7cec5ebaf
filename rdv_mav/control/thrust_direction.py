"""Class TDC: thrust-direction stabilisers (Definition 5) and the rate-level law.

A TDC law ``τ_d(Γ, ω)`` makes ``(Γ, ω) = (e3, 0)`` an almost-globally asymptotically stable
equilibrium of ``Γ̇ = Γ × ω``, ``J ω̇ = τ_d - ω × J ω`` (eq. 4). Both torque laws here share
the Lyapunov function ``V = k_q (1 - e3·Γ) + ½ ωᵀ J ω``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rdv_mav.control.errors import ClassConditionError
from rdv_mav.control.errors import symmetric_pd as _symmetric_pd
from rdv_mav.geometry import Vec3


class PaperTDC:
    """Eq. 8: ``τ_d(Γ, ω) = k_q (e3 × Γ) - K_ω ω`` with ``k_q > 0``, ``K_ω`` symmetric positive definite."""

    name = "paper"

    def __init__(self, k_q: float, K_omega: Sequence[float] | Sequence[Sequence[float]]) -> None:
        if not (math.isfinite(k_q) and k_q > 0.0):
            raise ClassConditionError(f"thrust direction: k_q = {k_q}: class TDC needs k_q > 0")
        self.k_q = float(k_q)
        self.K_omega = _symmetric_pd("thrust direction: K_omega", K_omega)

    def torque(self, G: Vec3, w: Vec3) -> Vec3:
        K = self.K_omega
        kq = self.k_q
        # e3 × Γ = (-Γ_y, Γ_x, 0)
        return (
            -kq * G[1] - (K[0] * w[0] + K[1] * w[1] + K[2] * w[2]),
            kq * G[0] - (K[3] * w[0] + K[4] * w[1] + K[5] * w[2]),
            -(K[6] * w[0] + K[7] * w[1] + K[8] * w[2]),
        )


class SaturatedDampingTDC:
    """``τ_d(Γ, ω) = k_q (e3 × Γ) - K_ω ω_s tanh(ω/ω_s)`` (tanh per axis, ``K_ω`` diagonal).

    Bounded torque demand ``‖τ_d‖ <= k_q + ‖K_ω‖ ω_s`` for a gyro spike; ``V̇ = -Σ k_k ω_k ω_s
    tanh(ω_k/ω_s) <= 0`` with equality only at ``ω = 0``, so LaSalle gives the same AGAS
    conclusion as eq. 8 (``Γ = -e3`` is the unstable equilibrium of the measure-zero set).
    """

    name = "saturated_damping"

    def __init__(self, k_q: float, K_omega: Sequence[float], omega_sat_radps: float) -> None:
        if not (math.isfinite(k_q) and k_q > 0.0):
            raise ClassConditionError(f"thrust direction: k_q = {k_q}: class TDC needs k_q > 0")
        K = _symmetric_pd("thrust direction: K_omega", K_omega)
        if K[1] or K[2] or K[5]:
            raise ClassConditionError("thrust direction: saturated_damping needs a diagonal K_omega")
        if not (math.isfinite(omega_sat_radps) and omega_sat_radps > 0.0):
            raise ClassConditionError(f"thrust direction: omega_sat_radps = {omega_sat_radps} must be > 0")
        self.k_q = float(k_q)
        self.K_omega = K
        self.omega_sat = float(omega_sat_radps)

    def torque(self, G: Vec3, w: Vec3) -> Vec3:
        K = self.K_omega
        ws = self.omega_sat
        kq = self.k_q
        tanh = math.tanh
        return (
            -kq * G[1] - K[0] * ws * tanh(w[0] / ws),
            kq * G[0] - K[4] * ws * tanh(w[1] / ws),
            -K[8] * ws * tanh(w[2] / ws),
        )


def rate_law(q_tilde: Vec3, omega_ref: Vec3, k_rate_per_s: float) -> Vec3:
    """Rate-level thrust-direction law: ``ω_cmd = ω_ref + k (e3 × q̃)`` (yaw about q̃ left free).

    With a rate loop that tracks ``ω_cmd``, ``V = 1 - e3·q̃`` obeys ``V̇ = -k ‖e3 × q̃‖²``; keep
    ``k`` well below the rate loop's bandwidth (<= 1/3 of it). docs/derivations.md.
    """
    return (omega_ref[0] - k_rate_per_s * q_tilde[1], omega_ref[1] + k_rate_per_s * q_tilde[0], omega_ref[2])


TDC_LAWS = ("paper", "saturated_damping")
