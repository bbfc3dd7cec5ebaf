"""The controller one vehicle runs, built from its scenario: shared by the in-process simulator
(rdv_mav/simulation/) and the bridge (rdv_mav/bridge/), so both fly the same law with the same
gains (D83). Floor 3: it may import the control laws and the config, never simulation/ or bridge/.

Not imported by :mod:`rdv_mav.config`'s ``__init__``: the SITL reads the config package and never
loads the control laws (tests/test_layering.py).
"""

from __future__ import annotations

import math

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


def is_finite_output(o: RCOutput) -> bool:
    """Whether a controller output is finite (thrust, its rate and the three torques)."""
    t = o.tau
    return math.isfinite(o.u) and math.isfinite(o.u_dot) and math.isfinite(t[0] + t[1] + t[2])
