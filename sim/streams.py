"""The telemetry streams of every vehicle (:class:`Streams`): which are due, their intervals
(SET_MESSAGE_INTERVAL), one sample as bytes, and the STATUSTEXT fan-out.

Owns the stream schedules kept on each slot (``Slot.streams``: link -> name -> [interval_s,
next_due_s]) and the table of how each stream is built from the vehicle's telemetry encoder.
Returns packets (bytes or :class:`~sim.slot.Reply`) and MAV_RESULTs; never sends, never signs,
never reads the wall clock, and touches nothing of the slot but its schedules, the encoders'
sequence numbers and the autopilot's pending STATUSTEXT list.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sim import autopilot as ap_mod
from sim.config import STREAMS, SitlConfig
from sim.slot import LINKS, Reply, Slot
from sim.vehicle import Sensors

STREAM_BY_ID = {mid: name for name, mid in STREAMS.items()}


class Streams:
    """``finest_s``: the shortest interval a client may ask for (the control tick in lockstep, the
    physics step in realtime)."""

    def __init__(self, cfg: SitlConfig, finest_s: float) -> None:
        self.cfg = cfg
        self.finest_s = finest_s
        # (vehicle index, link) -> the earliest next-due time of its active streams: a
        # tick with nothing due skips the ~25-stream scan (D124). Only this class writes the
        # schedules (due, align, set_interval); the last two drop the entry.
        self._earliest: dict[tuple[int, str], float] = {}

    def due(self, slot: Slot, link: str, t: float) -> list[str]:
        """The streams of ``link`` due at ``t``, in table order; their next due times advance."""
        table = slot.streams[link]
        tt = t + 1e-9
        key = (slot.index, link)
        earliest = self._earliest.get(key)
        if earliest is not None and tt < earliest:
            return []
        names = []
        nxt = math.inf
        for name, st in table.items():
            iv = st[0]
            if iv > 0.0:
                if tt >= st[1]:
                    names.append(name)
                    st[1] += iv
                    if st[1] < t:
                        st[1] = t + iv
                if st[1] < nxt:
                    nxt = st[1]
        self._earliest[key] = nxt
        hidden = slot.vehicle.fail.hidden_streams(t)  # a failure stops these (sim/failures.py); schedules run on
        return [n for n in names if n not in hidden] if hidden else names

    def align(self, slot: Slot, t: float) -> None:
        """Every stream's phase starts at ``t`` (the lockstep release: runs repeat exactly)."""
        for link, streams in slot.streams.items():
            self._earliest.pop((slot.index, link), None)
            for st in streams.values():
                st[1] = t

    def set_interval(self, slot: Slot, link: str, msgid: float, interval_us: float, t: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on ``link`` at ``t`` (per link, as PX4): the MAV_RESULT."""
        if not (math.isfinite(msgid) and math.isfinite(interval_us)):
            return ap_mod.DENIED
        name = STREAM_BY_ID.get(int(msgid))
        if name is None:
            return ap_mod.UNSUPPORTED
        if int(msgid) in self.cfg.refused_interval_msgids:
            return ap_mod.DENIED  # sitl.refused_interval_msgids: an autopilot that refuses this stream request
        st = slot.streams[link][name]
        self._earliest.pop((slot.index, link), None)
        if interval_us == -1:
            st[0] = 0.0
        elif interval_us == 0:
            st[0] = self.cfg.stream_interval_s(name, link)
        elif interval_us > 0:
            st[0] = max(interval_us * 1e-6, self.finest_s)
            cap = self.cfg.local_position_max_hz
            if name == "LOCAL_POSITION_NED" and cap > 0:
                st[0] = max(st[0], 1.0 / cap)  # PX4 publishes its local position at ~124 Hz at most (§2.10)
        else:
            return ap_mod.DENIED
        if name == "HEARTBEAT" and not 0 < st[0] <= 1.0:
            st[0] = 1.0  # never let a client silence the heartbeat
        st[1] = t
        return ap_mod.ACCEPTED

    def emit(self, slot: Slot, link: str, name: str, t: float, t_scn: float, sensors: Sensors | None = None) -> bytes:
        """One sample of stream ``name`` on ``link`` at simulated time ``t`` (``t_scn``: scenario
        time, which the sensor noise is drawn on; ``sensors``: the vehicle's sensors now, if read)."""
        t_ms = int(round(t * 1000.0))
        t_us = int(round(t * 1e6))
        tel = slot.tels[link]
        if name == "LOCAL_POSITION_NED":
            return tel.local_position_ned(t_ms)
        if name == "ATTITUDE_QUATERNION":
            return tel.attitude_quaternion(t_ms, sensors or slot.vehicle.sensors(t_scn))
        if name in _SENSOR_STREAMS:
            return _SENSOR_STREAMS[name](tel, t_ms, t_us, sensors or slot.vehicle.sensors(t_scn))
        if name in _AUTOPILOT_STREAMS:
            return _AUTOPILOT_STREAMS[name](tel, t, t_us, slot.ap)
        if name == "GPS_RAW_INT" and slot.vehicle.fail.gps_stuck is not None:
            return tel.gps_raw_int(t_us, slot.vehicle.fail.gps_stuck)  # a stuck receiver repeats its last fix
        return _STATE_STREAMS[name](tel, t_ms, t_us)

    def emit_due(self, slot: Slot, link: str, t: float, t_scn: float) -> list[tuple[str, bytes]]:
        """``(name, sample)`` of every stream of ``link`` due at ``t`` (:meth:`due`, :meth:`emit`),
        the vehicle's sensors read once for all of them (the same values: nothing moves in between)."""
        names = self.due(slot, link, t)
        if not names:
            return []
        sens = slot.vehicle.sensors(t_scn) if any(n in _READ_SENSORS for n in names) else None
        return [(name, self.emit(slot, link, name, t, t_scn, sens)) for name in names]


def statustext(slot: Slot, log: Callable[[str], None]) -> list[Reply]:
    """The autopilot's pending STATUSTEXT messages (taken off it), on every link that has a peer,
    as PX4 and ArduPilot send them; each is logged."""
    texts, slot.ap.statustext = slot.ap.statustext, []
    out = []
    for sev, text in texts:
        log(f"[sitl] vehicle {slot.index + 1} STATUSTEXT: {text}")
        for link in LINKS:
            if slot.links[link]:
                out.append(Reply(link, slot.tels[link].statustext(sev, text), "STATUSTEXT"))
    return out


_SENSOR_STREAMS = {  # streams that read the (noisy) sensors
    "ATTITUDE": lambda tel, t_ms, t_us, sens: tel.attitude(t_ms, sens),
    "GLOBAL_POSITION_INT": lambda tel, t_ms, t_us, sens: tel.global_position_int(t_ms, sens),
    "HIGHRES_IMU": lambda tel, t_ms, t_us, sens: tel.highres_imu(t_us, sens),
    "ODOMETRY": lambda tel, t_ms, t_us, sens: tel.odometry(t_us, sens),
    "VFR_HUD": lambda tel, t_ms, t_us, sens: tel.vfr_hud(sens),
    "NAV_CONTROLLER_OUTPUT": lambda tel, t_ms, t_us, sens: tel.nav_controller_output(sens),
}
_READ_SENSORS = frozenset(_SENSOR_STREAMS) | {"ATTITUDE_QUATERNION"}
_AUTOPILOT_STREAMS = {  # streams that read the autopilot, the simulated clock, or neither
    "HEARTBEAT": lambda tel, t, t_us, ap: tel.heartbeat(ap),
    "SYS_STATUS": lambda tel, t, t_us, ap: tel.sys_status(ap, t),
    "SYSTEM_TIME": lambda tel, t, t_us, ap: tel.system_time(t_us),
    "EXTENDED_SYS_STATE": lambda tel, t, t_us, ap: tel.extended_sys_state(ap),
    "TIMESYNC": lambda tel, t, t_us, ap: tel.timesync_request(int(round(t * 1e9))),
    "HOME_POSITION": lambda tel, t, t_us, ap: tel.home_position(t_us),
    "SERVO_OUTPUT_RAW": lambda tel, t, t_us, ap: tel.servo_output_raw(t_us, ap),
    "UTM_GLOBAL_POSITION": lambda tel, t, t_us, ap: tel.utm_global_position(t_us, ap),
}
_STATE_STREAMS = {  # streams from the true state or constants
    "GPS_RAW_INT": lambda tel, t_ms, t_us: tel.gps_raw_int(t_us),
    "GPS_STATUS": lambda tel, t_ms, t_us: tel.gps_status(),
    "POSITION_TARGET_LOCAL_NED": lambda tel, t_ms, t_us: tel.position_target_local_ned(t_ms),
    "ATTITUDE_TARGET": lambda tel, t_ms, t_us: tel.attitude_target(t_ms),
    "BATTERY_STATUS": lambda tel, t_ms, t_us: tel.battery_status(),
    "ALTITUDE": lambda tel, t_ms, t_us: tel.altitude(t_us),
    "ESTIMATOR_STATUS": lambda tel, t_ms, t_us: tel.estimator_status(t_us),
    "WIND_COV": lambda tel, t_ms, t_us: tel.wind_cov(t_us),
    "VIBRATION": lambda tel, t_ms, t_us: tel.vibration(t_us),
}
