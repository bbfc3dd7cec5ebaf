"""The supervisor's control plan (:class:`EntryPlan`): from the autopilot's first heartbeat to the
rendezvous controller commanding, and what happens when it stops (docs/bridge.md, D22).

    WAIT_HEARTBEAT -> CONFIGURE -> STREAM -> ARM -> OFFBOARD -> RUN      (PX4: stream, arm, OFFBOARD)
                                  STREAM -> OFFBOARD -> ARM -> RUN       (ArduPilot: GUIDED before arming)
    RUN -> PAUSED    the mode was changed by someone else, the vehicle disarmed, the geofence tripped:
                     the bridge stays out (never re-requests a mode someone else chose)
    RUN -> RECOVER   left the control mode by the autopilot's own failsafe: PX4 returns by itself when
                     setpoints resume (asked for after bridge.resume_wait_s); ArduPilot re-enters by
                     the safe sequence (STREAM, GUIDED, ARM) once the link is back; never when the
                     autopilot is landing (LAND, RTL) by itself, and neither does an entry that finds
                     the vehicle armed so (a restarted bridge): PAUSED (D205)
    CONFIGURE -> FLIGHT  with bridge.phases: the flight plan (flight.py) has the autopilot fly; its
                     hand-over enters OFFBOARD (PX4) or RUN (ArduPilot, already GUIDED and armed)
    any -> FAILED    not armed after bridge.max_arm_attempts ARM requests (refused, or unanswered)

Pure logic: takes the time (monotonic s), the heartbeat as the adapter decoded it and the ACKs
(:class:`~rdv_mav.bridge.links.CommandAcks`), and returns
:class:`~rdv_mav.bridge.supervisor.actions.Action` s; ARM and the control mode repeat under the one
:class:`~rdv_mav.bridge.supervisor.actions.Retry` policy. The daemon carries the actions out and
does the link set-up of CONFIGURE (stream rates, parameters, the frame origin). Owns the control
phase, the failsafe re-entry state and the heartbeat/ACK ordering guards.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from rdv_mav.bridge.autopilot.base import AutopilotAdapter, Heartbeat
from rdv_mav.bridge.links import ACCEPTED, CommandAcks
from rdv_mav.bridge.supervisor.actions import Action, Do, Retry, command, event, note
from rdv_mav.bridge.supervisor.facts import Facts
from rdv_mav.bridge.supervisor.failure import Failure, arming_failure

ACK_HEARTBEAT_GRACE_S = 0.25  # heartbeats this soon after an ACK may predate what the ACK confirmed
CMD_ARM, CMD_DO_SET_MODE = 400, 176


class Phase(Enum):
    WAIT_HEARTBEAT = "wait_heartbeat"
    CONFIGURE = "configure"
    STREAM = "stream"
    ARM = "arm"
    OFFBOARD = "offboard"
    RUN = "run"
    PAUSED = "paused"  # someone else changed the mode: we stay out
    RECOVER = "recover"  # left OFFBOARD through the autopilot's failsafe: wait for the link, then re-enter
    FAILED = "failed"  # not armed after bridge.max_arm_attempts requests: nothing more is tried
    FLIGHT = "flight"  # bridge.phases: the flight plan (supervisor/flight.py) decides, the autopilot flies


RECOVERY_PHASES = (Phase.RECOVER, Phase.STREAM, Phase.ARM, Phase.OFFBOARD)  # while failsafe_mode is set
ENTRY_PHASES = (Phase.STREAM, Phase.ARM, Phase.OFFBOARD)  # the hover stream runs in these


@dataclass(frozen=True)
class EntryConfig:
    """The bridge settings the plan reads (docs/config.md, [bridge])."""

    retry_s: float = 1.0
    offboard_stream_s: float = 1.2
    resume_wait_s: float = 1.5
    reenter_after_failsafe: bool = True
    max_reentries: int = 3
    max_arm_attempts: int = 10


@dataclass
class EntryCounters:
    failsafe_exits: int = 0
    offboard_reentries: int = 0
    autopilot_resumed: int = 0
    disarmed_stops: int = 0
    autopilot_landing_left_alone: int = 0  # found the autopilot landing (LAND/RTL) by itself: not taken back (D205)


class EntryPlan:
    def __init__(self, ap: AutopilotAdapter, acks: CommandAcks, cfg: EntryConfig, counters: EntryCounters,
                 facts: Facts | None = None) -> None:  # fmt: skip
        """``facts``: what the autopilot said (the arming refusals the give-up names), shared with the flight plan."""
        self.ap, self.acks, self.cfg, self.counters = ap, acks, cfg, counters
        self.facts = facts if facts is not None else Facts()
        self.phase = Phase.WAIT_HEARTBEAT
        self.since = 0.0  # monotonic s the phase began
        self.retry = Retry(cfg.retry_s)  # the control mode's request, restarted in each phase
        self.arming = Retry(cfg.retry_s, cfg.max_arm_attempts)  # ARM, restarted in each ARM phase
        self._refusals_before_arm = 0  # facts.arm_refusals when this ARM phase began
        self.failsafe_mode: int | None = None  # the mode the failsafe left us in (recovery)
        self.reentries = 0
        self.resuming = False  # PX4 failsafe exit: still commanding, waiting for the autopilot to return by itself
        self.await_heartbeat = False  # after a stall with re-entry off: no setpoint before a fresh heartbeat
        self.hb_mode: int | None = None  # the control mode as last known (the heartbeat's, or an ACK's)
        self.hb_armed = False
        self.arm_ack_at = -1e9
        self.offboard_ack_at = -1e9

    # --- what the daemon asks ------------------------------------------------------------------
    def commanding(self) -> bool:
        """Control setpoints go out in RUN, and while PX4's failsafe waits for them to come back."""
        if self.await_heartbeat:
            return False
        return self.phase == Phase.RUN or (self.resuming and self.phase == Phase.RECOVER)

    def ticking(self, powered_off: bool) -> bool:
        """The control tick runs (and the neighbour state goes out) once flying, also while paused or
        recovering from a failsafe; setpoints go out only in RUN."""
        if powered_off:
            return False
        return self.phase in (Phase.RUN, Phase.PAUSED, Phase.RECOVER) or self.failsafe_mode is not None

    def in_control_mode(self) -> bool:
        return self.hb_mode is not None and self.ap.is_control_mode(self.hb_mode)

    def arm_grace(self, now: float) -> bool:
        """A heartbeat now may predate the arming an ACK confirmed (it says disarmed: not believed yet)."""
        return self.hb_armed and now - self.arm_ack_at < ACK_HEARTBEAT_GRACE_S

    # --- transitions ---------------------------------------------------------------------------
    def enter(self, phase: Phase, now: float, why: str = "") -> list[Action]:
        """``why``: for PAUSED, what made the bridge stop commanding (returned as a PAUSE for the flight plan)."""
        if phase == Phase.ARM:
            self.acks.start(CMD_ARM)  # an ACK from an earlier entry must not count for this one
            self.arming.restart()
            self._refusals_before_arm = self.facts.arm_refusals
        elif phase == Phase.OFFBOARD:
            self.acks.start(CMD_DO_SET_MODE)
        self.phase = phase
        self.since = now
        self.retry.restart()
        return [Action(Do.PAUSE, text=why)] if phase == Phase.PAUSED else []

    def stay_out(self, now: float, why: str) -> list[Action]:
        """Stop commanding for good (the geofence, a refusal of the re-entry): no recovery pending."""
        self.failsafe_mode = None
        self.resuming = False
        return self.enter(Phase.PAUSED, now, why)

    def start_running(self, how: str, now: float) -> list[Action]:
        """In the control mode and armed: the controller's setpoints go out from the next tick."""
        out = [note(f"{self.ap.control_mode_name} {how}; running the rendezvous controller")]
        if self.failsafe_mode is not None:
            self.counters.offboard_reentries += 1
            out.append(event(f"re-entered {self.ap.control_mode_name} after the failsafe"))
            self.failsafe_mode = None
        self.hb_mode = self.ap.control_mode
        self.enter(Phase.RUN, now)
        out.append(Action(Do.START))
        return out

    def fail(self, text: str, now: float, kind: Failure) -> list[Action]:
        self.enter(Phase.FAILED, now)
        return [event(f"giving up: {text}"), Action(Do.FAILED, text=text, failure=kind)]

    def handover(self, now: float) -> list[Action]:
        """The flight plan hands over: ArduPilot is GUIDED and armed already; PX4 has hover setpoints
        flowing and is asked for OFFBOARD (RUN on its ACK)."""
        if self.ap.mode_before_arm:
            return self.start_running("entered and armed before the take-off", now)
        return self.enter(Phase.OFFBOARD, now)

    def stalled(self) -> None:
        """The loop stalled: the autopilot may have failed over without a heartbeat saying so yet, and
        PX4 returns to OFFBOARD on the first setpoint: with re-entry off, wait for a fresh heartbeat."""
        if self.phase == Phase.RUN and not self.cfg.reenter_after_failsafe:
            self.await_heartbeat = True

    # --- the autopilot's answers -----------------------------------------------------------------
    def ack(self, cmd: int, result: int, now: float, flight_arming: bool, flight_moding: bool) -> bool:
        """Our own COMMAND_ACK; ``flight_*``: the flight plan is arming / asking for the mode. Returns
        True if it refuses a request this plan (or the flight plan) is waiting on (the refusal is to be
        reported)."""
        arming = self.phase == Phase.ARM or (self.phase == Phase.FLIGHT and flight_arming)
        if result in (0, 5):  # ACCEPTED, IN_PROGRESS
            if cmd == CMD_ARM and arming:
                self.hb_armed = True  # the ACK counts as armed; the next heartbeat may predate it
                self.arm_ack_at = now
            return False
        moding = self.phase == Phase.OFFBOARD or (self.phase == Phase.FLIGHT and flight_moding)
        return (cmd == CMD_ARM and arming) or (cmd == CMD_DO_SET_MODE and moding)

    def heartbeat(self, hb: Heartbeat, now: float, fence_breached: bool) -> list[Action]:
        """Our autopilot's heartbeat (not a power-off): what it changes for the control phase."""
        mode, armed, in_offboard = hb.custom_mode, hb.armed, hb.in_control_mode
        self.await_heartbeat = False
        out: list[Action] = []
        if not in_offboard and self.phase == Phase.RUN and now - self.offboard_ack_at < ACK_HEARTBEAT_GRACE_S:
            return out  # sent before the OFFBOARD the ACK confirmed took effect: the next heartbeat tells
        if not armed and self.arm_grace(now):
            return out  # sent before the arming the ACK confirmed
        name = self.ap.mode_name(mode)
        if armed and self.phase in RECOVERY_PHASES and self.ap.landing_by_itself(mode):
            # a restarted bridge (or one back from a stall) finds the autopilot's own landing: never take it back (D205)
            self.counters.autopilot_landing_left_alone += 1
            out = [event(f"the vehicle is armed in {name}: {self.ap.label} is landing it by itself; not taking it back "
                         f"(no {self.ap.control_mode_name} over the autopilot's own landing), staying out", mode),
                   *self.stay_out(now, "the autopilot is landing the vehicle by itself")]  # fmt: skip
        elif self.phase == Phase.RUN and self.in_control_mode() and not in_offboard:
            out = self._left_control_mode(hb, now, fence_breached)
        elif self.phase == Phase.RUN and not armed:
            # e.g. ArduPilot auto-disarmed on the ground and still reports GUIDED: never stream to a disarmed vehicle
            self.counters.disarmed_stops += 1
            out = [event(f"the vehicle is disarmed in {name}: stopped sending setpoints, not re-arming", mode),
                   *self.enter(Phase.PAUSED, now, "the vehicle is disarmed")]  # fmt: skip
        elif self.failsafe_mode is not None and self.phase in RECOVERY_PHASES and in_offboard and armed \
                and self.ap.resumes_control_by_itself:  # fmt: skip
            self.counters.autopilot_resumed += 1
            out = [event(f"{self.ap.label} returned to {self.ap.control_mode_name} by itself after its failsafe; "
                         "commanding as before", mode)]  # fmt: skip
            self.failsafe_mode = None
            self.resuming = False
            out += self.start_running("resumed by the autopilot", now)
        elif self.failsafe_mode is not None and self.phase in RECOVERY_PHASES and not armed:
            out = [event(f"the vehicle was disarmed during the failsafe ({name}): staying out", mode),
                   *self.stay_out(now, "disarmed during the failsafe")]  # fmt: skip
        elif self.failsafe_mode is not None and self.phase in RECOVERY_PHASES and not in_offboard and not hb.failsafe \
                and mode != self.failsafe_mode:  # fmt: skip
            out = [event(f"mode changed to {name} during the re-entry, failsafe over: someone else has the vehicle; "
                         "staying out", mode),
                   *self.stay_out(now, "mode changed during the re-entry: someone else has the vehicle")]  # fmt: skip
        self.hb_mode, self.hb_armed = mode, armed
        return out

    def _left_control_mode(self, hb: Heartbeat, now: float, fence_breached: bool) -> list[Action]:
        """We were flying in the control mode and the heartbeat says we are not. Only the autopilot's own
        failsafe (heartbeat system_status CRITICAL) lets us come back, and only while armed; anything
        else is a pilot's or ground station's decision (docs/decisions.md D22)."""
        mode, c = hb.custom_mode, self.cfg
        cm = self.ap.control_mode_name
        name = f"{self.ap.mode_name(mode)}, custom_mode {mode}"
        if not hb.failsafe:
            return [event(f"left {cm} ({name}), not by a failsafe: stopped sending setpoints, not re-entering", mode),
                    *self.enter(Phase.PAUSED, now, "left the control mode, not by a failsafe")]  # fmt: skip
        self.counters.failsafe_exits += 1
        why = None
        if not c.reenter_after_failsafe:
            why = "bridge.reenter_after_failsafe = false"
        elif not hb.armed:
            why = "the failsafe disarmed the vehicle"
        elif self.reentries >= c.max_reentries:
            why = f"bridge.max_reentries = {c.max_reentries} reached"
        elif fence_breached:
            why = "the geofence was breached (bridge/geofence.py): never back in after a breach"
        elif self.ap.landing_by_itself(mode):  # D205: never over the autopilot's own landing
            self.counters.autopilot_landing_left_alone += 1
            why = f"{self.ap.label} is landing the vehicle by itself"
        if why:
            return [event(f"left {cm} by the autopilot's failsafe ({name}); staying out: {why}", mode),
                    *self.enter(Phase.PAUSED, now, "left the control mode by the autopilot's failsafe, staying out")]  # fmt: skip
        self.failsafe_mode = mode
        if self.ap.resumes_control_by_itself:
            # PX4 goes back to OFFBOARD by itself once setpoints arrive again (docs/autopilot-facts.md): keep
            # commanding; ask explicitly only if it has not come back bridge.resume_wait_s after the link is good
            self.reentries += 1
            self.resuming = True
            out = [event(f"left {cm} by the autopilot's failsafe ({name}); still commanding: {self.ap.label} returns "
                         "by itself when setpoints resume", mode)]  # fmt: skip
        else:
            out = [event(f"left {cm} by the autopilot's failsafe ({name}); will re-enter by the safe sequence (stream, "
                         f"{cm} and arm) once the link is back", mode)]  # fmt: skip
        self.enter(Phase.RECOVER, now)
        return out

    # --- one pass --------------------------------------------------------------------------------
    def step(self, now: float, link_fresh: bool, link_back_at: float, pre_release: bool) -> list[Action]:
        """The entry and re-entry steps at ``now``; ``pre_release``: lockstep, in RUN before the first
        tick (the hover stream continues until the SITL releases the vehicles)."""
        ph, c = self.phase, self.cfg
        if ph == Phase.RECOVER:
            if self.resuming:
                if link_fresh and now - max(self.since, link_back_at) > c.resume_wait_s:
                    self.resuming = False
                    return [event(f"{self.ap.label} has not returned to {self.ap.control_mode_name} by itself "
                                  f"{c.resume_wait_s:g} s into the failsafe: asking for it"),
                            *self.enter(Phase.OFFBOARD, now)]  # fmt: skip
            elif link_fresh:
                self.reentries += 1
                return [event(f"re-entry {self.reentries}: streaming setpoints before asking for "
                              f"{self.ap.control_mode_name} again"), *self.enter(Phase.STREAM, now)]  # fmt: skip
            return []
        if ph not in ENTRY_PHASES and not (ph == Phase.RUN and pre_release):
            return []
        if self.hb_armed and self.ap.landing_by_itself(self.hb_mode):  # as last heard, also before this phase (D205)
            self.counters.autopilot_landing_left_alone += 1
            return [event(f"the vehicle is armed in {self.ap.mode_name(self.hb_mode or 0)}: {self.ap.label} is landing "
                          "it by itself; not taking it back, staying out", self.hb_mode),
                    *self.stay_out(now, "the autopilot is landing the vehicle by itself")]  # fmt: skip
        out = [Action(Do.STREAM)]  # 50 Hz hover setpoints before the controller runs
        # PX4: stream, arm, OFFBOARD. ArduPilot: stream, GUIDED, arm (arming needs GUIDED's position check,
        # and an armed vehicle left on the ground auto-disarms: docs/autopilot-facts.md)
        mode_first = self.ap.mode_before_arm
        if ph == Phase.STREAM and now - self.since >= c.offboard_stream_s:
            out += self.enter(Phase.OFFBOARD if mode_first else Phase.ARM, now)
        elif ph == Phase.ARM:
            if self.acks.result(CMD_ARM) == ACCEPTED or self.hb_armed:
                out += self.start_running("and armed", now) if mode_first else self.enter(Phase.OFFBOARD, now)
            elif self.arming.due(now):
                if self.arming.exhausted:
                    refused = self.facts.arm_refusals - self._refusals_before_arm
                    text, kind = arming_failure(self.arming.attempts, refused, self.facts.arm_refusal)
                    return out + self.fail(text, now, kind)
                self.arming.sent(now)
                out.append(command(self.ap.arm()))
        elif ph == Phase.OFFBOARD:
            if self.acks.result(CMD_DO_SET_MODE) == ACCEPTED:
                # from the ACK on we are in the control mode: a mode change before the next heartbeat must count
                self.hb_mode = self.ap.control_mode
                self.offboard_ack_at = now
                out += self.enter(Phase.ARM, now) if mode_first and not self.hb_armed else self.start_running("accepted", now)
            elif self.retry.due(now):
                self.retry.sent(now)
                out.append(command(self.ap.set_control_mode()))
        return out
