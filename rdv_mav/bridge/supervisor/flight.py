"""The flight from the ground to landing (:class:`FlightPlan`), driven by what the autopilot reports
(docs/phases.md), and its config ``[bridge.phases]`` (:class:`PhaseConfig`).

Opt-in (``[bridge.phases] enabled = true``); off, the supervisor's entry plan keeps the paper's
mid-air frozen start (supervisor/entry.py). On, after the link is configured:

    HEALTH -> (ArduPilot: MODE GUIDED) -> ARM -> TAKEOFF -> WAIT_START -> RUN -> HOLD | LAND -> LANDED
    any phase -> FAILED (not healthy in time, arming refused max_arm_attempts times, disarmed early)

Pure logic, no I/O and no clock of its own: :meth:`FlightPlan.step` takes the time and the
:class:`~rdv_mav.bridge.supervisor.facts.Facts`, and returns
:class:`~rdv_mav.bridge.supervisor.actions.Action` s (send a command, stream hover setpoints, hand over
to the rendezvous controller, stop commanding); requests repeat under the one
:class:`~rdv_mav.bridge.supervisor.actions.Retry` policy. The start time is agreed with the other
vehicles through :class:`~rdv_mav.bridge.supervisor.agreement.StartAgreement`.

Times: ``now_s`` is seconds on the shared clock (realtime: Unix time; lockstep: the SITL's time
since boot): the agreed start and the timeline. Durations (``health_timeout_s``, ``prearm_wait_s``,
``takeoff_timeout_s``, ``agree_timeout_s``, ``run_s``) are counted on ``d_s``, the duration clock the
daemon passes (the autopilot's clock, rdv_mav/bridge/link/aptime.py; lockstep: the shared clock
itself), so that a simulator that falls behind the wall clock still flies ``run_s`` of its own time
(D192).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rdv_mav.bridge.autopilot.base import CMD_REQUEST_MESSAGE, MAV_STATE_STANDBY, AutopilotAdapter, Command
from rdv_mav.bridge.supervisor.actions import Action, Do, Retry, command, event
from rdv_mav.bridge.supervisor.agreement import FlightPhase, StartAgreement
from rdv_mav.bridge.supervisor.facts import EKF_POS_HORIZ_ABS, Facts
from rdv_mav.bridge.supervisor.failure import Failure, arming_failure

CMD_NAV_TAKEOFF = 22
MSG_HOME_POSITION = 242
TAKEOFF_TRIES = 5  # the take-off command not accepted this many times: land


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
    # the receive bounds of RDV_PHASE (docs/SECURITY.md, D102/D103)
    run_id: int = 0  # this run's id (rdv-mav swarm draws one per realtime run); 0: messages of any run taken
    max_message_age_s: float = 2.0  # an RDV_PHASE older than this (shared clock) is dropped as "old"
    max_start_ahead_s: float = 10.0  # a start later than ours must be at most this far ahead (>= start_lead_s)




def parse_phases(t: Any) -> PhaseConfig:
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
        run_id=t.integer("run_id", d.run_id, ge=0, lt=1 << 32),
        max_message_age_s=t.number("max_message_age_s", d.max_message_age_s, gt=0.0),
        max_start_ahead_s=t.number("max_start_ahead_s", d.max_start_ahead_s, gt=0.0),
    )
    t.done()
    if cfg.max_start_ahead_s < cfg.start_lead_s:
        raise t.fail("max_start_ahead_s", cfg.max_start_ahead_s, f"must be >= start_lead_s = {cfg.start_lead_s:g} "
                     "(a vehicle proposes to start start_lead_s after it is ready; its neighbours must accept that)")  # fmt: skip
    if cfg.takeoff_tolerance_m >= cfg.takeoff_alt_m:
        raise t.fail("takeoff_tolerance_m", cfg.takeoff_tolerance_m, f"must be < takeoff_alt_m = {cfg.takeoff_alt_m:g}")
    return cfg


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
    since_s: float = math.nan  # when the phase began (shared clock; nan: before the first step)
    ground_z_m: float | None = None  # local z when armed on the ground
    handover_s: float | None = None
    failure: str | None = None
    timeline: list[dict] = field(default_factory=list)
    takeoff_acked: bool | None = None  # None: not sent; False: sent, not accepted yet; True: accepted
    # the one retry policy (supervisor/actions.py): the phase's requests (restarted in each phase),
    # arming (bridge.max_arm_attempts) and the take-off command (TAKEOFF_TRIES)
    retry: Retry = field(init=False)
    arming: Retry = field(init=False)
    takeoff: Retry = field(init=False)
    _prearm_since: float | None = None  # on the duration clock
    d_s: float = math.nan  # now on the duration clock (the last step's)
    since_d: float = math.nan  # when the phase began, on the duration clock
    handover_d: float | None = None
    _refusals_before_arm: int = 0  # facts.arm_refusals before the first ARM request
    _home_alt: float | None = None
    rejoined: bool = False  # found flying in the control mode (a restarted bridge) and handed over again (D205)
    hands_off: bool = False  # found flying in the autopilot's own mode (a restarted bridge): never command it (D205)

    def __post_init__(self) -> None:
        self.retry = Retry(self.retry_s)
        self.arming = Retry(self.retry_s, self.max_arm_attempts)
        self.takeoff = Retry(self.retry_s, TAKEOFF_TRIES)

    @property
    def arm_attempts(self) -> int:
        return self.arming.attempts

    def _enter(self, phase: FlightPhase, now_s: float, why: str) -> list[Action]:
        self.phase = phase
        self.since_s = now_s
        self.since_d = self.d_s
        self.retry.restart()
        self.timeline.append({"t_s": now_s, "phase": phase.label, "why": why})
        return [event(f"phase {phase.label}: {why}")]

    def fail(self, now_s: float, why: str, kind: Failure = Failure.BRIDGE) -> list[Action]:
        if self.phase == FlightPhase.FAILED:
            return []
        self.failure = why
        return [*self._enter(FlightPhase.FAILED, now_s, why), Action(Do.FAILED, text=why, failure=kind)]

    # --- requests from outside -----------------------------------------------------------------
    def land_requested(self) -> bool:
        return bool(self.agreement.land.pending)

    def record(self, now_s: float, what: str) -> None:
        """An event of the mission that is not a phase change (a lost member): into the timeline, with
        ``"event": True`` and the phase it happened in."""
        self.timeline.append({"t_s": now_s, "phase": self.phase.label, "why": what, "event": True})

    def lost_member(self, now_s: float, why: str) -> list[Action]:
        """A vehicle of the group is lost and the policy lands (supervisor/lost.py): from RUN (stop
        commanding first) or HOLD; elsewhere nothing (before the hand-over the agreement times out)."""
        if self.phase == FlightPhase.RUN:
            return [Action(Do.STOP), *self._enter(FlightPhase.LAND, now_s, why)]
        if self.phase == FlightPhase.HOLD:
            return self._enter(FlightPhase.LAND, now_s, why)
        return []

    def left_control(self, now_s: float, why: str) -> list[Action]:
        """The daemon stopped commanding in RUN for its own reasons (pilot, disarmed): recorded only."""
        if self.phase != FlightPhase.RUN:
            return []
        return self._enter(FlightPhase.HOLD, now_s, why)

    # --- the machine ---------------------------------------------------------------------------
    def _elapsed(self) -> float:
        """Seconds in this phase, on the duration clock."""
        return self.d_s - self.since_d

    def step(self, now_s: float, f: Facts, d_s: float | None = None) -> list[Action]:
        """``d_s``: now on the duration clock (None: the shared clock, ``now_s``)."""
        self.d_s = now_s if d_s is None else d_s
        if math.isnan(self.since_s):
            self.since_s = now_s
            self.since_d = self.d_s
            self.timeline.append({"t_s": now_s, "phase": self.phase.label, "why": "start"})
        ph = self.phase
        if self.land_requested() and ph not in (FlightPhase.LAND, FlightPhase.LANDED, FlightPhase.FAILED):
            why = self.agreement.land.take()
            if f.armed:
                return [Action(Do.STOP), *self._enter(FlightPhase.LAND, now_s, str(why))]
            if ph in (FlightPhase.ARM, FlightPhase.TAKEOFF, FlightPhase.WAIT_START, FlightPhase.RUN, FlightPhase.HOLD):
                return self._enter(FlightPhase.LANDED, now_s, "land-all request while disarmed: staying on the ground")
        if ph == FlightPhase.HEALTH:
            return self._health(now_s, f)
        by_phase = self._BY_PHASE.get(ph)
        return by_phase(self, now_s, f) if by_phase is not None else []

    def _mode(self, now_s: float, f: Facts) -> list[Action]:
        out: list[Action] = []
        if f.in_control_mode:
            return self._enter(FlightPhase.ARM, now_s, f"in {self.ap.control_mode_name}")
        if self._elapsed() > self.cfg.health_timeout_s:
            return self.fail(now_s, f"{self.ap.control_mode_name} not accepted within bridge.phases.health_timeout_s = "
                             f"{self.cfg.health_timeout_s:g} s (ArduPilot needs the EKF's position)",
                             Failure.MODE_NOT_ACCEPTED)  # fmt: skip
        if self.retry.due(now_s):
            self.retry.sent(now_s)
            out.append(command(self.ap.set_control_mode()))
        return out

    def _arm(self, now_s: float, f: Facts) -> list[Action]:
        out: list[Action] = []
        if f.armed:
            self.ground_z_m = f.z_m
            return [*self._enter(FlightPhase.TAKEOFF, now_s, "armed"), *self._takeoff_command(now_s)]
        if self.ap.mode_before_arm and not f.in_control_mode:
            return self.fail(now_s, f"left {self.ap.control_mode_name} before arming ({f.mode_name})", Failure.DISARMED)
        if self.arming.due(now_s):
            if self.arming.attempts == 0:
                self._refusals_before_arm = f.arm_refusals
            if self.arming.exhausted:
                text, kind = arming_failure(self.arming.attempts, f.arm_refusals - self._refusals_before_arm, f.arm_refusal)
                return self.fail(now_s, text, kind)
            self.arming.sent(now_s)
            out.append(command(self.ap.arm()))
        return out

    def _takeoff(self, now_s: float, f: Facts) -> list[Action]:
        out: list[Action] = []
        if not f.armed:
            return self.fail(now_s, f"disarmed during the take-off ({f.mode_name})", Failure.DISARMED)
        if self._climbed(f) >= self.cfg.takeoff_alt_m - self.cfg.takeoff_tolerance_m:
            self.agreement.propose(int(now_s * 1e6), int(self.cfg.start_lead_s * 1e6))
            return self._enter(FlightPhase.WAIT_START, now_s, f"take-off altitude reached ({self._climbed(f):.2f} m "
                               f"above the ground); ready, proposing to start at {self.agreement.start_us / 1e6:.3f} s")  # fmt: skip
        if self._elapsed() > self.cfg.takeoff_timeout_s:
            return [*self._enter(FlightPhase.LAND, now_s, f"take-off not done within bridge.phases.takeoff_timeout_s = "
                                 f"{self.cfg.takeoff_timeout_s:g} s ({self._climbed(f):.2f} m)")]  # fmt: skip
        if self.takeoff.due(now_s) and self.takeoff_acked is False:
            if self.takeoff.exhausted:
                return self._enter(FlightPhase.LAND, now_s, f"take-off command not accepted after {self.takeoff.attempts} tries")
            out.extend(self._takeoff_command(now_s))
        return out

    def _wait_start(self, now_s: float, f: Facts) -> list[Action]:
        out: list[Action] = []
        if not f.armed:
            return self.fail(now_s, f"disarmed while waiting at the start ({f.mode_name})", Failure.DISARMED)
        a = self.agreement
        if a.due(int(now_s * 1e6)):
            self.handover_s = now_s
            self.handover_d = self.d_s
            a.freeze()  # the start used is final: a later one changes nothing (counted)
            return [*self._enter(FlightPhase.RUN, now_s, f"start time {a.start_us / 1e6:.3f} s confirmed by all "
                                 f"{a.n} vehicles: handing over"), Action(Do.HANDOVER)]  # fmt: skip
        if self._elapsed() > self.cfg.agree_timeout_s:
            not_ready, not_confirmed = a.missing()
            if not not_ready and not not_confirmed:
                state = f"confirmed by all, start at {a.start_us / 1e6:.3f} s not reached"
            else:
                state = f"not ready: {not_ready or 'none'}; not confirmed: {not_confirmed or 'none'}"
            why = f"no confirmed start within bridge.phases.agree_timeout_s = {self.cfg.agree_timeout_s:g} s ({state})"
            return self._enter(FlightPhase.LAND if self.cfg.on_timeout == "land" else FlightPhase.HOLD, now_s, why)
        if a.confirmed and not self.ap.mode_before_arm and now_s >= a.start_us / 1e6 - self.offboard_stream_s:
            out.append(Action(Do.STREAM))  # armed (checked above): PX4 takes OFFBOARD only with setpoints flowing
        return out

    def _run(self, now_s: float, f: Facts) -> list[Action]:
        out: list[Action] = []
        if self.cfg.run_s > 0 and self.handover_d is not None:
            ran = self.d_s - self.handover_d  # on the duration clock (the autopilot's in sim)
            if self.rejoined and self.agreement.group_start_us and self.handover_s is not None:
                ran += self.handover_s - self.agreement.group_start_us / 1e6  # re-joined: the group's run, not its own
            if ran < self.cfg.run_s:
                return out
            nxt = FlightPhase.LAND if self.cfg.at_end == "land" else FlightPhase.HOLD
            return [Action(Do.STOP), *self._enter(nxt, now_s, f"end of the run (bridge.phases.run_s = {self.cfg.run_s:g} s)")]
        return out

    def _hold(self, now_s: float, f: Facts) -> list[Action]:
        out: list[Action] = []
        if self.hands_off:
            return [] if f.armed else self._enter(FlightPhase.LANDED, now_s, f"disarmed ({f.mode_name})")
        if f.armed and not self._holding(f) and self.retry.due(now_s):
            self.retry.sent(now_s)
            out.append(command(self.ap.hold()))
        return out

    def _land(self, now_s: float, f: Facts) -> list[Action]:
        out: list[Action] = []
        if not f.armed:
            return self._enter(FlightPhase.LANDED, now_s, f"disarmed ({f.mode_name})")
        if not self.hands_off and not self.ap.is_landing(f.custom_mode) and self.retry.due(now_s):
            self.retry.sent(now_s)
            out.append(command(self.ap.land()))
        return out

    # the phases after HEALTH, each a method (functions here: called with the plan as ``self``)
    _BY_PHASE = {FlightPhase.MODE: _mode, FlightPhase.ARM: _arm, FlightPhase.TAKEOFF: _takeoff,
                 FlightPhase.WAIT_START: _wait_start, FlightPhase.RUN: _run, FlightPhase.HOLD: _hold,
                 FlightPhase.LAND: _land}  # fmt: skip

    def on_ack(self, command: int, result: int) -> None:
        if command == CMD_NAV_TAKEOFF and self.phase == FlightPhase.TAKEOFF:
            self.takeoff_acked = result == 0 or (False if self.takeoff_acked is None else self.takeoff_acked)

    def _takeoff_command(self, now_s: float) -> list[Action]:
        self.takeoff_acked = False
        self.takeoff.sent(now_s)
        return [command(self.ap.takeoff(self.cfg.takeoff_alt_m, self._home_alt))]

    def _climbed(self, f: Facts) -> float:
        if self.ground_z_m is None or f.z_m is None:
            return 0.0
        return self.ground_z_m - f.z_m

    def _holding(self, f: Facts) -> bool:
        return self.ap.is_holding(f.custom_mode)

    def _found_flying(self, now_s: float, f: Facts) -> list[Action]:
        """A bridge (re)started with its vehicle armed in the air (D205): in the control mode it re-joins
        (RUN, the run's end counted from now); in the autopilot's hold (where the plan's take-off ends, or a
        fence hold) it lands it (D243); in any other mode (the autopilot's failsafe LAND or RTL, a pilot's)
        it never takes the vehicle back: LAND (landing by itself) or HOLD, commanding nothing."""
        found = f"found the vehicle armed in the air in {f.mode_name} (a restarted bridge)"
        if f.in_control_mode:
            self.handover_s, self.handover_d, self.rejoined = now_s, self.d_s, True
            self.agreement.freeze()
            return [*self._enter(FlightPhase.RUN, now_s, f"{found}: re-joining, handing over"), Action(Do.HANDOVER)]
        if self._holding(f):  # the plan's own hold (the take-off's end, a fence hold): nobody would ever land it (D243)
            return self._enter(FlightPhase.LAND, now_s, f"{found}: {self.ap.label}'s hold, which nothing ends by itself: "
                               "landing it (a restarted bridge does not re-join from a hold)")  # fmt: skip
        self.hands_off = True
        landing = self.ap.landing_by_itself(f.custom_mode)
        why = f"{found}: {self.ap.label}'s own {'landing' if landing else 'mode'}, not taking it back"
        return self._enter(FlightPhase.LAND if landing else FlightPhase.HOLD, now_s, why)

    def _health(self, now_s: float, f: Facts) -> list[Action]:
        if f.armed:
            return self._found_flying(now_s, f)
        started = self.agreement.group_started
        if started is not None:
            return self._enter(FlightPhase.LANDED, now_s, f"the group handed over before this bridge was up ({started}): "
                               "not taking off alone")  # fmt: skip
        missing = []
        if f.system_status != MAV_STATE_STANDBY:
            missing.append(f"heartbeat system_status {f.system_status} (want STANDBY)")
        if f.sensors_ok is not True:
            missing.append("SYS_STATUS not heard" if f.sensors_ok is None else f"sensors unhealthy (bits {f.missing_sensors:#x})")
        out: list[Action] = []
        if self.ap.takeoff_needs_home and f.home_alt_m is None:
            missing.append("home position not heard")
            if self.retry.due(now_s):
                self.retry.sent(now_s)
                out.append(command(Command(CMD_REQUEST_MESSAGE, (float(MSG_HOME_POSITION),))))
        if f.ekf_flags is not None and not f.ekf_flags & EKF_POS_HORIZ_ABS:
            missing.append("EKF has no absolute horizontal position")
        if f.z_m is None:
            missing.append("no LOCAL_POSITION_NED")
        if missing:
            if self._elapsed() > self.cfg.health_timeout_s:
                return self.fail(now_s, f"not healthy within bridge.phases.health_timeout_s = {self.cfg.health_timeout_s:g} s: "
                                 + "; ".join(missing), Failure.NOT_HEALTHY)  # fmt: skip
            return out
        if f.prearm_ok is False:
            if self._prearm_since is None:
                self._prearm_since = self.d_s
                return [event("pre-arm check bit clear in SYS_STATUS: waiting up to bridge.phases.prearm_wait_s = "
                             f"{self.cfg.prearm_wait_s:g} s, then trying to arm to hear why")]  # fmt: skip
            if self.d_s - self._prearm_since < self.cfg.prearm_wait_s:
                return []
        self._home_alt = f.home_alt_m
        nxt = FlightPhase.MODE if self.ap.mode_before_arm else FlightPhase.ARM
        home = f", home {f.home_alt_m:.2f} m AMSL" if f.home_alt_m is not None else ""
        return self._enter(nxt, now_s, f"healthy (status STANDBY, sensors ok{home})")

    def report(self) -> dict:
        a = self.agreement
        return {"phase": self.phase.label, "failure": self.failure, "arm_attempts": self.arm_attempts,
                "handover_s": self.handover_s, "start_s": a.start_us / 1e6 if a.start_us else None,
                "ready_mask": a.ready_mask, "confirmed_mask": a.confirmed_mask, "land_seq": a.land.operator_seq,
                "land": a.land.report(), "agreement": a.report(), "timeline": list(self.timeline)}  # fmt: skip
