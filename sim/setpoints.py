"""Offboard setpoints: whether one a client sent may be flown (:func:`attitude`,
:func:`actuator`: the vehicle's :class:`~sim.vehicle.Setpoint`, or None, counted by why), and the
bookkeeping once one is taken (:func:`accept`).

Owns the acceptance rules (finite, supported type mask / actuator group, within
``sitl.max_rate_radps`` / ``max_torque_Nm``, thrust in [0, 1], what the personality refuses) and
ArduCopter's angle boost. Reads the autopilot and the vehicle's attitude; writes only the slot's
setpoint counters, its lockstep answer record and the autopilot's last-setpoint time. Never sets
the vehicle's setpoint itself, never releases a vehicle, never sends.
"""

from __future__ import annotations

import math

from sim.config import SitlConfig
from sim.slot import Msg, Slot
from sim.vehicle import Setpoint


def attitude(slot: Slot, m: Msg, cfg: SitlConfig) -> Setpoint | None:
    """SET_ATTITUDE_TARGET as body rates and thrust (attitude setpoints are not flown)."""
    c = slot.counters
    vals = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)
    if not all(math.isfinite(x) for x in vals) or not all(math.isfinite(x) for x in m.q):
        c.setpoints_nonfinite += 1
        return None
    tm = m.type_mask
    if not (tm & 128) or (tm & 1) or (tm & 2) or (tm & 64) or slot.ap.setpoint_problem(tm) is not None:
        c.setpoints_unsupported += 1  # attitude setpoints, rates without roll+pitch or thrust, or the personality's
        return None
    yaw = 0.0 if tm & 4 else m.body_yaw_rate
    lim = cfg.max_rate_radps
    if max(abs(m.body_roll_rate), abs(m.body_pitch_rate), abs(yaw)) > lim or not 0.0 <= m.thrust <= 1.0:
        c.setpoints_out_of_range += 1
        return None
    thrust = m.thrust
    scale = slot.ap.thrust_scale
    if scale is not None:
        st = slot.vehicle.state  # ArduPilot's angle boost: R[2][2] = cos(tilt)
        thrust = min(1.0, thrust * scale(1.0 - 2.0 * (st[7] * st[7] + st[8] * st[8])))
    return Setpoint("rate", (m.body_roll_rate, m.body_pitch_rate, yaw), thrust=thrust, stamp_ms=m.time_boot_ms)


def actuator(slot: Slot, m: Msg, cfg: SitlConfig) -> Setpoint | None:
    """SET_ACTUATOR_CONTROL_TARGET group 0 as torques and thrust."""
    c = slot.counters
    ctl = m.controls
    if not all(math.isfinite(x) for x in ctl[:4]):
        c.setpoints_nonfinite += 1
        return None
    if m.group_mlx != 0 or slot.ap.actuator_target_problem() is not None:
        c.setpoints_unsupported += 1  # another group, or an autopilot that does not take torques (ArduCopter)
        return None
    mt = cfg.max_torque_Nm
    if max(abs(ctl[0]), abs(ctl[1]), abs(ctl[2])) > mt or not 0.0 <= ctl[3] <= 1.0:
        c.setpoints_out_of_range += 1
        return None
    return Setpoint("torque", torque=(ctl[0], ctl[1], ctl[2]), thrust=ctl[3], stamp_ms=m.time_usec // 1000)


def accept(slot: Slot, stamp_ms: int, t: float) -> None:
    """A setpoint stamped ``stamp_ms`` was taken at simulated time ``t``: counted, the autopilot told
    (offboard loss, ArduCopter's readiness); a lockstep tick is answered when the stamp is ``t``'s."""
    slot.counters.setpoints_accepted += 1
    slot.ap.setpoint_received(t)
    if stamp_ms == int(round(t * 1000.0)):
        slot.answered_ms = stamp_ms
        slot.misses = 0
