"""The control tick's computation (:class:`ControlTick`): measurement -> controller -> guard at one
instant, returning a :class:`~rdv_mav.bridge.tick.result.TickResult`. No I/O, no clock, no phase:
the daemon decides whether the result is sent; ``rdv-mav replay`` re-executes it from a log.

Owns the thrust the bridge announces to its neighbours (``u_N``, ``u_dot_Nps``: the last finite
controller output) and the controller's counters. Reads the measurement layer, the controller,
the group anchor and the thrust map it is given; touches nothing else.
"""

from __future__ import annotations

from typing import Any

from rdv_mav.bridge.guard import GuardStats, guard_rate, guard_torque
from rdv_mav.bridge.measurement import BridgeMeasurement
from rdv_mav.bridge.tick.result import TickResult
from rdv_mav.bridge.tick.thrust import ThrustMap
from rdv_mav.config.controller import is_finite_output
from rdv_mav.geometry import quat_to_rot


class ControlTick:
    def __init__(self, meas: BridgeMeasurement, ctrl: Any, anchor: Any, thrust: ThrustMap, gstats: GuardStats, *,
                 torque_mode: bool, counters: dict[str, int]) -> None:  # fmt: skip
        self.meas, self.ctrl, self.anchor, self.thrust, self.gstats = meas, ctrl, anchor, thrust, gstats
        self.torque_mode = torque_mode
        self.counters = counters
        self.u_N, self.u_dot_Nps = 0.0, 0.0
        # the controller input at an instant: the measurement layer's (shared frame), or relative mode's
        # (rdv_mav/bridge/sensing.py), both ``t_us -> (LocalInput, [(id, seq, fade)])``
        self.build = meas.build

    def compute(self, t_us: int) -> TickResult:
        """At ``t_us`` (the shared clock, µs). Without own telemetry yet, the hover setpoint (``ready`` False)."""
        o = self.meas.own
        tm = self.thrust
        rates, thrust, torque = (0.0, 0.0, 0.0), tm.hover, (0.0, 0.0, 0.0)
        stamps = (o.att_time_boot_ms, o.pos_time_boot_ms)
        if not o.ready:
            return TickResult(rates, thrust, torque, 0, (), self.u_N, self.u_dot_Nps, *stamps, False)
        inp, used = self.build(t_us)
        if self.anchor is not None:  # the ABSOLUTE group anchor: own position and velocity, shared frame
            inp = self.anchor.attach(inp, o.position_m, o.velocity_mps, quat_to_rot(o.q))
        out = self.ctrl.compute(inp)
        if self.ctrl.last_guard is not None:  # the separation guard's activity (docs/separation.md)
            c, gr = self.counters, self.ctrl.last_guard
            c["separation_active_ticks"] = c.get("separation_active_ticks", 0) + gr.active
            c["separation_infeasible_ticks"] = c.get("separation_infeasible_ticks", 0) + (not gr.feasible)
            if gr.speed_limited:  # the guard held the own speed to the fence's envelope (D145)
                c["separation_speed_limited_ticks"] = c.get("separation_speed_limited_ticks", 0) + 1
        if is_finite_output(out):
            self.u_N, self.u_dot_Nps = out.u, out.u_dot
        else:
            self.counters["controller_nonfinite"] += 1
        h = tm.normaliser()
        demand = self.gstats.demand
        if self.torque_mode:
            x = out.u / tm.u_max_N(h)
            if demand is not None:  # demand peaks (D75)
                demand.update(None, x, out.T_d, inp.up_body)
            torque, thrust, g = guard_torque(out.tau, x, tm.limits, self.gstats)
        else:
            cmd = self.ctrl.rate_command(out)
            x = cmd.thrust_normalised if h is None else tm.normalised(out.u, h)
            if demand is not None:  # demand peaks before any clipping (D75)
                demand.update(cmd.omega_cmd, out.u / tm.max_thrust_N if h is None else out.u * h / tm.mg, out.T_d,
                              inp.up_body)  # fmt: skip
            rates, thrust, g = guard_rate(cmd.omega_cmd, x, tm.limits, self.gstats)
        return TickResult(rates, thrust, torque, g, used, self.u_N, self.u_dot_Nps, *stamps, True)
