"""Class RC: the rendezvous controller (Definition 6, eq. 5) for one vehicle.

Pure: no clock, sockets or globals. Input: a :class:`~rdv_mav.control.inputs.LocalInput`.
Sign convention (NOTES.md erratum, docs/decisions.md): the applied force is ``-u R e3``, so
``u = ‖T_d‖`` and ``q_ref = -T_d/‖T_d‖``; ``q̃ = R^T q_ref`` is driven to ``e3``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rdv_mav.control.consensus import NestedSaturationConsensus
from rdv_mav.control.errors import ClassConditionError
from rdv_mav.control.errors import symmetric_pd as _symmetric_pd
from rdv_mav.control.inputs import LocalInput, RateCommand, RCOutput
from rdv_mav.control.separation import FilterResult, SeparationParams, filter_thrust
from rdv_mav.control.thrust_direction import PaperTDC, SaturatedDampingTDC, rate_law


class RendezvousController:
    """RC = CC ∘ TDC for vehicle ``i``.

    Args:
        consensus: the class-CC law (it also carries the vehicle model used in Lemma 1).
        tdc: the class-TDC torque law ``τ_d(q̃, ω̃)``.
        inertia_kgm2: ``J`` as 3 diagonal entries or a 3x3 symmetric positive-definite matrix.
        max_thrust_N: thrust at normalised thrust 1 (rate mode's normalisation).
        rate_gain_per_s: ``k`` of the rate-level law ``ω_cmd = ω_ref + k e3×q̃``.
        separation: opt-in minimum-separation guard on ``T_d`` (rdv_mav/control/separation.py), fed
            by ``LocalInput.others``; ``None`` is the paper's law.
    """

    def __init__(
        self,
        consensus: NestedSaturationConsensus,
        tdc: PaperTDC | SaturatedDampingTDC,
        inertia_kgm2: Sequence[float] | Sequence[Sequence[float]],
        *,
        max_thrust_N: float = math.inf,
        rate_gain_per_s: float = 4.0,
        separation: SeparationParams | None = None,
    ) -> None:
        self.consensus = consensus
        self.tdc = tdc
        self.J = _symmetric_pd("vehicle inertia", inertia_kgm2)
        if not max_thrust_N > 0.0:
            raise ClassConditionError(f"vehicle {consensus.vehicle_id}: max_thrust_N = {max_thrust_N} must be > 0")
        if not (math.isfinite(rate_gain_per_s) and rate_gain_per_s > 0.0):
            raise ClassConditionError(f"vehicle {consensus.vehicle_id}: rate gain {rate_gain_per_s} must be > 0")
        self.max_thrust_N = float(max_thrust_N)
        self.rate_gain_per_s = float(rate_gain_per_s)
        self.separation = separation
        self.last_guard: FilterResult | None = None  # the guard's result of the latest compute()

    @property
    def vehicle_id(self) -> int:
        return self.consensus.vehicle_id

    def compute(self, inp: LocalInput) -> RCOutput:
        """Eq. 5: ``u``, ``u̇``, ``τ``, with ``ω_ref = a × b``, ``ω̇_ref = ω × (b × a) + a × c``
        where ``a, b, c`` are ``q_ref, q̇_ref, q̈_ref`` in body coordinates."""
        T, D, A, u, ud = self.consensus.thrust_jet(inp)
        if self.separation is not None:
            # the guard moves T_d only; Ṫ_d, T̈_d stay the nominal's (its own derivative is not
            # computed: the thrust-direction error turns the vehicle), u̇ is re-projected (D61)
            g = self.last_guard = filter_thrust(self.separation, T, inp.up_body, inp.others, inp.v_own_body)
            if g.active:
                T = g.T_d
                u = math.sqrt(T[0] * T[0] + T[1] * T[1] + T[2] * T[2])
                ud = (T[0] * D[0] + T[1] * D[1] + T[2] * D[2]) / u
        Tx, Ty, Tz = T
        Dx, Dy, Dz = D
        Ax, Ay, Az = A
        inv_u = 1.0 / u
        # n = T/u and its inertial derivatives (body coordinates); q_ref = -n.
        nx, ny, nz = Tx * inv_u, Ty * inv_u, Tz * inv_u
        ndx, ndy, ndz = (Dx - nx * ud) * inv_u, (Dy - ny * ud) * inv_u, (Dz - nz * ud) * inv_u
        udd = ndx * Dx + ndy * Dy + ndz * Dz + nx * Ax + ny * Ay + nz * Az
        nddx = (Ax - 2.0 * ud * ndx - udd * nx) * inv_u
        nddy = (Ay - 2.0 * ud * ndy - udd * ny) * inv_u
        nddz = (Az - 2.0 * ud * ndz - udd * nz) * inv_u
        # a × b = n × ṅ (the two sign flips cancel)
        orx = ny * ndz - nz * ndy
        ory = nz * ndx - nx * ndz
        orz = nx * ndy - ny * ndx
        wx, wy, wz = inp.omega_body
        # ω × (b × a) + a × c = ω × (ṅ × n) + n × n̈
        bax = ndy * nz - ndz * ny
        bay = ndz * nx - ndx * nz
        baz = ndx * ny - ndy * nx
        odx = wy * baz - wz * bay + ny * nddz - nz * nddy
        ody = wz * bax - wx * baz + nz * nddx - nx * nddz
        odz = wx * bay - wy * bax + nx * nddy - ny * nddx
        etx, ety, etz = wx - orx, wy - ory, wz - orz
        qt = (-nx, -ny, -nz)
        td = self.tdc.torque(qt, (etx, ety, etz))
        J = self.J
        Jw0 = J[0] * wx + J[1] * wy + J[2] * wz
        Jw1 = J[3] * wx + J[4] * wy + J[5] * wz
        Jw2 = J[6] * wx + J[7] * wy + J[8] * wz
        Je0 = J[0] * etx + J[1] * ety + J[2] * etz
        Je1 = J[3] * etx + J[4] * ety + J[5] * etz
        Je2 = J[6] * etx + J[7] * ety + J[8] * etz
        tau = (
            td[0] - (ety * Je2 - etz * Je1) + (wy * Jw2 - wz * Jw1) + J[0] * odx + J[1] * ody + J[2] * odz,
            td[1] - (etz * Je0 - etx * Je2) + (wz * Jw0 - wx * Jw2) + J[3] * odx + J[4] * ody + J[5] * odz,
            td[2] - (etx * Je1 - ety * Je0) + (wx * Jw1 - wy * Jw0) + J[6] * odx + J[7] * ody + J[8] * odz,
        )
        return RCOutput(
            u,
            ud,
            tau,
            T,
            D,
            A,
            qt,
            (-ndx, -ndy, -ndz),
            (-nddx, -nddy, -nddz),
            (orx, ory, orz),
            (odx, ody, odz),
            (etx, ety, etz),
        )

    def rate_command(self, out: RCOutput) -> RateCommand:
        """Rate-mode setpoint from an :class:`RCOutput`: ``ω_cmd = ω_ref + k e3×q̃`` and
        ``u / u_max`` clipped to [0, 1]."""
        w = rate_law(out.q_tilde, out.omega_ref, self.rate_gain_per_s)
        t = out.u / self.max_thrust_N
        sat = t > 1.0
        return RateCommand(w, 1.0 if sat else t, sat)
