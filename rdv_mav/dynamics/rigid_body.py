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
import os
from collections.abc import Sequence
from dataclasses import dataclass

try:  # optional C kernels, bit-identical to the Python below (tests/dynamics/test_fast_kernels.py)
    if os.environ.get("RDV_MAV_PURE_PYTHON"):
        raise ImportError("disabled by RDV_MAV_PURE_PYTHON")
    from rdv_mav.dynamics import _rk4 as fast_kernels
except ImportError:
    fast_kernels = None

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
        self.kernel_params = (self._J, self._Jinv, self._inv_m, self._g)
        if fast_kernels is not None:
            kp = self.kernel_params
            c_step = fast_kernels.rk4_step

            def step(s, u, tau, dt, f_ext=(0.0, 0.0, 0.0), tau_ext=(0.0, 0.0, 0.0)):
                return c_step(s, u, tau, dt, f_ext, tau_ext, kp)

            step.__doc__ = RigidBody.step.__doc__
            self.step = step  # type: ignore[method-assign]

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
        """One classical RK4 step of length ``dt`` (s); the quaternion is re-normalised after it.

        The same arithmetic as RK4 on :meth:`derivative`, unrolled: with the inputs held, ω̇
        depends on ω only, q̇ on (q, ω), v̇ on q only and ẋ = v, which saves work per stage.
        """
        J = self._J
        Ji = self._Jinv
        im = self._inv_m
        g = self._g
        x0, x1, x2, v0, v1, v2, qw, qx, qy, qz, w0, w1, w2 = s
        m0 = tau[0] + tau_ext[0]
        m1 = tau[1] + tau_ext[1]
        m2 = tau[2] + tau_ext[2]
        fx, fy, fz = f_ext[0] * im, f_ext[1] * im, f_ext[2] * im
        um = u * im

        def wdot(a, b, c):
            Jw0 = J[0] * a + J[1] * b + J[2] * c
            Jw1 = J[3] * a + J[4] * b + J[5] * c
            Jw2 = J[6] * a + J[7] * b + J[8] * c
            n0 = m0 - (b * Jw2 - c * Jw1)
            n1 = m1 - (c * Jw0 - a * Jw2)
            n2 = m2 - (a * Jw1 - b * Jw0)
            return (
                Ji[0] * n0 + Ji[1] * n1 + Ji[2] * n2,
                Ji[3] * n0 + Ji[4] * n1 + Ji[5] * n2,
                Ji[6] * n0 + Ji[7] * n1 + Ji[8] * n2,
            )

        def acc(pw, px, py, pz):
            k = 2.0 / (pw * pw + px * px + py * py + pz * pz)
            return (
                fx - um * k * (px * pz + pw * py),
                fy - um * k * (py * pz - pw * px),
                g + fz - um * (1.0 - k * (px * px + py * py)),
            )

        def qdot(pw, px, py, pz, a, b, c):
            return (
                0.5 * (-px * a - py * b - pz * c),
                0.5 * (pw * a + py * c - pz * b),
                0.5 * (pw * b - px * c + pz * a),
                0.5 * (pw * c + px * b - py * a),
            )

        h2 = 0.5 * dt
        # stage 1
        W1 = wdot(w0, w1, w2)
        Q1 = qdot(qw, qx, qy, qz, w0, w1, w2)
        A1 = acc(qw, qx, qy, qz)
        # stage 2
        a2, b2, c2 = w0 + h2 * W1[0], w1 + h2 * W1[1], w2 + h2 * W1[2]
        pw2, px2, py2, pz2 = qw + h2 * Q1[0], qx + h2 * Q1[1], qy + h2 * Q1[2], qz + h2 * Q1[3]
        V2 = (v0 + h2 * A1[0], v1 + h2 * A1[1], v2 + h2 * A1[2])
        W2 = wdot(a2, b2, c2)
        Q2 = qdot(pw2, px2, py2, pz2, a2, b2, c2)
        A2 = acc(pw2, px2, py2, pz2)
        # stage 3
        a3, b3, c3 = w0 + h2 * W2[0], w1 + h2 * W2[1], w2 + h2 * W2[2]
        pw3, px3, py3, pz3 = qw + h2 * Q2[0], qx + h2 * Q2[1], qy + h2 * Q2[2], qz + h2 * Q2[3]
        V3 = (v0 + h2 * A2[0], v1 + h2 * A2[1], v2 + h2 * A2[2])
        W3 = wdot(a3, b3, c3)
        Q3 = qdot(pw3, px3, py3, pz3, a3, b3, c3)
        A3 = acc(pw3, px3, py3, pz3)
        # stage 4
        a4, b4, c4 = w0 + dt * W3[0], w1 + dt * W3[1], w2 + dt * W3[2]
        pw4, px4, py4, pz4 = qw + dt * Q3[0], qx + dt * Q3[1], qy + dt * Q3[2], qz + dt * Q3[3]
        V4 = (v0 + dt * A3[0], v1 + dt * A3[1], v2 + dt * A3[2])
        W4 = wdot(a4, b4, c4)
        Q4 = qdot(pw4, px4, py4, pz4, a4, b4, c4)
        A4 = acc(pw4, px4, py4, pz4)
        h6 = dt / 6.0
        nw = qw + h6 * (Q1[0] + 2.0 * (Q2[0] + Q3[0]) + Q4[0])
        nx = qx + h6 * (Q1[1] + 2.0 * (Q2[1] + Q3[1]) + Q4[1])
        ny = qy + h6 * (Q1[2] + 2.0 * (Q2[2] + Q3[2]) + Q4[2])
        nz = qz + h6 * (Q1[3] + 2.0 * (Q2[3] + Q3[3]) + Q4[3])
        qn = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        return (
            x0 + h6 * (v0 + 2.0 * (V2[0] + V3[0]) + V4[0]),
            x1 + h6 * (v1 + 2.0 * (V2[1] + V3[1]) + V4[1]),
            x2 + h6 * (v2 + 2.0 * (V2[2] + V3[2]) + V4[2]),
            v0 + h6 * (A1[0] + 2.0 * (A2[0] + A3[0]) + A4[0]),
            v1 + h6 * (A1[1] + 2.0 * (A2[1] + A3[1]) + A4[1]),
            v2 + h6 * (A1[2] + 2.0 * (A2[2] + A3[2]) + A4[2]),
            nw * qn,
            nx * qn,
            ny * qn,
            nz * qn,
            w0 + h6 * (W1[0] + 2.0 * (W2[0] + W3[0]) + W4[0]),
            w1 + h6 * (W1[1] + 2.0 * (W2[1] + W3[1]) + W4[1]),
            w2 + h6 * (W1[2] + 2.0 * (W2[2] + W3[2]) + W4[2]),
        )

    def step_generic(
        self,
        s: Sequence[float],
        u: float,
        tau: Sequence[float],
        dt: float,
        f_ext: Sequence[float] = (0.0, 0.0, 0.0),
        tau_ext: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> State:
        """Textbook RK4 on :meth:`derivative`: the reference implementation the fast kernel
        (:meth:`step`) is tested against (tests/simulation/test_simulation.py). Only tests call it; kept on purpose."""
        d = self.derivative
        k1 = d(s, u, tau, f_ext, tau_ext)
        h2 = 0.5 * dt
        k2 = d([a + h2 * b for a, b in zip(s, k1)], u, tau, f_ext, tau_ext)
        k3 = d([a + h2 * b for a, b in zip(s, k2)], u, tau, f_ext, tau_ext)
        k4 = d([a + dt * b for a, b in zip(s, k3)], u, tau, f_ext, tau_ext)
        h6 = dt / 6.0
        out = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        qn = math.sqrt(out[6] * out[6] + out[7] * out[7] + out[8] * out[8] + out[9] * out[9])
        out[6:10] = [c / qn for c in out[6:10]]
        return tuple(out)


def make_state(position_m: Sequence[float], velocity_mps: Sequence[float], quaternion_wxyz: Sequence[float], omega_radps: Sequence[float]) -> State:
    """Pack a state tuple; the quaternion is normalised."""
    q = [float(c) for c in quaternion_wxyz]
    n = math.sqrt(sum(c * c for c in q))
    if not n > 0:
        raise ValueError("zero quaternion")
    return (*map(float, position_m), *map(float, velocity_mps), *(c / n for c in q), *map(float, omega_radps))
