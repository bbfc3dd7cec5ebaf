"""Class CC: consensus laws for double integrators (Definition 4), evaluated in body frame.

The paper's law (eq. 7), written in vehicle i's body frame (Proposition 1, property iv)::

    T_d = α w + Σ_j a_ij ( σ(x_ij) + σ(v_ij)/b )          w = "up", α w = -m g e3 for hover

and its first two inertial derivatives along the closed loop (Lemma 1), with ``u_i = ‖T_d‖``::

    R_i^T v̇_ij = (u_i e3 - u_j R_ij e3)/m
    R_i^T v̈_ij = (u̇_i e3 + u_i ω_i×e3 - u̇_j R_ij e3 - u_j R_ij (ω_j×e3))/m

computed in the order ``T_d -> u -> Ṫ_d -> u̇ -> T̈_d`` (``T̈_d`` is affine in the vehicle's own
``u̇_i``, so one pass over the neighbours collects both parts). See docs/derivations.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from rdv_mav.control.errors import ClassConditionError
from rdv_mav.control.formation import FormationOffsets
from rdv_mav.control.graph import check_gain_condition
from rdv_mav.control.inputs import LocalInput
from rdv_mav.control.saturation import RadialSaturation, TanhSaturation
from rdv_mav.geometry import Vec3

ThrustJet = tuple[Vec3, Vec3, Vec3, float, float]
"""``(T_d, Ṫ_d, T̈_d, u, u̇)``, body frame of the vehicle, N, N/s, N/s², N, N/s."""


class NestedSaturationConsensus:
    """Eq. 7 with a pluggable radial saturation: ``tanh`` is the paper's law, ``algebraic`` the
    second member of the class shipped here.

    Args:
        vehicle_id: 1-based id of the vehicle running this law (for error messages).
        weights: ``a_ij`` by neighbour id (only the neighbours with ``a_ij > 0`` matter).
        alpha_N: ``‖α w‖`` in N; ``m g`` makes the group hover at consensus.
        b: velocity-term divisor, ``b > 1``.
        mass_kg, gravity_mps2: the vehicle model used for the derivatives along eq. 1.
        saturation: the radial saturation ``σ``.
        drift_gain_N: ``a_0`` of the opt-in drift-removal term ``-a_0 σ(R_i^T v_i)/b`` (0 = off,
            the paper's law). It uses the vehicle's ABSOLUTE velocity; see docs/decisions.md.

    Raises:
        ClassConditionError: ``b <= 1``, a negative or non-finite weight, or
            ``2 Σ_j a_ij + a_0 >= ‖α w‖`` (named with the vehicle).

    ``formation``: opt-in offsets ``d_ij`` (rdv_mav/control/formation.py): the law then drives
    ``x_ij -> d_ij`` and reads the heading reference ``LocalInput.R_own``.
    """

    def __init__(
        self,
        vehicle_id: int,
        weights: Mapping[int, float],
        *,
        alpha_N: float,
        b: float,
        mass_kg: float,
        gravity_mps2: float,
        saturation: RadialSaturation | None = None,
        drift_gain_N: float = 0.0,
        formation: FormationOffsets | None = None,
    ) -> None:
        if not (math.isfinite(b) and b > 1.0):
            raise ClassConditionError(f"vehicle {vehicle_id}: b = {b}: class CC needs b > 1")
        if not (math.isfinite(mass_kg) and mass_kg > 0.0):
            raise ClassConditionError(f"vehicle {vehicle_id}: mass {mass_kg} kg must be > 0")
        if not (math.isfinite(drift_gain_N) and drift_gain_N >= 0.0):
            raise ClassConditionError(f"vehicle {vehicle_id}: drift gain {drift_gain_N} must be >= 0")
        for j, a in weights.items():
            if not (math.isfinite(a) and a >= 0.0):
                raise ClassConditionError(f"vehicle {vehicle_id}: a_{vehicle_id},{j} = {a}: weights must be >= 0")
            if j == vehicle_id and a != 0.0:
                raise ClassConditionError(f"vehicle {vehicle_id}: a vehicle is not its own neighbour")
        check_gain_condition(vehicle_id, sum(weights.values()), alpha_N, drift_gain_N)
        self.vehicle_id = vehicle_id
        self.weights = {int(j): float(a) for j, a in weights.items() if a > 0.0}
        self.alpha_N = float(alpha_N)
        self.b = float(b)
        self.mass_kg = float(mass_kg)
        self.gravity_mps2 = float(gravity_mps2)
        self.saturation = saturation if saturation is not None else TanhSaturation()
        self.drift_gain_N = float(drift_gain_N)
        self.formation = formation

    def thrust_jet(self, inp: LocalInput) -> ThrustJet:
        """``(T_d, Ṫ_d, T̈_d, u, u̇)`` in body frame for the input (eq. 7, Lemma 1)."""
        if self.formation is not None:  # x_ij -> x_ij - d_ij; the derivatives are unchanged (formation.py)
            inp = self.formation.shift(inp)
        coeffs = self.saturation.coeffs
        weights = self.weights
        inv_b = 1.0 / self.b
        inv_m = 1.0 / self.mass_kg
        upx, upy, upz = inp.up_body
        al = self.alpha_N
        Tx, Ty, Tz = al * upx, al * upy, al * upz

        # Pass 1: T_d, caching the saturation coefficients.
        cache = []
        for nb in inp.neighbours:
            a = weights.get(nb.vehicle_id, 0.0) * nb.fade
            if a == 0.0:
                continue
            x0, x1, x2 = nb.x_rel_body
            v0, v1, v2 = nb.v_rel_body
            sx, hx, kx = coeffs(math.sqrt(x0 * x0 + x1 * x1 + x2 * x2))
            sv, hv, kv = coeffs(math.sqrt(v0 * v0 + v1 * v1 + v2 * v2))
            c = a * sx
            d = a * sv * inv_b
            Tx += c * x0 + d * v0
            Ty += c * x1 + d * v1
            Tz += c * x2 + d * v2
            cache.append((a, nb, sx, hx, kx, sv, hv, kv))

        drift = self.drift_gain_N > 0.0
        if drift:
            vo = inp.v_own_body
            if vo is None:
                raise ValueError("drift removal is enabled but LocalInput.v_own_body is None")
            z0, z1, z2 = vo
            sz, hz, kz = coeffs(math.sqrt(z0 * z0 + z1 * z1 + z2 * z2))
            a0 = -self.drift_gain_N * inv_b
            Tx += a0 * sz * z0
            Ty += a0 * sz * z1
            Tz += a0 * sz * z2

        u = math.sqrt(Tx * Tx + Ty * Ty + Tz * Tz)
        wx, wy, wz = inp.omega_body
        # u_i ω_i×e3 with ω×e3 = (ω_y, -ω_x, 0)
        uwx, uwy = u * wy, -u * wx

        # Pass 2: Ṫ_d, the u̇_i-free part of T̈_d, and G with T̈_d = T̈_0 + u̇_i G.
        Dx = Dy = Dz = 0.0
        Ax = Ay = Az = 0.0
        Gx = Gy = Gz = 0.0
        for a, nb, sx, hx, kx, sv, hv, kv in cache:
            x0, x1, x2 = nb.x_rel_body
            v0, v1, v2 = nb.v_rel_body
            R = nb.R_rel
            uj = nb.u
            udj = nb.u_dot
            ojx, ojy, _ = nb.omega_body
            qj0, qj1, qj2 = R[2], R[5], R[8]  # R_ij e3
            # R_i^T v̇_ij
            f0 = -uj * qj0 * inv_m
            f1 = -uj * qj1 * inv_m
            f2 = (u - uj * qj2) * inv_m
            # R_i^T v̈_ij without the u̇_i e3/m part
            g0 = (uwx - udj * qj0 - uj * (R[0] * ojy - R[1] * ojx)) * inv_m
            g1 = (uwy - udj * qj1 - uj * (R[3] * ojy - R[4] * ojx)) * inv_m
            g2 = (-udj * qj2 - uj * (R[6] * ojy - R[7] * ojx)) * inv_m
            # d/dt σ(x) and d²/dt² σ(x): z = x, ż = v, z̈ = v̇
            xv = x0 * v0 + x1 * v1 + x2 * v2
            hxv = hx * xv
            px = hx * (v0 * v0 + v1 * v1 + v2 * v2 + x0 * f0 + x1 * f1 + x2 * f2) + kx * xv * xv
            # d/dt σ(v) and d²/dt² σ(v): z = v, ż = v̇, z̈ = v̈
            vf = v0 * f0 + v1 * f1 + v2 * f2
            hvf = hv * vf
            pv = hv * (f0 * f0 + f1 * f1 + f2 * f2 + v0 * g0 + v1 * g1 + v2 * g2) + kv * vf * vf
            ab = a * inv_b
            Dx += a * (sx * v0 + hxv * x0) + ab * (sv * f0 + hvf * v0)
            Dy += a * (sx * v1 + hxv * x1) + ab * (sv * f1 + hvf * v1)
            Dz += a * (sx * v2 + hxv * x2) + ab * (sv * f2 + hvf * v2)
            Ax += a * (sx * f0 + 2.0 * hxv * v0 + px * x0) + ab * (sv * g0 + 2.0 * hvf * f0 + pv * v0)
            Ay += a * (sx * f1 + 2.0 * hxv * v1 + px * x1) + ab * (sv * g1 + 2.0 * hvf * f1 + pv * v1)
            Az += a * (sx * f2 + 2.0 * hxv * v2 + px * x2) + ab * (sv * g2 + 2.0 * hvf * f2 + pv * v2)
            # u̇_i e3/m in z̈ of σ(v): Dσ(v) e3 = sv e3 + hv v_z v
            c = ab * inv_m
            hvz = hv * v2
            Gx += c * hvz * v0
            Gy += c * hvz * v1
            Gz += c * (sv + hvz * v2)

        if drift:
            # z = R_i^T v_i, ż = -g up - (u/m) e3, z̈ = -(u ω×e3)/m - (u̇/m) e3
            g = self.gravity_mps2
            f0 = -g * upx
            f1 = -g * upy
            f2 = -g * upz - u * inv_m
            g0 = -uwx * inv_m
            g1 = -uwy * inv_m
            zf = z0 * f0 + z1 * f1 + z2 * f2
            hzf = hz * zf
            pz = hz * (f0 * f0 + f1 * f1 + f2 * f2 + z0 * g0 + z1 * g1) + kz * zf * zf
            Dx += a0 * (sz * f0 + hzf * z0)
            Dy += a0 * (sz * f1 + hzf * z1)
            Dz += a0 * (sz * f2 + hzf * z2)
            Ax += a0 * (sz * g0 + 2.0 * hzf * f0 + pz * z0)
            Ay += a0 * (sz * g1 + 2.0 * hzf * f1 + pz * z1)
            Az += a0 * (2.0 * hzf * f2 + pz * z2)
            c = -a0 * inv_m
            hzz = hz * z2
            Gx += c * hzz * z0
            Gy += c * hzz * z1
            Gz += c * (sz + hzz * z2)

        u_dot = (Tx * Dx + Ty * Dy + Tz * Dz) / u
        return (
            (Tx, Ty, Tz),
            (Dx, Dy, Dz),
            (Ax + u_dot * Gx, Ay + u_dot * Gy, Az + u_dot * Gz),
            u,
            u_dot,
        )


CONSENSUS_LAWS = ("nested_saturation",)
