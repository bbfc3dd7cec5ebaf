"""Controller-in-the-loop evaluation of a whole swarm from absolute states.

Shared by the fixed-step simulator and the continuous reference so both run the same code.
"""

from __future__ import annotations

from collections.abc import Sequence

from rdv_mav.config.controller import build_anchor, build_controller
from rdv_mav.config.scenario import Scenario
from rdv_mav.control import RCOutput
from rdv_mav.dynamics import RigidBody, RigidBodyParams
from rdv_mav.geometry import quat_to_rot
from rdv_mav.measurement import AbsoluteMeasurement, build_local_input
from rdv_mav.measurement.absolute import safety_others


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
