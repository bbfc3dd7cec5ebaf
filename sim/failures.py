"""Injected failures of the simulated vehicles: PX4's MAV_CMD_INJECT_FAILURE (autopilot-facts
§2.30-§2.34, §3.29), the SITL's own ``[[faults]]`` entries, and the lockstep holds of the launcher's
process faults.

Owns per vehicle :class:`Failures` (what is broken now: GPS off or stuck, motors off, gyro/accel
stuck, streams off, the offboard link partitioned, neighbour-radio loss windows) and the answer to
MAV_CMD_INJECT_FAILURE (:func:`px4_inject`). The vehicle model, the streams, the radio and the
server read it through small hooks; this module sends nothing and reads no clock but the simulated
times it is handed (:class:`FaultHolds` waits on the launcher's signal in wall time, by design).
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType

import numpy as np

from rdv_mav.config.faults import PROCESS_KINDS, FaultSpec
from rdv_mav.link.impairment import ImpairedChannel, ImpairmentSpec, derive_seed
from sim.autopilot import ACCEPTED, DENIED, UNSUPPORTED

CMD_INJECT_FAILURE = 420
# FAILURE_UNIT / FAILURE_TYPE (MAVLink common.xml; PX4 vehicle_command.msg)
UNIT_GYRO, UNIT_ACCEL, UNIT_MAG, UNIT_BARO, UNIT_GPS, UNIT_FLOW, UNIT_VIO, UNIT_DISTANCE, UNIT_AIRSPEED = range(9)
UNIT_BATTERY, UNIT_MOTOR, UNIT_SERVO, UNIT_AVOIDANCE, UNIT_RC, UNIT_MAVLINK = range(100, 106)
TYPE_OK, TYPE_OFF, TYPE_STUCK, TYPE_GARBAGE, TYPE_WRONG, TYPE_SLOW, TYPE_DELAYED, TYPE_INTERMITTENT = range(8)
# what PX4's failure-injection module accepts, for SIH (§2.31); anything else UNSUPPORTED. ``ok`` is
# accepted for every listed unit. Units 2, 3, 7, 100 are accepted with no effect here (nothing reads them).
PX4_ACCEPTS = {UNIT_GYRO: {TYPE_OFF, TYPE_STUCK}, UNIT_ACCEL: {TYPE_OFF, TYPE_STUCK}, UNIT_MAG: {TYPE_OFF, TYPE_STUCK},
               UNIT_BARO: {TYPE_OFF, TYPE_STUCK}, UNIT_DISTANCE: {TYPE_OFF, TYPE_STUCK},
               UNIT_GPS: {TYPE_OFF, TYPE_STUCK, TYPE_WRONG}, UNIT_BATTERY: {TYPE_OFF, TYPE_WRONG},
               UNIT_MOTOR: {TYPE_OFF, TYPE_WRONG}}  # fmt: skip  (motor wrong: ESC telemetry only, no effect here)
ESC_MAX = 8  # esc_status_s::CONNECTED_ESC_MAX: motor instances 1..8 are accepted (§2.32)
EKF2_NOAID_TOUT_S = 5.0  # PX4's inertial dead-reckoning limit: then the horizontal solution is invalid (§2.33)
GPS_STREAMS = frozenset({"GPS_RAW_INT", "GPS_STATUS"})
POSITION_STREAMS = frozenset({"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY"})
IMU_STREAMS = frozenset({"HIGHRES_IMU"})
HOLD_FILE = "fault_hold"  # lockstep: the SITL's hold request to the launcher (in its --out folder)
HOLD_ENV = "RDV_MAV_FAULT_HOLDS"  # set by rdv-mav swarm: hold at every process fault's time
_log = logging.getLogger("sim.failures")


class Failures:
    """What is broken on one vehicle now, and its scheduled ``[[faults]]`` entries (SITL kinds)."""

    def __init__(self, schedule: tuple[FaultSpec, ...] = ()) -> None:
        self.gps_off_at: float | None = None  # simulated s since boot
        self.gps_stuck: tuple[float, ...] | None = None  # the frozen receiver's state
        self.motors_off = 0  # bit k: motor k + 1
        self.gyro_stuck: tuple[float, float, float] | None = None
        self.accel_stuck: tuple[float, float, float] | None = None
        self.gyro_off = False  # MAV_CMD_INJECT_FAILURE gyro/accel off: HIGHRES_IMU stops
        self.accel_off = False
        self.streams_off: set[str] = set()
        self.partitioned = False
        self.schedule = sorted(schedule, key=lambda f: f.time_s)
        self.active: list[FaultSpec] = []  # scheduled entries in force
        self.events: list[dict] = []  # what happened, for the summary
        self.dropped_partition = 0  # packets the partition ate (both directions)

    @property
    def dynamics(self) -> bool:
        """True when the vehicle's physics must take the slow path (a motor out, a stuck gyro)."""
        return bool(self.motors_off) or self.gyro_stuck is not None

    def hidden_streams(self, t: float) -> frozenset[str] | set[str]:
        """Streams not sent at simulated time ``t``: a GPS that is off, the position streams
        EKF2_NOAID_TOUT after it (PX4 sends LOCAL_POSITION_NED only while the horizontal solution
        is valid, §2.33), an IMU that is off, and ``stream_off`` entries."""
        imu_off = self.gyro_off or self.accel_off
        if self.gps_off_at is None and not self.streams_off and not imu_off:
            return frozenset()
        out = set(self.streams_off)
        if self.gps_off_at is not None:
            out |= GPS_STREAMS
            if t - self.gps_off_at >= EKF2_NOAID_TOUT_S - 1e-9:
                out |= POSITION_STREAMS
        if imu_off:
            out |= IMU_STREAMS
        return out

    def note(self, t: float, what: str) -> None:
        self.events.append({"t_s": round(t, 6), "what": what})
        _log.info("[sitl] failure: %s at t = %.3f s", what, t)

    # --- the scheduled entries -------------------------------------------------------------------
    def due(self, t_scn: float, t: float, state: tuple[float, ...], gyro: Callable[[], tuple[float, float, float]],
            accel: Callable[[], tuple[float, float, float]]) -> None:  # fmt: skip
        """Start and end the scheduled entries at scenario time ``t_scn`` (``t`` since boot; ``state``,
        ``gyro`` and ``accel``: what a stuck sensor freezes)."""
        while self.schedule and t_scn >= self.schedule[0].time_s - 1e-9:
            f = self.schedule.pop(0)
            self._start(f, t, state, gyro, accel)
            self.active.append(f)
        for f in list(self.active):
            end = f.end_s
            if end is not None and t_scn >= end - 1e-9:
                self.active.remove(f)
                self._end(f, t)

    def _start(self, f: FaultSpec, t: float, state: tuple[float, ...], gyro: Callable[[], tuple[float, float, float]],
               accel: Callable[[], tuple[float, float, float]]) -> None:  # fmt: skip
        k = f.kind
        if k == "gps_off":
            self.gps_off_at = t
        elif k == "gps_stuck":
            self.gps_stuck = tuple(state)
        elif k == "motor_off":
            self.motors_off |= 1 << (f.motor - 1)
        elif k == "gyro_stuck":
            self.gyro_stuck = gyro()
        elif k == "accel_stuck":
            self.accel_stuck = accel()
        elif k == "stream_off":
            self.streams_off.add(f.stream)
        elif k == "link_partition":
            self.partitioned = True
        self.note(t, f"{f.label()} starts")

    def _end(self, f: FaultSpec, t: float) -> None:
        k = f.kind
        if k == "gps_off":
            self.gps_off_at = None
        elif k == "gps_stuck":
            self.gps_stuck = None
        elif k == "motor_off":
            self.motors_off &= ~(1 << (f.motor - 1))
        elif k == "gyro_stuck":
            self.gyro_stuck = None
        elif k == "accel_stuck":
            self.accel_stuck = None
        elif k == "stream_off":
            self.streams_off.discard(f.stream)
        elif k == "link_partition":
            self.partitioned = False
        self.note(t, f"{f.label()} ends")

    def summary(self) -> dict:
        return {"events": self.events, "motors_off": self.motors_off, "gps_off": self.gps_off_at is not None,
                "gps_stuck": self.gps_stuck is not None, "gyro_stuck": self.gyro_stuck is not None,
                "accel_stuck": self.accel_stuck is not None, "streams_off": sorted(self.streams_off),
                "partition_dropped": self.dropped_partition}  # fmt: skip


def px4_inject(enabled: bool, fail: Failures, p: tuple[float, ...], t: float, state: tuple[float, ...],
               gyro: Callable[[], tuple[float, float, float]], accel: Callable[[], tuple[float, float, float]]) -> int:  # fmt: skip
    """MAV_CMD_INJECT_FAILURE as PX4 answers it (§2.30-§2.32): ``enabled`` is SYS_FAILURE_EN == 1;
    param1 unit, param2 type, param3 instance (0 = all; this SITL has one of each sensor)."""
    if not enabled:
        return DENIED  # mavlink_receiver.cpp: failure injection disabled
    if not all(math.isfinite(x) for x in p[:3]):
        return UNSUPPORTED
    unit, kind, inst = (int(x + 0.5) for x in p[:3])  # PX4 rounds param + 0.5f
    accepted = PX4_ACCEPTS.get(unit)
    if accepted is None or not (kind == TYPE_OK or kind in accepted):
        return UNSUPPORTED
    if unit == UNIT_MOTOR:
        if not 0 <= inst <= ESC_MAX:
            return UNSUPPORTED if kind == TYPE_OK else ACCEPTED  # FailureInjector.cpp: ok on a bad instance
        mask = 0xF if inst == 0 else (1 << (inst - 1)) & 0xF
        if kind == TYPE_OK:
            fail.motors_off &= ~mask
        elif kind == TYPE_OFF:
            fail.motors_off |= mask
        fail.note(t, f"MAV_CMD_INJECT_FAILURE motor {inst} type {kind} (motors off: {fail.motors_off:#x})")
        return ACCEPTED
    if inst not in (0, 1):
        return ACCEPTED  # another instance: accepted, none here to break (as the module's loops)
    if unit == UNIT_GPS:  # separate masks: off wins over stuck; ok clears both; wrong: the fix type, not modelled
        if kind == TYPE_OK:
            fail.gps_off_at = fail.gps_stuck = None
        elif kind == TYPE_OFF:
            fail.gps_off_at = t if fail.gps_off_at is None else fail.gps_off_at
        elif kind == TYPE_STUCK:
            fail.gps_stuck = tuple(state)
    elif unit == UNIT_GYRO:  # off clears stuck and stuck clears off, as the module's flags
        fail.gyro_stuck = gyro() if kind == TYPE_STUCK else None
        fail.gyro_off = kind == TYPE_OFF
    elif unit == UNIT_ACCEL:
        fail.accel_stuck = accel() if kind == TYPE_STUCK else None
        fail.accel_off = kind == TYPE_OFF
    fail.note(t, f"MAV_CMD_INJECT_FAILURE unit {unit} type {kind} instance {inst}")
    return ACCEPTED


# --- a motor out: per-rotor allocation (PX4 quad x) -------------------------------------------------
# motor k: (x, y) in units of the arm's projection a, and the sign of its reaction torque (+ CCW)
_QUAD_X = ((1.0, 1.0, 1.0), (-1.0, -1.0, 1.0), (1.0, -1.0, -1.0), (-1.0, 1.0, -1.0))


class QuadMixer:
    """Thrust ``u`` (N) and body torque (N m, FRD) to four rotor thrusts and back, with rotors cut.
    The arm is sized so that the rotors give ``max_torque_Nm`` of roll/pitch at full differential
    thrust, and the yaw reaction ``max_torque_Nm`` per ``max_thrust_N`` (docs/faults.md)."""

    def __init__(self, max_thrust_N: float, max_torque_Nm: float) -> None:
        a = 2.0 * max_torque_Nm / max_thrust_N
        km = max_torque_Nm / max_thrust_N
        m = np.array([[1.0] * 4, [-a * y for _, y, _ in _QUAD_X], [a * x for x, _, _ in _QUAD_X],
                      [km * s for _, _, s in _QUAD_X]])  # fmt: skip
        self.m = m
        self.inv = np.linalg.inv(m)
        self.f_max = max_thrust_N / 4.0

    def cut(self, u: float, tau: tuple[float, float, float], off_mask: int) -> tuple[float, tuple[float, float, float]]:
        f = self.inv @ np.array([u, tau[0], tau[1], tau[2]])
        f = np.clip(f, 0.0, self.f_max)
        for k in range(4):
            if off_mask & (1 << k):
                f[k] = 0.0
        w = self.m @ f
        return float(w[0]), (float(w[1]), float(w[2]), float(w[3]))


# --- the neighbour radio's loss windows -------------------------------------------------------------
class RadioLoss:
    """``neighbour_loss`` entries: every packet to or from the vehicle in ``[time_s, time_s +
    duration_s)`` passes an i.i.d. loss channel of the link impairment code (rdv_mav/link/impairment.py),
    one per entry and edge, seeded from the run seed, the entry and the edge."""

    def __init__(self, faults: tuple[FaultSpec, ...], seed: int) -> None:
        self.faults = [f for f in faults if f.kind == "neighbour_loss"]
        self.seed = seed
        self.channels: dict[tuple[int, int, int], ImpairedChannel] = {}
        self.lost: dict[tuple[int, int], int] = {}  # (src, dst) slots -> packets lost to an entry

    def lost_by(self, index: int) -> dict[str, int]:
        """Packets lost to the entries on the links out of and into slot ``index``."""
        return {"out": sum(v for (s, _), v in self.lost.items() if s == index),
                "in": sum(v for (_, d), v in self.lost.items() if d == index)}  # fmt: skip

    def drops(self, src: int, dst: int, t_scn: float, packet: bytes) -> bool:
        for f in self.faults:
            end = f.end_s
            if f.vehicle - 1 in (src, dst) and f.time_s <= t_scn and (end is None or t_scn < end):
                key = (f.index, src, dst)
                ch = self.channels.get(key)
                if ch is None:
                    ch = self.channels[key] = ImpairedChannel(ImpairmentSpec(loss=f.loss),
                                                              derive_seed(self.seed, "faults", f.index, src + 1, dst + 1))
                if not ch.submit(t_scn, packet):
                    self.lost[src, dst] = self.lost.get((src, dst), 0) + 1
                    return True
        return False


# --- lockstep holds for the launcher's process faults -------------------------------------------------
class FaultHolds:
    """Lockstep under ``rdv-mav swarm``: at each process fault's time (and its end), the SITL stops
    before the tick, writes ``fault_hold`` (``{"t_s": ...}``) into its output folder and waits for the
    launcher's SIGUSR1 (at most ``timeout_s`` wall seconds), so a kill, a pause or a restart lands on
    the same simulated tick in every run."""

    def __init__(self, faults: tuple[FaultSpec, ...], out_dir: Path | None, log: Callable[[str], None],
                 timeout_s: float = 30.0) -> None:  # fmt: skip
        times: set[float] = set()
        launched = os.environ.get(HOLD_ENV) == "1" and out_dir is not None
        for f in faults:
            if f.kind in PROCESS_KINDS and not launched:
                log(f"[sitl] {f.label()}: a process fault, run by rdv-mav swarm (not by the SITL alone)")
        if launched:
            for f in faults:
                if f.kind in PROCESS_KINDS and f.kind != "clock_step":  # the bridge steps its own clock
                    times.add(f.time_s)
                    if f.end_s is not None:
                        times.add(f.end_s)
        self.times = sorted(times)
        self.out_dir = out_dir
        self.log = log
        self.timeout_s = timeout_s
        self._go = False
        self.holds: list[dict] = []
        if self.times:
            try:
                signal.signal(signal.SIGUSR1, self._on_go)
            except ValueError:  # not the main thread (an in-process SITL): no holds, so no process faults
                log("[sitl] fault holds need the main thread: the process faults will not run")
                self.times = []

    def _on_go(self, signum: int, frame: FrameType | None) -> None:
        self._go = True

    def due(self, t_scn: float) -> bool:
        """Hold for every process fault due by ``t_scn``; True if it held."""
        held = False
        while self.times and t_scn >= self.times[0] - 1e-9:
            held = True
            at = self.times.pop(0)
            assert self.out_dir is not None  # holds exist only with an output folder
            self._go = False
            path = self.out_dir / HOLD_FILE
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps({"t_s": at, "t_scn_s": t_scn}))
            tmp.replace(path)
            self.log(f"[sitl] fault hold at t = {t_scn:.3f} s (process faults due at {at:g} s)")
            w0 = time.perf_counter()
            while not self._go and time.perf_counter() - w0 < self.timeout_s:
                time.sleep(0.002)
            path.unlink(missing_ok=True)
            wall = time.perf_counter() - w0
            self.holds.append({"t_s": at, "wall_s": round(wall, 4), "released": self._go})
            if not self._go:
                self.log(f"[sitl] fault hold at {at:g} s: no word from the launcher in {self.timeout_s:g} s, going on")
        return held
