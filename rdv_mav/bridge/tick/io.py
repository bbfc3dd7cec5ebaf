"""One control tick's I/O (:class:`TickIO`): the tick's computation (tick/control.py) put on the wire.

A tick is :meth:`TickIO.begin` (timing, the computation) and, after the daemon has carried out what the
geofence asked for this tick (it may stop the setpoints), :meth:`TickIO.answer`: in lockstep one datagram
with the 1 Hz heartbeat, the neighbour state, the flight plan's RDV_PHASE and the setpoint, in that
order (the SITL must hold the neighbour state before the setpoint that completes its step); then the
tick record (RDV_BRIDGE_TICK) into the tlog. No setpoint goes out later than ``link_loss_s`` after the
loop last heard the autopilot (:class:`StallGate`): the autopilot may have failed over meanwhile.

Owns the stall gate and the pre-controller hover setpoint's stamp rule. Decides nothing about phases
(asks the entry plan whether it commands) and touches no socket except through the outbox.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

from rdv_mav.bridge.guard import FLAG_OFFBOARD, FLAG_SENT
from rdv_mav.bridge.link.outbox import Outbox
from rdv_mav.bridge.measurement import BridgeMeasurement, OwnState
from rdv_mav.bridge.supervisor.entry import EntryPlan, Phase
from rdv_mav.bridge.tick.control import ControlTick
from rdv_mav.bridge.tick.control_time import ControlClock
from rdv_mav.bridge.tick.record import TickStats
from rdv_mav.bridge.tick.result import TickResult
from rdv_mav.bridge.tick.thrust import ThrustMap
from rdv_mav.bridge.timesync import TimeSync

ZERO3 = (0.0, 0.0, 0.0)
NO_STATE = OwnState()  # relative mode's RDV_NEIGHBOUR_STATE: position, velocity, rates 0, attitude identity (D162)


class StallGate:
    """When the loop last made sure it had heard everything (``heard``, perf_counter s), and the stall
    that is still to be caught up (``pending``, s): a setpoint later than ``link_loss_s`` after
    ``heard_at`` is stale, however the stall fell between the loop's check and the send."""

    __slots__ = ("link_loss_s", "heard_at", "pending")

    def __init__(self, link_loss_s: float) -> None:
        self.link_loss_s = link_loss_s
        self.heard_at = time.perf_counter()
        self.pending = 0.0

    def heard(self) -> None:
        self.heard_at = time.perf_counter()

    def stale(self) -> bool:
        """True (and the stall noted for the loop's catch-up) if a setpoint now would be stale."""
        late = time.perf_counter() - self.heard_at
        if late <= self.link_loss_s:
            return False
        self.pending = max(self.pending, late)
        return True

    def take(self, late: float) -> float:
        """The stall to report: the loop's own measure or the one noted since, whichever is longer."""
        late, self.pending = max(late, self.pending), 0.0
        return late


class TickStart(NamedTuple):
    """What :meth:`TickIO.begin` computed: the result, whether the own state was ready (and fresh), the
    start time, and whether the own position had gone stale (``bridge.own_position_timeout_s``)."""

    result: TickResult
    ready: bool
    w0: float
    wall_dt: float
    position_stale: bool = False


class TickIO:
    def __init__(self, *, lockstep: bool, torque_mode: bool, vid: int, meas: BridgeMeasurement, control: ControlTick,
                 thrust: ThrustMap, entry: EntryPlan, outbox: Outbox, stats: TickStats, control_clock: ControlClock,
                 timesync: TimeSync, stall: StallGate, counters: dict[str, int]) -> None:  # fmt: skip
        self.lockstep, self.torque_mode, self.vid = lockstep, torque_mode, vid
        self.meas, self.control, self.thrust, self.entry = meas, control, thrust, entry
        self.outbox, self.stats, self.control_clock, self.timesync = outbox, stats, control_clock, timesync
        self.stall, self.counters = stall, counters
        self.announce: Callable[[float], None] | None = None  # bridge.phases: RDV_PHASE into the tick's datagram
        self.share_state = True  # False in relative mode: the neighbour link carries only (u, u_dot), stamp, flags
        self._hb_second = -1
        self.heartbeat_ms = 1000  # lockstep heartbeat period on simulated time ([bridge.companion_loss] shortens it)
        # bridge.own_position_timeout_s (µs; 0 = off): an own position older than this is stale; the tick then
        # sends neither a setpoint nor the neighbour state, and the autopilot's offboard-loss failsafe takes over
        self.position_timeout_us = 0
        self.position_stale = False
        self.on_position_stale: Callable[[bool, float], None] | None = None  # (stale now, age s): the daemon's event

    def begin(self, t_us: int, t_ms: int) -> TickStart | None:
        """A tick at ``t_us`` (shared clock), stamped ``t_ms``; None: lockstep, this tick is answered already."""
        if self.lockstep and self.stats.last_tick_ms == t_ms:
            return None  # one answer per lockstep tick
        w0 = time.perf_counter()
        if self.lockstep and self.stats.last_tick_ms is None:
            self.outbox.restart_sequence()
        wall_dt = self.stats.begin(t_ms, w0)
        self.counters["ticks"] += 1
        ready = self.meas.own.ready
        stale = ready and self._position_stale(t_us)
        return TickStart(self.control.compute(t_us), ready and not stale, w0, wall_dt, stale)

    def _position_stale(self, t_us: int) -> bool:
        o = self.meas.own
        if not self.position_timeout_us or o.t_pos_us is None:
            return False
        age_us = t_us - o.t_pos_us
        stale = age_us > self.position_timeout_us
        if stale != self.position_stale:
            self.position_stale = stale
            if self.on_position_stale is not None:
                self.on_position_stale(stale, age_us / 1e6)
        return stale

    def answer(self, t_us: int, t_ms: int, s: TickStart) -> None:
        """The tick's messages out and its record."""
        r, entry = s.result, self.entry
        rates, thrust, torque, flags = r.rates_frd_radps, r.thrust, r.torque_frd_Nm, r.guard_flags
        if s.position_stale:  # no setpoint, no neighbour state: the autopilot's own failsafe decides (D242)
            self.counters["ticks_own_position_stale"] += 1
            if entry.commanding():
                self.counters["setpoints_withheld_position_stale"] += 1
            self.thrust.sent(None)
            self.control_clock.stop()
        elif not s.ready:
            self.counters["ticks_without_telemetry"] += 1
            if entry.commanding():  # no telemetry yet: answer the tick with the safe hover setpoint
                self.setpoint(t_ms, ZERO3, self.thrust.hover, ZERO3 if self.torque_mode else None, in_tick=True)
        else:
            if self.lockstep:
                self.outbox.begin_batch()
                if t_ms // self.heartbeat_ms != self._hb_second:  # on simulated time: lockstep output still repeats
                    self._hb_second = t_ms // self.heartbeat_ms
                    self.outbox.heartbeat()
            o = self.meas.own
            c = self.control
            self.outbox.neighbour_state(t_us, o if self.share_state else NO_STATE, c.u_N, c.u_dot_Nps, self.vid, 1 if entry.phase == Phase.RUN else 0)
            if self.announce is not None and self.lockstep:
                self.announce(t_ms / 1000.0)  # in the tick's datagram: lockstep delivery stays on the tick grid
            if entry.commanding():
                self.setpoint(t_ms, rates, thrust, torque if self.torque_mode else None, in_tick=True)
                flags |= FLAG_SENT
                self.thrust.sent(thrust)
                self.control_clock.tick(t_ms)
            else:
                self.thrust.sent(None)
                self.control_clock.stop()
            if self.lockstep:
                self.outbox.flush_batch()
            assert o.t_att_us is not None  # ready: the own attitude is in
            self.stats.ages(t_us, o.t_att_us, o.att_time_boot_ms, self.timesync.offset_ns)
        if entry.in_control_mode():
            flags |= FLAG_OFFBOARD
        compute = time.perf_counter() - s.w0
        self.stats.compute_s.append(compute)
        ids, seqs, fades = r.padded()
        o = self.meas.own
        # wire order: time_usec, tick, att/pos stamps, seqs[8], fades[8], rates[3], torque[3], thrust, u, u_dot,
        # compute_us, ids[8], flags, then the extensions compute_us32, wall_interval_us
        self.outbox.tick_record(t_us, self.stats.count, o.att_time_boot_ms, o.pos_time_boot_ms, *seqs, *fades,
                                *rates, *torque, thrust, r.u_N, r.u_dot_Nps, min(65535, int(compute * 1e6)), *ids, flags,
                                min(2**32 - 1, int(compute * 1e6)), min(2**32 - 1, int(s.wall_dt * 1e6)))  # fmt: skip

    def setpoint(self, t_ms: int, rates: tuple[float, float, float], thrust: float,
                 torque: tuple[float, float, float] | None = None, in_tick: bool = False) -> None:  # fmt: skip
        if in_tick and not self.lockstep and self.stall.stale():
            # the process stalled since the loop last heard the autopilot (in this tick, or between the loop's
            # stall check and the tick): the setpoint is stale, and the autopilot may have failed over
            # meanwhile (PX4 returns to OFFBOARD on the first setpoint): hear it first
            self.counters["setpoints_withheld_after_stall"] += 1
            return
        self.outbox.setpoint(t_ms, rates, thrust, torque)

    def hover(self, ap_time_ms: int) -> None:
        """The pre-controller hover setpoint (STREAM, the flight plan's hover stream). In lockstep, stamp 0:
        a pre-release stream setpoint must never look like the answer to a tick."""
        self.setpoint(0 if self.lockstep else ap_time_ms, ZERO3, self.thrust.hover, ZERO3 if self.torque_mode else None)
