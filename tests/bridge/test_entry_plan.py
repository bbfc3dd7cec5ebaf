"""The supervisor's control plan as pure logic (rdv_mav/bridge/supervisor/entry.py): the paper's
mid-air start on both autopilots, a pilot taking over, the autopilot's failsafe and the re-entry,
without processes or sockets (the same paths end to end: tests/bridge/test_bridge_failsafe.py)."""

from __future__ import annotations

from rdv_mav.bridge.autopilot import ArduPilotAdapter, Px4Adapter
from rdv_mav.bridge.links import CommandAcks
from rdv_mav.bridge.supervisor.actions import Do
from rdv_mav.bridge.supervisor.entry import EntryConfig, EntryCounters, EntryPlan, Phase
from rdv_mav.bridge.supervisor.failure import Failure

SYS, COMP = 1, 191
ARMED = 128 | 1
PX4_OFFBOARD, PX4_POSCTL = 6 << 16, 3 << 16
ACTIVE, CRITICAL = 4, 5
CMD_ARM = 400


class Vehicle:
    """The plan, and the daemon's side of it reduced to what the plan needs: commands recorded and their
    ACK rounds opened as the daemon's ``_command`` does."""

    def __init__(self, ap, **cfg) -> None:
        self.ap = ap
        self.acks = CommandAcks(SYS, COMP)
        self.counters = EntryCounters()
        self.plan = EntryPlan(ap, self.acks, EntryConfig(**cfg), self.counters)
        self.commands: list[int] = []
        self.kinds: list[Do] = []
        self.events: list[str] = []

    def run(self, actions) -> None:
        for a in actions:
            self.kinds.append(a.kind)
            if a.kind is Do.COMMAND:
                self.acks.start(a.command.command)
                self.acks.sent(a.command.command)
                self.commands.append(a.command.command)
            elif a.kind is Do.EVENT:
                self.events.append(a.text)
            elif a.kind is Do.HANDOVER:
                self.run(self.plan.handover(0.0))

    def step(self, now: float, link_fresh: bool = True, back_at: float = -1e9) -> None:
        self.run(self.plan.step(now, link_fresh, back_at, False))

    def ack(self, cmd: int, now: float, result: int = 0) -> bool:
        self.acks.offer(cmd, result, SYS, COMP)
        return self.plan.ack(cmd, result, now, False, False)

    def heartbeat(self, custom: int, armed: bool, status: int, now: float) -> None:
        self.run(self.plan.heartbeat(self.ap.heartbeat(custom, ARMED if armed else 1, status), now, False))


def _running_px4(**cfg) -> Vehicle:
    v = Vehicle(Px4Adapter(), **cfg)
    v.run(v.plan.enter(Phase.STREAM, 0.0))
    v.step(0.0)
    v.step(1.3)  # after bridge.offboard_stream_s (1.2 s) of hover setpoints: ARM
    v.step(1.3)  # sends ARM
    v.ack(400, 1.35)
    v.step(1.4)  # armed: OFFBOARD
    v.step(1.4)  # sends DO_SET_MODE
    v.ack(176, 1.45)
    v.step(1.5)
    assert v.plan.phase == Phase.RUN
    return v


def test_px4_streams_then_arms_then_asks_for_offboard_and_runs():
    v = Vehicle(Px4Adapter())
    v.run(v.plan.enter(Phase.STREAM, 0.0))
    v.step(0.5)
    assert v.plan.phase == Phase.STREAM and v.kinds == [Do.STREAM] and not v.plan.commanding()
    v.step(1.3)
    assert v.plan.phase == Phase.ARM
    v.step(1.3)
    v.step(1.8)  # within retry_s: not asked again
    v.step(2.31)
    assert v.commands == [400, 400]
    v.ack(400, 2.4)
    v.step(2.5)
    assert v.plan.phase == Phase.OFFBOARD
    v.step(2.5)
    assert v.commands[-1] == 176
    v.ack(176, 2.6)
    v.step(2.7)
    assert v.plan.phase == Phase.RUN and v.plan.commanding() and v.plan.ticking(False)
    assert Do.START in v.kinds and v.plan.in_control_mode()


def test_ardupilot_asks_for_guided_before_arming():
    v = Vehicle(ArduPilotAdapter())
    v.run(v.plan.enter(Phase.STREAM, 0.0))
    v.step(1.3)
    assert v.plan.phase == Phase.OFFBOARD
    v.step(1.3)
    v.ack(176, 1.4)
    v.step(1.5)
    assert v.plan.phase == Phase.ARM and v.commands == [176]
    v.step(1.5)
    v.ack(400, 1.6)
    v.step(1.7)
    assert v.plan.phase == Phase.RUN and v.commands == [176, 400]


def test_a_refused_arm_is_reported_only_while_arming():
    v = Vehicle(Px4Adapter())
    v.run(v.plan.enter(Phase.ARM, 0.0))
    v.step(0.0)
    assert v.ack(400, 0.1, result=4)  # DENIED while arming: the daemon reports it
    v.run(v.plan.enter(Phase.RUN, 1.0))
    assert not v.ack(400, 1.1, result=4)  # not waiting on it: not a refusal of ours


def test_a_pilot_taking_over_pauses_and_nothing_is_asked_again():
    v = _running_px4()
    n = len(v.commands)
    v.heartbeat(PX4_POSCTL, True, ACTIVE, 3.0)
    assert v.plan.phase == Phase.PAUSED and not v.plan.commanding() and v.plan.ticking(False)
    assert Do.PAUSE in v.kinds and "not by a failsafe" in v.events[-1]
    for t in (4.0, 10.0, 60.0):
        v.step(t)
    assert len(v.commands) == n  # the ground station's mode is never overridden


def test_a_heartbeat_older_than_the_offboard_ack_is_not_a_mode_change():
    v = _running_px4()
    v.heartbeat(PX4_POSCTL, True, ACTIVE, 1.46)  # 10 ms after the ACK: sent before the switch took effect
    assert v.plan.phase == Phase.RUN
    v.heartbeat(PX4_POSCTL, True, ACTIVE, 1.8)
    assert v.plan.phase == Phase.PAUSED


def test_px4_failsafe_keeps_commanding_and_returns_by_itself():
    v = _running_px4()
    v.heartbeat(PX4_POSCTL, True, CRITICAL, 3.0)  # the autopilot's offboard-loss failsafe
    assert v.plan.phase == Phase.RECOVER and v.plan.commanding() and v.counters.failsafe_exits == 1
    v.heartbeat(PX4_OFFBOARD, True, ACTIVE, 3.5)
    # it came back by itself: not a re-entry of the bridge's (offboard_reentries counts those)
    assert v.plan.phase == Phase.RUN and v.counters.autopilot_resumed == 1 and v.counters.offboard_reentries == 0


def test_px4_is_asked_for_offboard_once_the_link_is_back_for_resume_wait_s():
    v = _running_px4(resume_wait_s=1.5)
    v.heartbeat(PX4_POSCTL, True, CRITICAL, 3.0)
    v.step(4.0, link_fresh=False)
    v.step(4.0, link_fresh=True, back_at=3.9)
    assert v.plan.phase == Phase.RECOVER  # back only 0.1 s
    v.step(5.5, link_fresh=True, back_at=3.9)
    assert v.plan.phase == Phase.OFFBOARD and not v.plan.resuming


def test_ardupilot_failsafe_re_enters_by_the_safe_sequence_up_to_max_reentries():
    v = Vehicle(ArduPilotAdapter(), max_reentries=1)
    v.run(v.plan.enter(Phase.STREAM, 0.0))
    for t, ack in ((1.3, None), (1.3, None), (1.35, 176), (1.5, None), (1.5, None), (1.55, 400), (1.7, None)):
        v.step(t) if ack is None else v.ack(ack, t)
    assert v.plan.phase == Phase.RUN
    guided, loiter = ArduPilotAdapter.control_mode, 5
    v.heartbeat(guided, True, ACTIVE, 2.0)
    v.heartbeat(loiter, True, CRITICAL, 3.0)
    assert v.plan.phase == Phase.RECOVER and not v.plan.commanding()
    v.step(3.1, link_fresh=False)
    assert v.plan.phase == Phase.RECOVER
    v.step(3.2, link_fresh=True)
    assert v.plan.phase == Phase.STREAM and v.plan.reentries == 1
    for t, ack in ((4.5, None), (4.5, None), (4.55, 176), (4.7, None), (4.7, None), (4.75, 400), (4.9, None)):
        v.step(t) if ack is None else v.ack(ack, t)
    assert v.plan.phase == Phase.RUN and v.counters.offboard_reentries == 1
    v.heartbeat(guided, True, ACTIVE, 5.0)
    v.heartbeat(loiter, True, CRITICAL, 6.0)  # a second failsafe: bridge.max_reentries = 1 reached
    assert v.plan.phase == Phase.PAUSED and "max_reentries = 1 reached" in v.events[-1]


def test_disarmed_in_run_pauses_and_a_disarm_during_the_failsafe_stays_out():
    v = _running_px4()
    v.heartbeat(PX4_OFFBOARD, False, ACTIVE, 3.0)
    assert v.plan.phase == Phase.PAUSED and v.counters.disarmed_stops == 1
    v = _running_px4()
    v.heartbeat(PX4_POSCTL, True, CRITICAL, 3.0)
    v.heartbeat(PX4_POSCTL, False, CRITICAL, 3.5)
    assert v.plan.phase == Phase.PAUSED and v.plan.failsafe_mode is None and not v.plan.commanding()


def test_after_a_stall_with_re_entry_off_no_setpoint_before_a_fresh_heartbeat():
    v = _running_px4(reenter_after_failsafe=False)
    v.plan.stalled()
    assert not v.plan.commanding()
    v.heartbeat(PX4_OFFBOARD, True, ACTIVE, 3.0)
    assert v.plan.commanding()
    v = _running_px4(reenter_after_failsafe=True)
    v.plan.stalled()
    assert v.plan.commanding()  # re-entry on: PX4's return on the first setpoint is wanted


def test_the_geofence_stays_out_and_failure_ends_everything():
    v = _running_px4()
    v.heartbeat(PX4_POSCTL, True, CRITICAL, 3.0)
    v.run(v.plan.stay_out(3.1, "geofence breached"))
    assert v.plan.phase == Phase.PAUSED and v.plan.failsafe_mode is None and not v.plan.resuming
    acts = v.plan.fail("arming refused 10 times", 4.0, Failure.ARMING_REFUSED)
    assert v.plan.phase == Phase.FAILED and [a.kind for a in acts] == [Do.EVENT, Do.FAILED]
    assert acts[1].failure is Failure.ARMING_REFUSED and acts[1].failure.message.startswith("the autopilot refused to arm")
    assert not v.plan.ticking(False) and v.plan.step(5.0, True, -1e9, False) == []


def _arming_px4(max_arm_attempts: int) -> Vehicle:
    """PX4 in ARM after the hover stream (mid-air entry), ARM sent once."""
    v = Vehicle(Px4Adapter(), max_arm_attempts=max_arm_attempts)
    v.run(v.plan.enter(Phase.STREAM, 0.0))
    v.step(1.3)  # after bridge.offboard_stream_s: ARM
    v.step(1.3)
    assert v.plan.phase == Phase.ARM and v.commands == [CMD_ARM]
    return v


def test_arming_gives_up_after_max_attempts_under_the_one_retry_policy_naming_the_refusal():
    """D96: the mid-air entry and the flight plan share one give-up (Retry(retry_s, max_arm_attempts)):
    the failure names the autopilot's last refusal and its reason."""
    v = _arming_px4(3)
    facts = v.plan.facts
    for k, t in enumerate((2.3, 3.3), start=2):
        facts.arm_refusals, facts.arm_refusal = k - 1, "TEMPORARILY_REJECTED, the autopilot says 'baro stale'"
        v.step(t)
    assert v.commands == [CMD_ARM] * 3 and v.plan.phase == Phase.ARM
    facts.arm_refusals = 3
    v.step(3.5)  # not due yet (retry_s = 1 s after the third)
    assert v.plan.phase == Phase.ARM
    acts = v.plan.step(4.3, True, -1e9, False)
    failed = [a for a in acts if a.kind is Do.FAILED]
    assert v.plan.phase == Phase.FAILED and len(failed) == 1 and v.commands == [CMD_ARM] * 3
    assert failed[0].failure is Failure.ARMING_REFUSED
    assert "refused to arm 3 times in 3 attempts (last: TEMPORARILY_REJECTED, the autopilot says 'baro stale')" in failed[0].text


def test_arming_that_is_never_answered_is_bounded_too():
    """Before D96 an autopilot that never answered ARM was asked forever in the mid-air entry."""
    v = _arming_px4(2)
    v.step(2.3)
    acts = v.plan.step(3.3, True, -1e9, False)
    (failed,) = [a for a in acts if a.kind is Do.FAILED]
    assert failed.failure is Failure.NOT_ARMED and "no refusal came back" in failed.text and v.commands == [CMD_ARM] * 2


def test_refusals_of_an_earlier_entry_do_not_count_for_the_re_entry():
    v = _arming_px4(1)
    v.plan.facts.arm_refusals = 5  # refused during an earlier entry (before a failsafe)
    v.run(v.plan.enter(Phase.ARM, 1.3))
    v.step(1.3)
    acts = v.plan.step(2.4, True, -1e9, False)
    (failed,) = [a for a in acts if a.kind is Do.FAILED]
    assert failed.failure is Failure.NOT_ARMED


def test_a_bridge_that_finds_the_autopilot_landing_by_itself_never_takes_it_back():
    """D205: a (re)started bridge whose vehicle is armed in the failsafe's LAND or RTL stays out, on
    both autopilots: no ARM, no OFFBOARD/GUIDED, not even after the stream; and one back from a stall
    (RECOVER) does not re-enter over the autopilot's own landing either."""
    px4_land, px4_rtl = (4 << 16) | (6 << 24), (4 << 16) | (5 << 24)
    for ap, mode in ((Px4Adapter(), px4_land), (Px4Adapter(), px4_rtl), (ArduPilotAdapter(), 9), (ArduPilotAdapter(), 6)):
        v = Vehicle(ap)
        v.heartbeat(mode, True, CRITICAL, 0.0)  # heard while configuring (not yet in an entry phase)
        v.run(v.plan.enter(Phase.STREAM, 0.1))
        for k in range(30):
            v.step(0.1 + 0.1 * k)
        assert v.plan.phase == Phase.PAUSED and v.commands == [] and Do.STREAM not in v.kinds, (ap.label, mode, v.kinds)
        assert v.counters.autopilot_landing_left_alone == 1 and "landing it by itself" in v.events[0], v.events
    v = _running_px4()
    v.heartbeat(px4_land, True, CRITICAL, 2.0)  # the failsafe lands it while the bridge stalls: no resumption
    assert v.plan.phase == Phase.PAUSED and v.counters.autopilot_landing_left_alone == 1 and not v.plan.commanding()
    assert "landing the vehicle by itself" in v.events[-1], v.events
