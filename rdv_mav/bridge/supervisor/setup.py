"""The supervisor's link set-up (CONFIGURE, :class:`LinkSetup`): the autopilot parameters, the frame
origin, then the telemetry stream rates in two rounds (D79).

COMMAND_ACK names the command, not the stream, so SET_MESSAGE_INTERVAL goes in two rounds: first the
optional streams, whose refusal is reported once and flown without; then the control-rate ones
(ATTITUDE_QUATERNION, LOCAL_POSITION_NED), which must all be ACCEPTED: a refusal is reported and the
round asked again every ``retry_s``, and the vehicle is never armed without them.

Pure logic over the ACK rounds (:class:`~rdv_mav.bridge.links.CommandAcks`, which it starts and
reads) and the clock it is given; returns :class:`~rdv_mav.bridge.supervisor.actions.Action` s. Owns
the round's stage and which refusals it has reported.
"""

from __future__ import annotations

from rdv_mav.bridge.autopilot.base import Command
from rdv_mav.bridge.links import ACCEPTED, IN_PROGRESS, CommandAcks
from rdv_mav.bridge.supervisor.actions import Action, Do, event

CMD_SET_MESSAGE_INTERVAL = 511
MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED, MSG_HIGHRES_IMU = 31, 32, 105
# SYSTEM_TIME, GPS_RAW_INT, GPS_STATUS, ATTITUDE, GLOBAL_POSITION_INT, SERVO_OUTPUT_RAW, NAV_CONTROLLER_OUTPUT,
# VFR_HUD, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED, HIGHRES_IMU, TIMESYNC, ALTITUDE, BATTERY_STATUS,
# ESTIMATOR_STATUS, WIND_COV, VIBRATION, HOME_POSITION, ODOMETRY, UTM_GLOBAL_POSITION
LOCKSTEP_UNUSED_STREAMS = (2, 24, 25, 30, 33, 36, 62, 74, 83, 85, 105, 111, 141, 147, 230, 231, 241, 242, 331, 340)
PHASE_FACT_STREAMS = (1, 245, 193)  # SYS_STATUS, EXTENDED_SYS_STATE, EKF_STATUS_REPORT (the flight phases' facts)
SETTLE_S = 0.05  # CONFIGURE lasts at least this long (a last answer of the round may still be on its way)

Interval = tuple[int, int]  # (message id, interval µs; -1: off)


def interval_requests(*, lockstep: bool, rate_hz: float, hover_estimate: bool,
                      phases: bool) -> tuple[list[Interval], list[Interval]]:  # fmt: skip
    """SET_MESSAGE_INTERVAL requests (optional, essential). ``rate_hz``: the control rate in lockstep
    (a sample per tick), bridge.telemetry_rate_hz in realtime."""
    interval = int(round(1e6 / rate_hz))
    optional: list[Interval] = []
    if lockstep:
        # the SITL's tick markers are the only SYSTEM_TIME we want; PX4's other default streams
        # are unused here and would make every tick's burst longer (and TIMESYNC requests answered
        # on the wall clock would make lockstep output differ between runs)
        optional += [(m, -1) for m in LOCKSTEP_UNUSED_STREAMS if not (m == MSG_HIGHRES_IMU and hover_estimate)]
    if hover_estimate:
        optional.append((MSG_HIGHRES_IMU, interval))  # for the hover estimate
    if phases:  # the phase policy's facts: health, landed state, EKF (2 Hz)
        optional += [(m, 500_000) for m in PHASE_FACT_STREAMS]
    return optional, [(MSG_ATTITUDE_QUATERNION, interval), (MSG_LOCAL_POSITION_NED, interval)]


class LinkSetup:
    def __init__(self, acks: CommandAcks, optional: list[Interval], essential: list[Interval], retry_s: float,
                 counters: dict[str, int]) -> None:  # fmt: skip
        self.acks = acks
        self.optional, self.essential = optional, essential
        self.retry_s = retry_s
        self.counters = counters
        self.stage = 0 if optional else 1  # 0: the optional streams' round; 1: the essential streams'
        self.next_s = 0.0
        self._refusals_seen: set[tuple[int, ...]] = set()

    def restart(self) -> None:
        """CONFIGURE entered (again): the next request goes out at once."""
        self.next_s = 0.0

    def step(self, now: float, since: float, params_done: bool, origin_wanted: bool) -> list[Action]:
        """At ``now`` (monotonic s; CONFIGURE entered at ``since``): PARAMS / ORIGIN when those are due,
        the round's SET_MESSAGE_INTERVAL commands, or CONFIGURED when everything is confirmed."""
        acks = self.acks
        out: list[Action] = []
        res = acks.result(CMD_SET_MESSAGE_INTERVAL)
        if self.stage == 0 and acks.pending(CMD_SET_MESSAGE_INTERVAL) == 0 and acks.started(CMD_SET_MESSAGE_INTERVAL):
            refused = acks.refusals(CMD_SET_MESSAGE_INTERVAL)
            if refused:
                self.counters["interval_refusals"] += 1
                out.append(event(f"the autopilot refused {len(refused)} of {len(self.optional)} optional stream-rate "
                                 f"requests (SET_MESSAGE_INTERVAL for message ids {[m for m, _ in self.optional]}; "
                                 f"MAV_RESULT {sorted(set(refused))}): those streams stay at the autopilot's own rates"))  # fmt: skip
            self.stage = 1
            self.next_s = now  # the essential round at once
            res = None
        elif self.stage == 1 and res not in (None, ACCEPTED, IN_PROGRESS):
            self.counters["interval_refusals"] += 1
            key = tuple(sorted(set(acks.refusals(CMD_SET_MESSAGE_INTERVAL))))
            if key not in self._refusals_seen:
                self._refusals_seen.add(key)
                out.append(event(f"the autopilot refused the control-rate telemetry (SET_MESSAGE_INTERVAL for "
                                 f"ATTITUDE_QUATERNION and LOCAL_POSITION_NED at {self.essential[0][1]} µs; MAV_RESULT "
                                 f"{list(key)}): the controller needs them; not arming, asking again every "
                                 f"{self.retry_s:g} s"))  # fmt: skip
            acks.start(CMD_SET_MESSAGE_INTERVAL)  # this round is over: the next one starts clean
        if self.stage == 1 and res == ACCEPTED and params_done and not origin_wanted and now - since > SETTLE_S:
            return [*out, Action(Do.CONFIGURED)]
        if now >= self.next_s:
            if not params_done:
                out.append(Action(Do.PARAMS))
            if origin_wanted:
                out.append(Action(Do.ORIGIN))
            if self.stage == 0 and acks.started(CMD_SET_MESSAGE_INTERVAL):
                self.stage = 1  # the optional round went unanswered for retry_s: fly without it
            acks.start(CMD_SET_MESSAGE_INTERVAL)
            for msgid, us in self.optional if self.stage == 0 else self.essential:
                out.append(Action(Do.COMMAND, command=_interval(msgid, us), more=True))
            self.next_s = now + self.retry_s
        return out


def _interval(msgid: int, interval_us: int) -> Command:
    return Command(CMD_SET_MESSAGE_INTERVAL, (float(msgid), float(interval_us)))
