"""Flight phases from the ground to landing, driven by what the autopilot reports (docs/phases.md).

Opt-in (``[bridge.phases] enabled = true``); off, the bridge keeps the paper's mid-air frozen
start (daemon.py's entry sequence). On, after the daemon has configured the autopilot link:

    HEALTH -> (ArduPilot: MODE GUIDED) -> ARM -> TAKEOFF -> WAIT_START -> RUN -> HOLD | LAND -> LANDED
    any phase -> FAILED (not healthy in time, arming refused max_arm_attempts times, disarmed early)

Pure logic, no I/O and no clock of its own: :meth:`FlightPlan.step` takes the time and the
:class:`Facts` the daemon keeps from the autopilot's messages, and returns :class:`Action` s for
the daemon to carry out (send a command, stream hover setpoints, hand over to the rendezvous
controller, stop commanding). :class:`StartAgreement` is the start rule over the neighbour link
(RDV_PHASE, flooded to graph neighbours): the start time is the max of every vehicle's proposal,
and nobody hands over before every vehicle has confirmed it. :func:`check_phase_message` validates a
received RDV_PHASE like neighbour data (ids, stamps, bounds).

Times: ``now_s`` is seconds on the shared clock (realtime: Unix time; lockstep: the SITL's time
since boot); RDV_PHASE carries the same clock in µs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

from rdv_mav.bridge.autopilot.base import (
    CMD_REQUEST_MESSAGE,
    MAV_STATE_STANDBY,
    AutopilotAdapter,
    Command,
)
from rdv_mav.mavlink.signing import Verifier, neighbour_key_path, operator_key_path, read_key

CMD_NAV_TAKEOFF = 22
MSG_HOME_POSITION = 242
# SYS_STATUS sensor bits the health wait needs; the pre-arm bit (1 << 28) is waited for only
# prearm_wait_s, then the arming attempt asks the autopilot why (its STATUSTEXT is logged)
MAV_SYS_STATUS_PREARM_CHECK = 1 << 28
MAX_VEHICLES = 32  # the masks of RDV_PHASE
EKF_POS_HORIZ_ABS = 16  # EKF_STATUS_REPORT.flags (ArduPilot): absolute horizontal position


class FlightPhase(IntEnum):
    """The flight phase; the value is RDV_PHASE.phase."""

    HEALTH = 0
    MODE = 1  # ArduPilot: GUIDED before arming (needs the EKF's position)
    ARM = 2
    TAKEOFF = 3
    WAIT_START = 4  # hovering at the take-off point, agreeing on the start time
    RUN = 5  # the rendezvous controller flies
    HOLD = 6  # the autopilot's own position hold (end of run or agreement timeout)
    LAND = 7
    LANDED = 8  # on the ground, disarmed
    FAILED = 9

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class PhaseConfig:
    """``[bridge.phases]`` (docs/config.md)."""

    enabled: bool = False
    takeoff_alt_m: float = 5.0  # above home (PX4: sent as AMSL = home altitude + this)
    takeoff_tolerance_m: float = 0.3  # the take-off is done this close to the altitude
    takeoff_timeout_s: float = 30.0  # from the take-off command; then land
    health_timeout_s: float = 60.0  # HEALTH (and ArduPilot's GUIDED, which needs the EKF position): then FAILED
    prearm_wait_s: float = 5.0  # the pre-arm bit clear this long: try to arm anyway (to hear why)
    start_lead_s: float = 5.0  # a vehicle ready at t proposes to start at t + this
    agree_timeout_s: float = 60.0  # ready this long without a confirmed start: on_timeout
    on_timeout: str = "land"  # hold | land
    run_s: float = 0.0  # the controller's time from the hand-over, then at_end (0: until stopped or told)
    at_end: str = "land"  # hold | land
    announce_hz: float = 5.0  # RDV_PHASE per second
    operator_host: str = "127.0.0.1"  # where `rdv-mav land` sends from (realtime): the only other sender accepted
    operator_port: int = 15530
    operator_system_id: int = 250  # `rdv-mav land`'s MAVLink system id (signs with operator.key)


class Facts:
    """What the autopilot has said, as the daemon keeps it (None: not heard yet)."""

    __slots__ = ("armed", "in_control_mode", "custom_mode", "system_status", "sensors_ok", "prearm_ok",
                 "missing_sensors", "home_alt_m", "z_m", "ekf_flags", "mode_name")  # fmt: skip

    def __init__(self) -> None:
        self.armed = False
        self.in_control_mode = False
        self.custom_mode: int | None = None
        self.system_status: int | None = None
        self.sensors_ok: bool | None = None
        self.prearm_ok: bool | None = None
        self.missing_sensors = 0
        self.home_alt_m: float | None = None  # AMSL of home (HOME_POSITION.altitude)
        self.z_m: float | None = None  # LOCAL_POSITION_NED z (down), the autopilot's own frame
        self.ekf_flags: int | None = None  # EKF_STATUS_REPORT.flags, if the autopilot sends it (ArduPilot)
        self.mode_name = ""

    def heard(self, name: str, m) -> None:
        """SYS_STATUS, HOME_POSITION or EKF_STATUS_REPORT from our autopilot (``m``: the decoded message)."""
        if name == "SYS_STATUS":
            self.sys_status(m.onboard_control_sensors_present, m.onboard_control_sensors_enabled,
                            m.onboard_control_sensors_health)  # fmt: skip
        elif name == "HOME_POSITION":
            self.home_alt_m = m.altitude / 1000.0
        elif name == "EKF_STATUS_REPORT":
            self.ekf_flags = m.flags

    def sys_status(self, present: int, enabled: int, health: int) -> None:
        need = enabled & ~MAV_SYS_STATUS_PREARM_CHECK
        self.missing_sensors = need & ~health
        self.sensors_ok = not self.missing_sensors
        self.prearm_ok = not (enabled & MAV_SYS_STATUS_PREARM_CHECK) or bool(health & MAV_SYS_STATUS_PREARM_CHECK)


class Action(NamedTuple):
    """What the daemon is to do: ``kind`` is one of "command" (send ``command``), "stream" (hover
    setpoints before the hand-over: PX4 needs them before OFFBOARD), "handover" (enter the control
    mode / start the controller), "stop" (stop commanding: the autopilot flies), "log" (``text``),
    "failed" (``text`` is the failure)."""

    kind: str
    command: Command | None = None
    text: str = ""


def _log(text: str) -> Action:
    return Action("log", text=text)


# --- the start agreement --------------------------------------------------------------------------
@dataclass
class StartAgreement:
    """The start rule over the neighbour link, flooded (each vehicle re-sends what it knows to its
    graph neighbours, so a connected graph is enough).

    A vehicle ready at ``t`` proposes ``t + lead``; ``start_us`` is the max of the proposals known
    and travels with ``ready_mask`` (a vehicle's bit never travels without its proposal folded in,
    so a full ready mask means ``start_us`` is the max of all proposals, the same at every vehicle).
    A vehicle confirms once its ready mask is full; ``confirmed_mask`` counts only confirmations of
    the current ``start_us`` (a larger start resets it). Hand over when every vehicle has confirmed
    and the start time has come."""

    n: int
    vid: int
    start_us: int = 0
    ready_mask: int = 0
    confirmed_mask: int = 0
    land_seq: int = 0

    @property
    def all_mask(self) -> int:
        return (1 << self.n) - 1

    @property
    def ready(self) -> bool:
        return bool(self.ready_mask >> (self.vid - 1) & 1)

    @property
    def confirmed(self) -> bool:
        return self.confirmed_mask == self.all_mask

    def propose(self, now_us: int, lead_us: int) -> None:
        self._merge_start(now_us + lead_us, 0)
        self.ready_mask |= 1 << (self.vid - 1)
        self._confirm()

    def merge(self, start_us: int, ready_mask: int, confirmed_mask: int, land_seq: int) -> None:
        """A validated RDV_PHASE from another vehicle (or the operator)."""
        self.land_seq = max(self.land_seq, land_seq)
        if not ready_mask:
            return
        self._merge_start(start_us, confirmed_mask)
        self.ready_mask |= ready_mask
        self._confirm()

    def _merge_start(self, start_us: int, confirmed_mask: int) -> None:
        if start_us > self.start_us:
            self.start_us = start_us
            self.confirmed_mask = confirmed_mask  # confirmations of an older start do not count
        elif start_us == self.start_us:
            self.confirmed_mask |= confirmed_mask

    def _confirm(self) -> None:
        if self.ready_mask == self.all_mask:
            self.confirmed_mask |= 1 << (self.vid - 1)

    def due(self, now_us: int) -> bool:
        return self.confirmed and now_us >= self.start_us

    def missing(self) -> tuple[list[int], list[int]]:
        """Vehicle ids not known ready, and not known to have confirmed."""
        ids = range(1, self.n + 1)
        return ([j for j in ids if not self.ready_mask >> (j - 1) & 1],
                [j for j in ids if not self.confirmed_mask >> (j - 1) & 1])  # fmt: skip


def check_phase_message(vid: int, src_sysid: int, system_ids: tuple[int, ...], operator_sysid: int, t_us: int,
                        start_us: int, ready_mask: int, confirmed_mask: int, phase: int, now_us: int,
                        last_t_us: int | None, *, future_tol_us: int, max_lead_us: int) -> str | None:  # fmt: skip
    """Why a received RDV_PHASE is dropped (None: it is valid). Like neighbour data
    (docs/SECURITY.md): the claimed vehicle id must be the one whose system id sent it (0: the
    operator's system id), the stamp not ahead of the receiver's clock by more than the tolerance
    nor older than the last one from that sender (replays, reordering), the start time within
    ``max_lead_us`` of now, the masks within the scenario's vehicles, the phase known."""
    n = len(system_ids)
    if vid == 0:
        if src_sysid != operator_sysid:
            return "wrong_sender"
    elif not 1 <= vid <= n or system_ids[vid - 1] != src_sysid:
        return "wrong_sender"
    if t_us > now_us + future_tol_us:
        return "future"
    if last_t_us is not None and t_us <= last_t_us:
        return "stale"
    if (ready_mask | confirmed_mask) >> n or (confirmed_mask & ~ready_mask) or phase > max(FlightPhase):
        return "bounds"
    if start_us and not (now_us - max_lead_us <= start_us <= now_us + max_lead_us):
        return "bounds"
    return None


# --- the phase machine ------------------------------------------------------------------------------
@dataclass
class FlightPlan:
    """One vehicle's phases. ``step`` is called on every loop pass (and after each packet before
    the hand-over); it returns what to do now."""

    cfg: PhaseConfig
    ap: AutopilotAdapter
    agreement: StartAgreement
    retry_s: float = 1.0
    max_arm_attempts: int = 10
    offboard_stream_s: float = 1.2  # PX4: hover setpoints this long before the start (OFFBOARD needs them)
    phase: FlightPhase = FlightPhase.HEALTH
    since_s: float | None = None  # when the phase began (shared clock)
    next_s: float = -math.inf  # next retry
    arm_attempts: int = 0
    ground_z_m: float | None = None  # local z when armed on the ground
    handover_s: float | None = None
    failure: str | None = None
    timeline: list[dict] = field(default_factory=list)
    land_seq_seen: int = 0
    _prearm_since: float | None = None

    def _enter(self, phase: FlightPhase, now_s: float, why: str) -> list[Action]:
        self.phase = phase
        self.since_s = now_s
        self.next_s = -math.inf
        self.timeline.append({"t_s": now_s, "phase": phase.label, "why": why})
        return [_log(f"phase {phase.label}: {why}")]

    def fail(self, now_s: float, why: str) -> list[Action]:
        if self.phase == FlightPhase.FAILED:
            return []
        self.failure = why
        return [*self._enter(FlightPhase.FAILED, now_s, why), Action("failed", text=why)]

    # --- requests from outside -----------------------------------------------------------------
    def land_requested(self) -> bool:
        return self.agreement.land_seq > self.land_seq_seen

    def left_control(self, now_s: float, why: str) -> list[Action]:
        """The daemon stopped commanding in RUN for its own reasons (pilot, disarmed): recorded only."""
        if self.phase != FlightPhase.RUN:
            return []
        return self._enter(FlightPhase.HOLD, now_s, why)

    # --- the machine ---------------------------------------------------------------------------
    def step(self, now_s: float, f: Facts) -> list[Action]:
        if self.since_s is None:
            self.since_s = now_s
            self.timeline.append({"t_s": now_s, "phase": self.phase.label, "why": "start"})
        ph = self.phase
        out: list[Action] = []
        if self.land_requested() and ph not in (FlightPhase.LAND, FlightPhase.LANDED, FlightPhase.FAILED):
            self.land_seq_seen = self.agreement.land_seq
            if f.armed:
                return [Action("stop"), *self._enter(FlightPhase.LAND, now_s, f"land-all request {self.land_seq_seen}")]
            if ph in (FlightPhase.ARM, FlightPhase.TAKEOFF, FlightPhase.WAIT_START, FlightPhase.RUN, FlightPhase.HOLD):
                return self._enter(FlightPhase.LANDED, now_s, "land-all request while disarmed: staying on the ground")
        if ph == FlightPhase.HEALTH:
            return self._health(now_s, f)
        if ph == FlightPhase.MODE:
            if f.in_control_mode:
                return self._enter(FlightPhase.ARM, now_s, f"in {self.ap.control_mode_name}")
            if now_s - self.since_s > self.cfg.health_timeout_s:
                return self.fail(now_s, f"{self.ap.control_mode_name} not accepted within bridge.phases.health_timeout_s = "
                                 f"{self.cfg.health_timeout_s:g} s (ArduPilot needs the EKF's position)")  # fmt: skip
            if now_s >= self.next_s:
                self.next_s = now_s + self.retry_s
                out.append(Action("command", self.ap.set_control_mode()))
            return out
        if ph == FlightPhase.ARM:
            if f.armed:
                self.ground_z_m = f.z_m
                return [*self._enter(FlightPhase.TAKEOFF, now_s, "armed"), *self._takeoff_command(now_s)]
            if self.ap.mode_before_arm and not f.in_control_mode:
                return self.fail(now_s, f"left {self.ap.control_mode_name} before arming ({f.mode_name})")
            if now_s >= self.next_s:
                if self.arm_attempts >= self.max_arm_attempts:
                    return self.fail(now_s, f"not armed after {self.arm_attempts} attempts (bridge.max_arm_attempts)")
                self.arm_attempts += 1
                self.next_s = now_s + self.retry_s
                out.append(Action("command", self.ap.arm()))
            return out
        if ph == FlightPhase.TAKEOFF:
            if not f.armed:
                return self.fail(now_s, f"disarmed during the take-off ({f.mode_name})")
            if self._climbed(f) >= self.cfg.takeoff_alt_m - self.cfg.takeoff_tolerance_m:
                self.agreement.propose(int(now_s * 1e6), int(self.cfg.start_lead_s * 1e6))
                return self._enter(FlightPhase.WAIT_START, now_s, f"take-off altitude reached ({self._climbed(f):.2f} m "
                                   f"above the ground); ready, proposing to start at {self.agreement.start_us / 1e6:.3f} s")  # fmt: skip
            if now_s - self.since_s > self.cfg.takeoff_timeout_s:
                return [*self._enter(FlightPhase.LAND, now_s, f"take-off not done within bridge.phases.takeoff_timeout_s = "
                                     f"{self.cfg.takeoff_timeout_s:g} s ({self._climbed(f):.2f} m)")]  # fmt: skip
            if now_s >= self.next_s and self.takeoff_acked is False:
                if self.takeoff_tries >= 5:
                    return self._enter(FlightPhase.LAND, now_s, f"take-off command not accepted after {self.takeoff_tries} tries")
                out.extend(self._takeoff_command(now_s))
            return out
        if ph == FlightPhase.WAIT_START:
            if not f.armed:
                return self.fail(now_s, f"disarmed while waiting at the start ({f.mode_name})")
            a = self.agreement
            if a.due(int(now_s * 1e6)):
                self.handover_s = now_s
                return [*self._enter(FlightPhase.RUN, now_s, f"start time {a.start_us / 1e6:.3f} s confirmed by all "
                                     f"{a.n} vehicles: handing over"), Action("handover")]  # fmt: skip
            if now_s - self.since_s > self.cfg.agree_timeout_s:
                not_ready, not_confirmed = a.missing()
                why = (f"no confirmed start within bridge.phases.agree_timeout_s = {self.cfg.agree_timeout_s:g} s "
                       f"(not ready: {not_ready or 'none'}; not confirmed: {not_confirmed})")  # fmt: skip
                return self._enter(FlightPhase.LAND if self.cfg.on_timeout == "land" else FlightPhase.HOLD, now_s, why)
            if a.confirmed and not self.ap.mode_before_arm and now_s >= a.start_us / 1e6 - self.offboard_stream_s:
                out.append(Action("stream"))  # armed: PX4 takes OFFBOARD only with setpoints flowing
            return out
        if ph == FlightPhase.RUN:
            if self.cfg.run_s > 0 and now_s - self.handover_s >= self.cfg.run_s:
                nxt = FlightPhase.LAND if self.cfg.at_end == "land" else FlightPhase.HOLD
                return [Action("stop"), *self._enter(nxt, now_s, f"end of the run (bridge.phases.run_s = {self.cfg.run_s:g} s)")]
            return out
        if ph == FlightPhase.HOLD:
            if f.armed and not self._holding(f) and now_s >= self.next_s:
                self.next_s = now_s + self.retry_s
                out.append(Action("command", self.ap.hold()))
            return out
        if ph == FlightPhase.LAND:
            if not f.armed:
                return self._enter(FlightPhase.LANDED, now_s, f"disarmed ({f.mode_name})")
            if not self.ap.is_landing(f.custom_mode) and now_s >= self.next_s:
                self.next_s = now_s + self.retry_s
                out.append(Action("command", self.ap.land()))
            return out
        return out

    takeoff_tries: int = 0
    takeoff_acked: bool | None = None  # None: not sent; False: sent, not accepted yet; True: accepted

    def on_ack(self, command: int, result: int) -> None:
        if command == CMD_NAV_TAKEOFF and self.phase == FlightPhase.TAKEOFF:
            self.takeoff_acked = result == 0 or (False if self.takeoff_acked is None else self.takeoff_acked)

    def _takeoff_command(self, now_s: float) -> list[Action]:
        self.takeoff_acked = False
        self.takeoff_tries += 1
        self.next_s = now_s + self.retry_s
        return [Action("command", self.ap.takeoff(self.cfg.takeoff_alt_m, self._home_alt))]

    _home_alt: float | None = None

    def _climbed(self, f: Facts) -> float:
        if self.ground_z_m is None or f.z_m is None:
            return 0.0
        return self.ground_z_m - f.z_m

    def _holding(self, f: Facts) -> bool:
        return self.ap.is_holding(f.custom_mode)

    def _health(self, now_s: float, f: Facts) -> list[Action]:
        missing = []
        if f.system_status != MAV_STATE_STANDBY:
            missing.append(f"heartbeat system_status {f.system_status} (want STANDBY)")
        if f.sensors_ok is not True:
            missing.append("SYS_STATUS not heard" if f.sensors_ok is None else f"sensors unhealthy (bits {f.missing_sensors:#x})")
        out: list[Action] = []
        if self.ap.takeoff_needs_home and f.home_alt_m is None:
            missing.append("home position not heard")
            if now_s >= self.next_s:
                self.next_s = now_s + self.retry_s
                out.append(Action("command", Command(CMD_REQUEST_MESSAGE, (float(MSG_HOME_POSITION),))))
        if f.ekf_flags is not None and not f.ekf_flags & EKF_POS_HORIZ_ABS:
            missing.append("EKF has no absolute horizontal position")
        if f.z_m is None:
            missing.append("no LOCAL_POSITION_NED")
        if missing:
            if now_s - self.since_s > self.cfg.health_timeout_s:
                return self.fail(now_s, f"not healthy within bridge.phases.health_timeout_s = {self.cfg.health_timeout_s:g} s: "
                                 + "; ".join(missing))  # fmt: skip
            return out
        if f.prearm_ok is False:
            if self._prearm_since is None:
                self._prearm_since = now_s
                return [_log("pre-arm check bit clear in SYS_STATUS: waiting up to bridge.phases.prearm_wait_s = "
                             f"{self.cfg.prearm_wait_s:g} s, then trying to arm to hear why")]  # fmt: skip
            if now_s - self._prearm_since < self.cfg.prearm_wait_s:
                return []
        self._home_alt = f.home_alt_m
        nxt = FlightPhase.MODE if self.ap.mode_before_arm else FlightPhase.ARM
        home = f", home {f.home_alt_m:.2f} m AMSL" if f.home_alt_m is not None else ""
        return self._enter(nxt, now_s, f"healthy (status STANDBY, sensors ok{home})")

    def report(self) -> dict:
        a = self.agreement
        return {"phase": self.phase.label, "failure": self.failure, "arm_attempts": self.arm_attempts,
                "handover_s": self.handover_s, "start_s": a.start_us / 1e6 if a.start_us else None,
                "ready_mask": a.ready_mask, "confirmed_mask": a.confirmed_mask, "land_seq": a.land_seq,
                "timeline": list(self.timeline)}  # fmt: skip


def parse_phases(t) -> PhaseConfig:
    """``[bridge.phases]`` from its :class:`rdv_mav.config.reader.Table`."""
    d = PhaseConfig()
    cfg = PhaseConfig(
        enabled=t.boolean("enabled", d.enabled),
        takeoff_alt_m=t.number("takeoff_alt_m", d.takeoff_alt_m, gt=0.0),
        takeoff_tolerance_m=t.number("takeoff_tolerance_m", d.takeoff_tolerance_m, gt=0.0),
        takeoff_timeout_s=t.number("takeoff_timeout_s", d.takeoff_timeout_s, gt=0.0),
        health_timeout_s=t.number("health_timeout_s", d.health_timeout_s, gt=0.0),
        prearm_wait_s=t.number("prearm_wait_s", d.prearm_wait_s, ge=0.0),
        start_lead_s=t.number("start_lead_s", d.start_lead_s, gt=0.0),
        agree_timeout_s=t.number("agree_timeout_s", d.agree_timeout_s, gt=0.0),
        on_timeout=t.string("on_timeout", d.on_timeout, choices=("hold", "land")),
        run_s=t.number("run_s", d.run_s, ge=0.0),
        at_end=t.string("at_end", d.at_end, choices=("hold", "land")),
        announce_hz=t.number("announce_hz", d.announce_hz, gt=0.0),
        operator_host=t.string("operator_host", d.operator_host),
        operator_port=t.integer("operator_port", d.operator_port, ge=1, lt=65536),
        operator_system_id=t.integer("operator_system_id", d.operator_system_id, ge=1, lt=256),
    )
    t.done()
    if cfg.takeoff_tolerance_m >= cfg.takeoff_alt_m:
        raise t.fail("takeoff_tolerance_m", cfg.takeoff_tolerance_m, f"must be < takeoff_alt_m = {cfg.takeoff_alt_m:g}")
    return cfg


class ControlClock:
    """The bridge's own control time (``time_in_offboard_s``): the stretches of ticks in which it sent
    a control setpoint, each from its first to its last tick plus one period, on the autopilot's
    clock (ms). A tick without a control setpoint ends a stretch (``stop``); not the autopilot's
    time in the mode, which counts from whenever someone selected it."""

    def __init__(self, period_ms: float) -> None:
        self.period_ms = period_ms
        self.closed_ms = 0.0
        self.first_ms: int | None = None
        self.last_ms: int | None = None

    def tick(self, t_ms: int) -> None:
        if self.first_ms is None:
            self.first_ms = t_ms
        self.last_ms = t_ms

    def stop(self) -> None:
        if self.first_ms is not None:
            self.closed_ms += self.last_ms - self.first_ms + self.period_ms
            self.first_ms = None

    @property
    def seconds(self) -> float:
        open_ms = self.last_ms - self.first_ms + self.period_ms if self.first_ms is not None else 0.0
        return (self.closed_ms + open_ms) / 1000.0


# --- the RDV_PHASE link -----------------------------------------------------------------------------
PHASE_DROP_REASONS = ("wrong_source", "signature", "malformed", "wrong_sender", "future", "stale", "bounds")


class PhaseLink:
    """Receive side of RDV_PHASE for one bridge: signature (when a verifier is given), decoding,
    :func:`check_phase_message`, then the agreement. Every drop is counted by reason. The caller
    has done the address check (realtime: a graph neighbour's or the operator's address)."""

    def __init__(self, agreement: StartAgreement, system_ids: tuple[int, ...], operator_sysid: int, *,
                 verifier=None, verifier_epoch_us: int = 0, future_tol_us: int = 50_000,
                 max_lead_us: int = 3600 * 1_000_000, addresses=None) -> None:  # fmt: skip
        self.addresses = None if addresses is None else set(addresses)  # realtime: graph neighbours + operator
        self.agreement = agreement
        self.system_ids = tuple(system_ids)
        self.operator_sysid = operator_sysid
        self.verifier = verifier
        self.verifier_epoch_us = verifier_epoch_us
        self.future_tol_us = future_tol_us
        self.max_lead_us = max_lead_us
        self.last_t_us: dict[int, int] = {}
        self.drops = dict.fromkeys(PHASE_DROP_REASONS, 0)
        self.accepted = 0
        self.land_requests = 0
        self.peer_phase: dict[int, int] = {}  # vehicle id -> its last reported phase

    def admits(self, addr) -> bool:
        """Realtime: only a graph neighbour's configured address or the operator's (counted if not)."""
        if self.addresses is None or addr in self.addresses:
            return True
        self.drops["wrong_source"] += 1
        return False

    @staticmethod
    def encode(mav, plan: FlightPlan, vid: int, t_us: int) -> bytes:
        """This vehicle's RDV_PHASE at ``t_us`` (shared clock), packed with ``mav`` (not signed)."""
        a = plan.agreement
        flags = a.ready | (a.confirmed << 1) | ((plan.phase == FlightPhase.FAILED) << 2)
        msg = mav.rdv_phase_encode(t_us, a.start_us, a.ready_mask, a.confirmed_mask, a.land_seq, vid, int(plan.phase), flags)
        return msg.pack(mav)

    def message(self, frame: bytes, m, rx_us: int, verifier_rx_us: int | None = None) -> bool:
        """``frame``: the whole MAVLink 2 frame; ``m``: its decoded RDV_PHASE (pymavlink; or the parser's
        list of messages for it), None if it did not decode; ``rx_us``: now on the shared clock (the stamps' clock)."""
        if self.verifier is not None and not self.verifier.check(frame, (rx_us if verifier_rx_us is None else verifier_rx_us)
                                                                 + self.verifier_epoch_us):  # fmt: skip
            self.drops["signature"] += 1
            return False
        m = m[0] if isinstance(m, list) and len(m) == 1 else m  # the parser's list for one frame
        if m is None or isinstance(m, list) or m.get_type() != "RDV_PHASE":
            self.drops["malformed"] += 1
            return False
        src = frame[5]
        why = check_phase_message(m.vehicle_id, src, self.system_ids, self.operator_sysid, m.time_usec, m.start_usec,
                                  m.ready_mask, m.confirmed_mask, m.phase, rx_us, self.last_t_us.get(m.vehicle_id),
                                  future_tol_us=self.future_tol_us, max_lead_us=self.max_lead_us)  # fmt: skip
        if why is not None:
            self.drops[why] += 1
            return False
        self.last_t_us[m.vehicle_id] = m.time_usec
        self.accepted += 1
        if m.vehicle_id == 0:
            self.land_requests += m.land_seq > self.agreement.land_seq
            self.agreement.merge(0, 0, 0, m.land_seq)
            return True
        self.peer_phase[m.vehicle_id] = m.phase
        self.agreement.merge(m.start_usec, m.ready_mask, m.confirmed_mask, m.land_seq)
        return True

    def counts(self) -> dict:
        out = {"accepted": self.accepted, "dropped": dict(self.drops), "land_requests": self.land_requests}
        if self.verifier is not None:
            out["signing"] = self.verifier.counts()
        return out


def phase_verifier(key_dir, neighbours: dict[int, int], operator_sysid: int, log) -> Verifier | None:
    """Signing on (``key_dir``): a verifier with each graph neighbour's key (``neighbours``: system id
    -> vehicle id) and the operator's (``operator.key``, rdv-mav land) if it exists; else None."""
    if key_dir is None:
        return None
    keys = {sysid: read_key(neighbour_key_path(key_dir, j)) for sysid, j in neighbours.items()}
    op = operator_key_path(key_dir)
    if op.exists():
        keys[operator_sysid] = read_key(op)
    else:
        log(f"no {op}: land-all requests (rdv-mav land) cannot be verified and will be dropped; run rdv-mav keygen")
    return Verifier(keys)
