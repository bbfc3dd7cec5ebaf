"""Controller-in-the-loop evaluation of a whole swarm from absolute states.

Shared by the fixed-step simulator and the continuous reference so both run the same code.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rdv_mav.config.scenario import Scenario
from rdv_mav.control import (
    AlgebraicSaturation,
    NestedSaturationConsensus,
    PaperTDC,
    RCOutput,
    RendezvousController,
    SaturatedDampingTDC,
    TanhSaturation,
)
from rdv_mav.control.envelope import AbsoluteAnchor, anchor_weights
from rdv_mav.control.formation import FormationOffsets
from rdv_mav.control.separation import SeparationParams
from rdv_mav.dynamics import RigidBody, RigidBodyParams
from rdv_mav.geometry import quat_to_rot
from rdv_mav.measurement import AbsoluteMeasurement, build_local_input
from rdv_mav.measurement.absolute import safety_others


def separation_params(scenario: Scenario) -> SeparationParams | None:
    """The guard's parameters from ``[separation]`` (None when it is off)."""
    s = scenario.separation
    if s is None:
        return None
    return SeparationParams(s.min_distance_m, s.brake_accel_mps2, s.max_accel_mps2, s.turn_accel_mps2, s.turn_time_s,
                            s.gamma_per_s, scenario.vehicle.mass_kg, scenario.gravity_mps2)  # fmt: skip


def build_controller(scenario: Scenario, i: int) -> RendezvousController:
    """The RC controller of 0-based vehicle ``i`` as the scenario configures it (with the opt-in
    formation offsets and separation guard when configured)."""
    c = scenario.controller
    formation = None
    if scenario.formation:
        formation = FormationOffsets(i + 1, {k + 1: v.formation_offset_m for k, v in enumerate(scenario.vehicles)})
    sat = TanhSaturation() if c.saturation == "tanh" else AlgebraicSaturation()
    weights = {j + 1: a for j, a in enumerate(scenario.weights[i]) if a > 0.0}
    if c.anchor:  # the ABSOLUTE anchor's virtual leader is one more neighbour (rdv_mav/control/envelope.py)
        weights = anchor_weights(weights, c.anchor_gain_N)
    cc = NestedSaturationConsensus(
        i + 1,
        weights,
        alpha_N=c.alpha_w_N,
        b=c.b,
        mass_kg=scenario.vehicle.mass_kg,
        gravity_mps2=scenario.gravity_mps2,
        saturation=sat,
        drift_gain_N=c.drift_gain_N if c.drift_removal else 0.0,
        formation=formation,
    )
    K = c.K_omega_Nms
    if c.thrust_direction == "paper":
        tdc: PaperTDC | SaturatedDampingTDC = PaperTDC(c.k_q_Nm, [list(K[0:3]), list(K[3:6]), list(K[6:9])])
    else:
        tdc = SaturatedDampingTDC(c.k_q_Nm, (K[0], K[4], K[8]), c.omega_sat_radps)
    J = scenario.vehicle.inertia_kgm2
    return RendezvousController(
        cc,
        tdc,
        [list(J[0:3]), list(J[3:6]), list(J[6:9])],
        max_thrust_N=scenario.vehicle.max_thrust_N,
        rate_gain_per_s=c.rate_gain_per_s,
        separation=separation_params(scenario),
    )


def build_anchor(scenario: Scenario, i: int) -> AbsoluteAnchor | None:
    """The ABSOLUTE group anchor of 0-based vehicle ``i`` (``controller.anchor``), or None when off.

    With a formation the target is the formation's centroid: vehicle ``i``'s virtual leader sits at
    ``p* + d_i - mean_k d_k`` (D73), so the anchor and the offsets agree on one equilibrium (every
    vehicle at its formation slot around ``p*``) instead of pulling the formation in towards ``p*``.
    """
    c = scenario.controller
    if not c.anchor:
        return None
    target = tuple(c.anchor_target_ned_m)
    if scenario.formation:
        offs = [v.formation_offset_m for v in scenario.vehicles]
        di = offs[i]
        target = tuple(target[k] + di[k] - sum(d[k] for d in offs) / len(offs) for k in range(3))
    return AbsoluteAnchor(i + 1, c.anchor_gain_N, target, mass_kg=scenario.vehicle.mass_kg,
                          gravity_mps2=scenario.gravity_mps2)  # fmt: skip


def build_rigid_body(scenario: Scenario) -> RigidBody:
    return RigidBody(RigidBodyParams(scenario.vehicle.mass_kg, scenario.vehicle.inertia_kgm2, scenario.gravity_mps2))


class SwarmController:
    """All vehicles' controllers plus the neighbour lists, evaluated from absolute measurements."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.controllers = [build_controller(scenario, i) for i in range(scenario.n)]
        self.neighbours = [scenario.neighbours(i) for i in range(scenario.n)]
        self.with_own_velocity = scenario.controller.drift_removal
        self.anchors = [build_anchor(scenario, i) for i in range(scenario.n)] if scenario.controller.anchor else None
        self.formation = scenario.formation
        self.separation = scenario.separation is not None

    def evaluate(self, meas: Sequence[AbsoluteMeasurement]) -> list[RCOutput]:
        """Each vehicle's RC output, using the ``(u, u̇)`` carried in ``meas`` for its neighbours."""
        wv = self.with_own_velocity
        nb = self.neighbours
        if not (self.anchors is not None or self.formation or self.separation):
            return [
                c.compute(build_local_input(i, meas, nb[i], with_own_velocity=wv)) for i, c in enumerate(self.controllers)
            ]
        out = []
        for i, c in enumerate(self.controllers):
            m = meas[i]
            inp = build_local_input(i, meas, nb[i], with_own_velocity=wv)
            if self.anchors is not None:  # the ABSOLUTE anchor: from each vehicle's own position and velocity
                inp = self.anchors[i].attach(inp, m.position_m, m.velocity_mps, m.R)
            if self.formation or self.separation:
                inp = inp._replace(R_own=m.R if self.formation else None,
                                   others=safety_others(i, meas) if self.separation else ())  # fmt: skip
            out.append(c.compute(inp))
        return out

    def evaluate_simultaneous(self, meas: Sequence[AbsoluteMeasurement]) -> list[RCOutput]:
        """The continuous-time law: neighbours' ``(u_j, u̇_j)`` evaluated at the same instant.

        ``u_i`` does not depend on neighbours' thrusts, ``u̇_i`` only on their ``u_j`` and
        ``T̈_d`` on their ``u̇_j``, so three passes give the exact simultaneous values.
        """
        meas = list(meas)
        out: list[RCOutput] = []
        for _ in range(3):
            out = self.evaluate(meas)
            meas = [
                AbsoluteMeasurement(m.position_m, m.velocity_mps, m.R, m.omega_body, o.u, o.u_dot)
                for m, o in zip(meas, out)
            ]
        return out


def truth_measurements(states: Sequence[Sequence[float]], thrusts: Sequence[tuple[float, float]]) -> list[AbsoluteMeasurement]:
    """Noise-free measurements of rigid-body states (13-tuples)."""
    return [
        AbsoluteMeasurement(
            (s[0], s[1], s[2]), (s[3], s[4], s[5]), quat_to_rot((s[6], s[7], s[8], s[9])), (s[10], s[11], s[12]), u, ud
        )
        for s, (u, ud) in zip(states, thrusts)
    ]


def is_finite_output(o: RCOutput) -> bool:
    t = o.tau
    return math.isfinite(o.u) and math.isfinite(o.u_dot) and math.isfinite(t[0] + t[1] + t[2])
