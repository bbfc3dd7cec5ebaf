"""The rigid-body model of eqs. 1-2, shared by the in-process simulator and the bundled SITL.

    ẋ = v,   m v̇ = m g e3 - u R e3 + f_ext,   Ṙ = R ω^×,   J ω̇ = τ + τ_ext - ω × J ω

NED world, FRD body, thrust along ``-b3``. The attitude is integrated as a unit quaternion
``(w, x, y, z)`` (body->NED) with ``q̇ = ½ q ⊗ (0, ω)`` inside classical RK4 and re-normalised
after every step, so ``R(q)`` is orthonormal to rounding error by construction; the simulators
report the worst ``‖RᵀR - I‖`` they saw anyway.

State layout (13 floats, a tuple): ``x(3) v(3) q(4) ω(3)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

State = tuple[float, ...]

X, V, Q, W = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13)


@dataclass(frozen=True)
class RigidBodyParams:
    """Physical parameters (SI).

    Attributes:
        mass_kg: m.
        inertia_kgm2: J, row-major 9-tuple (symmetric positive definite), kg·m².
        gravity_mps2: g, along +e3 (down) in NED.
    """

    mass_kg: float
    inertia_kgm2: tuple[float, ...]
    gravity_mps2: float = 9.80665

    def __post_init__(self) -> None:
        if len(self.inertia_kgm2) != 9:
            raise ValueError("inertia_kgm2 must be a row-major 3x3 (9 numbers)")
        if not self.mass_kg > 0:
            raise ValueError(f"mass_kg = {self.mass_kg} must be > 0")


def _inverse3(M: Sequence[float]) -> tuple[float, ...]:
    a, b, c, d, e, f, g, h, i = M
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if det == 0.0:
        raise ValueError("singular inertia matrix")
    s = 1.0 / det
    return (
        (e * i - f * h) * s, (c * h - b * i) * s, (b * f - c * e) * s,
        (f * g - d * i) * s, (a * i - c * g) * s, (c * d - a * f) * s,
        (d * h - e * g) * s, (b * g - a * h) * s, (a * e - b * d) * s,
    )  # fmt: skip


class RigidBody:
    """Fixed-step RK4 integrator for one body with inputs held constant over the step (ZOH)."""

    def __init__(self, params: RigidBodyParams) -> None:
        self.params = params
        self._J = tuple(float(j) for j in params.inertia_kgm2)
        self._Jinv = _inverse3(self._J)
        self._inv_m = 1.0 / params.mass_kg
        self._g = float(params.gravity_mps2)

    def derivative(self, s: Sequence[float], u: float, tau: Sequence[float], f_ext: Sequence[float], tau_ext: Sequence[float]) -> State:
        """Right-hand side of eqs. 1-2 at state ``s`` (quaternion need not be exactly unit)."""
        J = self._J
        Ji = self._Jinv
        im = self._inv_m
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        wx, wy, wz = s[10], s[11], s[12]
        # R e3 = third column of R(q), for a unit quaternion
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        k = 2.0 / n2
        b3x = k * (qx * qz + qw * qy)
        b3y = k * (qy * qz - qw * qx)
        b3z = 1.0 - k * (qx * qx + qy * qy)
        ax = (f_ext[0] - u * b3x) * im
        ay = (f_ext[1] - u * b3y) * im
        az = self._g + (f_ext[2] - u * b3z) * im
        dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
        dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
        dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
        dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
        Jw0 = J[0] * wx + J[1] * wy + J[2] * wz
        Jw1 = J[3] * wx + J[4] * wy + J[5] * wz
        Jw2 = J[6] * wx + J[7] * wy + J[8] * wz
        m0 = tau[0] + tau_ext[0] - (wy * Jw2 - wz * Jw1)
        m1 = tau[1] + tau_ext[1] - (wz * Jw0 - wx * Jw2)
        m2 = tau[2] + tau_ext[2] - (wx * Jw1 - wy * Jw0)
        return (
            s[3], s[4], s[5],
            ax, ay, az,
            dqw, dqx, dqy, dqz,
            Ji[0] * m0 + Ji[1] * m1 + Ji[2] * m2,
            Ji[3] * m0 + Ji[4] * m1 + Ji[5] * m2,
            Ji[6] * m0 + Ji[7] * m1 + Ji[8] * m2,
        )  # fmt: skip

    def step(
        self,
        s: Sequence[float],
        u: float,
        tau: Sequence[float],
        dt: float,
        f_ext: Sequence[float] = (0.0, 0.0, 0.0),
        tau_ext: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> State:
        """One classical RK4 step of length ``dt`` (s); the quaternion is re-normalised after it."""
        d = self.derivative
        k1 = d(s, u, tau, f_ext, tau_ext)
        h2 = 0.5 * dt
        s2 = [a + h2 * b for a, b in zip(s, k1)]
        k2 = d(s2, u, tau, f_ext, tau_ext)
        s3 = [a + h2 * b for a, b in zip(s, k2)]
        k3 = d(s3, u, tau, f_ext, tau_ext)
        s4 = [a + dt * b for a, b in zip(s, k3)]
        k4 = d(s4, u, tau, f_ext, tau_ext)
        h6 = dt / 6.0
        out = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        qn = math.sqrt(out[6] * out[6] + out[7] * out[7] + out[8] * out[8] + out[9] * out[9])
        out[6] /= qn
        out[7] /= qn
        out[8] /= qn
        out[9] /= qn
        return tuple(out)


def make_state(position_m: Sequence[float], velocity_mps: Sequence[float], quaternion_wxyz: Sequence[float], omega_radps: Sequence[float]) -> State:
    """Pack a state tuple; the quaternion is normalised."""
    q = [float(c) for c in quaternion_wxyz]
    n = math.sqrt(sum(c * c for c in q))
    if not n > 0:
        raise ValueError("zero quaternion")
    return (*map(float, position_m), *map(float, velocity_mps), *(c / n for c in q), *map(float, omega_radps))
