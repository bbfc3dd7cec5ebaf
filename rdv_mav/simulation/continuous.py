"""Continuous closed-loop reference: the control law re-evaluated inside an adaptive integrator.

No zero-order hold and no disturbances (the noise model is not a smooth signal): this is the
continuous-time system of the paper, used by the tests to validate the fixed-step simulator
and to check every analytic derivative against finite differences along true trajectories.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.integrate import solve_ivp

from rdv_mav.config.scenario import Scenario
from rdv_mav.control import RCOutput
from rdv_mav.dynamics.rate_loop import rate_loop_torque
from rdv_mav.simulation.fixed_step import initial_states
from rdv_mav.simulation.swarm import SwarmController, build_rigid_body, truth_measurements

_ZERO = (0.0, 0.0, 0.0)


class ContinuousReference:
    """``ẏ = f(y, κ(y))`` for the whole swarm; ``y`` stacks each vehicle's 13-state."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.swarm = SwarmController(scenario)
        self.body = build_rigid_body(scenario)
        self.n = scenario.n
        self.rate_mode = scenario.controller.output_mode == "rate"

    def initial_state(self) -> np.ndarray:
        return np.asarray(initial_states(self.scenario), dtype=float).ravel()

    def outputs(self, y: Sequence[float]) -> list[RCOutput]:
        """Every vehicle's RC output at the stacked state ``y`` (neighbours' ``u, u̇`` simultaneous)."""
        Y = np.asarray(y, dtype=float).reshape(self.n, 13).tolist()
        return self.swarm.evaluate_simultaneous(truth_measurements(Y, [(0.0, 0.0)] * self.n))

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        Y = y.reshape(self.n, 13).tolist()
        outs = self.swarm.evaluate_simultaneous(truth_measurements(Y, [(0.0, 0.0)] * self.n))
        d = []
        sc = self.scenario
        for i, (s, o) in enumerate(zip(Y, outs)):
            if self.rate_mode:
                cmd = self.swarm.controllers[i].rate_command(o)
                u = cmd.thrust_normalised * sc.vehicle.max_thrust_N
                tau = rate_loop_torque(sc.vehicle.inertia_kgm2, sc.simulation.rate_loop_bandwidth_radps, cmd.omega_cmd, tuple(s[10:13]))
            else:
                u, tau = o.u, o.tau
            d.extend(self.body.derivative(s, u, tau, _ZERO, _ZERO))
        return np.asarray(d)

    def integrate(
        self,
        y0: np.ndarray,
        t0: float,
        t1: float,
        *,
        t_eval: Sequence[float] | None = None,
        rtol: float = 1e-10,
        atol: float = 1e-10,
        method: str = "DOP853",
    ):
        """``scipy.integrate.solve_ivp`` from ``(t0, y0)`` to ``t1`` (either direction)."""
        sol = solve_ivp(self.rhs, (t0, t1), y0, method=method, rtol=rtol, atol=atol, t_eval=t_eval)
        if not sol.success:
            raise RuntimeError(f"continuous reference failed: {sol.message}")
        return sol
