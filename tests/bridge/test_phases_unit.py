"""The flight-phase policy as pure logic (rdv_mav/bridge/supervisor/): the start agreement flooded over
a line graph, RDV_PHASE validation, and the phase machine against a fake autopilot feed."""

from __future__ import annotations

import math

from rdv_mav.bridge.autopilot import ArduPilotAdapter, Px4Adapter
from rdv_mav.bridge.supervisor.agreement import FlightPhase, StartAgreement, check_phase_message
from rdv_mav.bridge.supervisor.facts import Facts
from rdv_mav.bridge.supervisor.flight import FlightPlan, PhaseConfig

S = 1_000_000


def _flood(agents, edges):
    """One round: every vehicle sends what it knows to its graph neighbours (synchronously)."""
    snap = {a.vid: (a.start_us, a.ready_mask, a.confirmed_mask) for a in agents}
    for i, j in edges:
        for src, dst in ((i, j), (j, i)):
            agents[dst - 1].merge(src, *snap[src])


def test_agreement_over_a_line_graph_is_the_max_and_needs_every_confirmation():
    edges = [(1, 2), (2, 3)]  # 1 and 3 never hear each other directly
    agents = [StartAgreement(3, v, tuple(j for e in edges if v in e for j in e if j != v)) for v in (1, 2, 3)]
    agents[0].propose(10 * S, 5 * S)
    agents[2].propose(12 * S, 5 * S)
    for _ in range(3):
        _flood(agents, edges)
    assert not any(a.confirmed for a in agents)  # vehicle 2 is not ready: nobody may hand over
    assert not any(a.due(100 * S) for a in agents)
    agents[1].propose(11 * S, 5 * S)
    _flood(agents, edges)
    assert not agents[0].confirmed  # 1 knows every vehicle ready only after a second hop
    for _ in range(4):
        _flood(agents, edges)
    assert all(a.confirmed for a in agents)
    assert {a.start_us for a in agents} == {17 * S}  # max of 15, 16, 17 s
    assert not any(a.due(17 * S - 1) for a in agents) and all(a.due(17 * S) for a in agents)


def test_confirmations_of_an_older_start_do_not_count():
    a = StartAgreement(2, 1)
    a.propose(0, 5 * S)
    a.merge(2, 4 * S, 0b11, 0b10)  # vehicle 2 confirmed an older (smaller) start: not ours
    assert a.start_us == 5 * S and a.confirmed_mask == 0b01 and not a.confirmed
    a.merge(2, 5 * S, 0b11, 0b10)
    assert a.confirmed
    a.merge(2, 6 * S, 0b11, 0b00)  # a later start resets what was confirmed: only our own confirmation left
    assert a.start_us == 6 * S and a.confirmed_mask == 0b01 and not a.confirmed


def test_phase_message_validation():
    ids = (11, 12, 13)

    def why(vid=2, src=12, t=10 * S, start=15 * S, ready=0b011, conf=0b001, phase=4, now=10 * S, last=None):
        return check_phase_message(vid, src, ids, 250, t, start, ready, conf, phase, now, last,
                                   future_tol_us=50_000, max_age_us=2 * S, max_ahead_us=10 * S)  # fmt: skip

    assert why() is None
    assert why(vid=0, src=250) is None  # the operator
    assert why(vid=2, src=13) == "wrong_sender" and why(vid=4, src=14) == "wrong_sender" and why(vid=0, src=12) == "wrong_sender"
    assert why(t=10 * S + 60_000) == "future"
    assert why(last=10 * S) == "stale" and why(t=9 * S, last=10 * S) == "stale"
    assert why(ready=0b1000) == "bounds" and why(conf=0b100, ready=0b011) == "bounds" and why(phase=99) == "bounds"
    assert why(start=10 * S + 4000 * S) == "start_ahead" and why(start=9 * S) == "start_past"


class Feed:
    """A fake autopilot: what the daemon would have put into Facts."""

    def __init__(self, home=150.0):
        self.f = Facts()
        self.f.system_status = 3
        self.f.sys_status(0xFFFF | (1 << 28), 0xFFFF | (1 << 28))
        self.f.home_alt_m = home
        self.f.z_m = 0.0
        self.f.custom_mode = 0


def _commands(actions):
    return [a.command for a in actions if a.kind == "command"]


def test_px4_phases_from_the_ground_to_landed():
    cfg = PhaseConfig(enabled=True, takeoff_alt_m=5.0, run_s=10.0, at_end="land", start_lead_s=2.0)
    plan = FlightPlan(cfg, Px4Adapter(), StartAgreement(2, 1), retry_s=1.0, max_arm_attempts=3)
    feed = Feed()
    f = feed.f
    plan.step(0.0, f)
    assert plan.phase == FlightPhase.ARM
    cmds = _commands(plan.step(0.1, f))
    assert [c.command for c in cmds] == [400]
    f.armed = True
    acts = plan.step(0.5, f)
    (tk,) = _commands(acts)
    assert tk.command == 22 and tk.params[6] == 155.0  # AMSL: home 150 m + 5 m
    assert plan.phase == FlightPhase.TAKEOFF
    f.z_m = -4.8
    plan.step(3.0, f)
    assert plan.phase == FlightPhase.WAIT_START and plan.agreement.start_us == 5 * S
    # the other vehicle is not ready: no hand-over, no setpoint stream, even past the start time
    assert all(a.kind not in ("handover", "stream") for a in plan.step(6.0, f))
    plan.agreement.merge(2, 5 * S, 0b11, 0b10)
    assert [a.kind for a in plan.step(6.0, f)].count("handover") == 1 and plan.phase == FlightPhase.RUN
    assert plan.step(15.9, f) == []
    acts = plan.step(16.0, f)
    assert acts[0].kind == "stop" and plan.phase == FlightPhase.LAND
    assert [c.command for c in _commands(plan.step(16.1, f))] == [21]
    f.custom_mode = (4 << 16) | (6 << 24)
    assert _commands(plan.step(17.5, f)) == []  # landing: not asked again
    f.armed = False
    plan.step(25.0, f)
    assert plan.phase == FlightPhase.LANDED
    assert [p["phase"] for p in plan.timeline] == ["health", "arm", "takeoff", "wait_start", "run", "land", "landed"]


def test_px4_streams_hover_setpoints_only_armed_and_confirmed_before_the_start():
    cfg = PhaseConfig(enabled=True, start_lead_s=5.0)
    plan = FlightPlan(cfg, Px4Adapter(), StartAgreement(1, 1), offboard_stream_s=1.2)
    f = Feed().f
    plan.step(0.0, f)
    f.armed = True
    plan.step(0.0, f)
    f.z_m = -5.0
    plan.step(1.0, f)  # ready alone: start at 6 s, confirmed at once (one vehicle)
    assert plan.phase == FlightPhase.WAIT_START
    assert all(a.kind != "stream" for a in plan.step(4.7, f))
    assert any(a.kind == "stream" for a in plan.step(4.9, f))
    f.armed = False
    acts = plan.step(5.0, f)
    assert plan.phase == FlightPhase.FAILED and all(a.kind != "stream" for a in acts)


def test_ardupilot_enters_guided_before_arming_and_takes_off_relative():
    plan = FlightPlan(PhaseConfig(enabled=True, takeoff_alt_m=4.0), ArduPilotAdapter(), StartAgreement(1, 1))
    f = Feed(home=None).f
    plan.step(0.0, f)
    assert plan.phase == FlightPhase.MODE  # no home needed: ArduPilot's take-off is relative
    assert [c.params[1] for c in _commands(plan.step(0.1, f))] == [4.0]  # DO_SET_MODE GUIDED
    f.in_control_mode = True
    plan.step(0.2, f)
    plan.step(0.3, f)
    f.armed = True
    (tk,) = _commands(plan.step(0.4, f))
    assert tk.command == 22 and tk.params[6] == 4.0


def test_arming_is_bounded_and_ends_failed():
    plan = FlightPlan(PhaseConfig(enabled=True), Px4Adapter(), StartAgreement(1, 1), retry_s=1.0, max_arm_attempts=3)
    f = Feed().f
    sent, failed = 0, []
    for k in range(20):
        acts = plan.step(float(k), f)
        sent += sum(1 for c in _commands(acts) if c.command == 400)
        failed += [a for a in acts if a.kind == "failed"]
    assert sent == 3 and plan.phase == FlightPhase.FAILED and "3 attempts" in plan.failure
    assert [a.failure.value for a in failed] == ["not_armed"]  # one failure, typed (supervisor/failure.py)


def test_agreement_timeout_lands_and_names_the_missing_vehicle():
    cfg = PhaseConfig(enabled=True, agree_timeout_s=10.0, on_timeout="land")
    plan = FlightPlan(cfg, Px4Adapter(), StartAgreement(3, 1))
    f = Feed().f
    plan.step(0.0, f)
    f.armed = True
    plan.step(0.0, f)
    f.z_m = -5.0
    plan.step(1.0, f)
    plan.agreement.merge(2, plan.agreement.start_us, 0b011, 0)  # vehicle 3 never ready
    plan.step(10.9, f)
    assert plan.phase == FlightPhase.WAIT_START
    plan.step(11.1, f)
    assert plan.phase == FlightPhase.LAND and "not ready: [3]" in plan.timeline[-1]["why"]


def test_land_all_request_lands_from_any_flying_phase():
    plan = FlightPlan(PhaseConfig(enabled=True), Px4Adapter(), StartAgreement(1, 1))
    f = Feed().f
    plan.step(0.0, f)
    f.armed = True
    plan.step(0.0, f)
    assert plan.phase == FlightPhase.TAKEOFF
    plan.agreement.land.from_operator(1)
    acts = plan.step(1.0, f)
    assert acts[0].kind == "stop" and plan.phase == FlightPhase.LAND
    assert not math.isnan(plan.timeline[-1]["t_s"])


def test_phase_link_with_signing_drops_unsigned_and_foreign_keys_and_takes_the_operators():
    """Signing on: the land-all request counts only signed with operator.key (docs/phases.md)."""
    from rdv_mav.bridge.supervisor.agreement import PhaseLink
    from rdv_mav.mavlink import dialect as mavlink
    from rdv_mav.mavlink.signing import Signer, Verifier

    op_key, other_key = bytes(range(32)), bytes(range(1, 33))
    agreement = StartAgreement(3, 1)
    now = 1_800_000_000 * S

    def frame(key, t_us):
        mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        data = mav.rdv_phase_encode(t_us, 0, 0, 0, 1, 0, 0, 0).pack(mav)
        if key is not None:
            data = Signer(key, 0, lambda: t_us).sign(data)
        parser = mavlink.MAVLink(None)
        return data, parser.parse_buffer(data)[0]

    link = PhaseLink(agreement, (11, 12, 13), 250, verifier=Verifier({250: op_key, 12: other_key}))
    for key in (None, other_key):  # unsigned; signed with vehicle 2's key but claiming the operator
        data, m = frame(key, now)
        assert not link.message(data, m, now)
    assert link.drops["signature"] == 2 and agreement.land.operator_seq == 0
    data, m = frame(op_key, now + 1)
    assert link.message(data, m, now + 1) and agreement.land.operator_seq == 1 and link.land_requests == {"operator": 1}
    assert not link.message(data, m, now + 2)  # the same frame again: a replay
    assert agreement.land.operator_seq == 1


def test_hold_at_the_end_asks_for_the_autopilots_hold_until_it_shows():
    for ap, hold_mode, want in ((Px4Adapter(), (4 << 16) | (3 << 24), (1.0, 4.0, 3.0)), (ArduPilotAdapter(), 5, (1.0, 5.0, 0.0))):
        plan = FlightPlan(PhaseConfig(enabled=True, run_s=5.0, at_end="hold"), ap, StartAgreement(1, 1), retry_s=1.0)
        plan.phase, plan.handover_s, plan.handover_d = FlightPhase.RUN, 0.0, 0.0  # the run starts on both clocks (D192)
        f = Feed().f
        f.armed = True
        assert plan.step(4.9, f) == []
        acts = plan.step(5.0, f)
        assert acts[0].kind == "stop" and plan.phase == FlightPhase.HOLD
        (c,) = _commands(plan.step(5.1, f))
        assert c.command == 176 and c.params == want
        assert _commands(plan.step(5.5, f)) == []  # retried only every retry_s
        f.custom_mode = hold_mode
        assert _commands(plan.step(7.0, f)) == []  # holding: nothing more


# --- the daemon tells the plan when it stops commanding (the pause reaches the plan) ------------------
class _Capture:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, addr) -> None:
        self.sent.append(bytes(data))


class _NoTlog:
    records, segments = 0, 1

    def write(self, t_us: int, frame: bytes) -> None:
        pass


def _running_mission_bridge():
    """A phases bridge (configs/small_quad_mission.toml, PX4, lockstep) whose plan has handed over
    and whose controller is commanding; its transport captures what it would send."""
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.bridge.daemon import Bridge
    from rdv_mav.mavlink import dialect as mavlink
    from rdv_mav.scenarios.load import load_scenario
    from tests.conftest import ROOT

    sc = load_scenario(ROOT / "configs" / "small_quad_mission.toml")
    b = Bridge(sc, parse_bridge(sc), 0, clock="lockstep", out_dir="/nonexistent", log=lambda m: None)
    ap = _Capture()
    b.attach(ap, None, _NoTlog())
    mav = mavlink.MAVLink(None, srcSystem=b.sysid, srcComponent=1)

    def heartbeat(main_mode: int, status: int = 4) -> None:  # PX4 custom mode: main mode in bits 16-23
        b.feed(mavlink.MAVLink_heartbeat_message(2, 12, 129 | 128, main_mode << 16, status, 3).pack(mav), ("127.0.0.1", 1), "ap")

    heartbeat(6)  # armed, OFFBOARD: locks the autopilot's address
    b.flight.phase, b.flight.handover_s, b.flight.handover_d = FlightPhase.RUN, 0.0, 0.0
    b.assume_running("test: handed over")
    return b, ap, heartbeat


def test_a_pilot_taking_over_in_run_moves_the_plan_out_of_run_and_nothing_is_commanded():
    """Issue: FlightPlan.left_control was never called, so a paused vehicle's plan stayed in RUN (and its
    end of run or a land-all request could then command the vehicle a pilot had taken)."""
    b, ap, heartbeat = _running_mission_bridge()
    heartbeat(3)  # POSCTL, not a failsafe (status ACTIVE): someone else's decision
    assert b.phase.value == "paused"
    assert b.flight.phase == FlightPhase.HOLD
    last = b.flight.timeline[-1]
    assert last["phase"] == "hold" and "left the control mode, not by a failsafe" in last["why"], last
    assert b.partial_summary()["flight_phase"] == "hold"
    ap.sent.clear()
    b.flight.cfg = PhaseConfig(enabled=True, run_s=0.001)  # past its end of run: would have commanded LAND
    b.flight.agreement.land.from_operator(1)  # and a land-all request: neither overrides the pilot
    for k in range(5):
        b.step(1e9 + k)
    from rdv_mav.mavlink.fastcodec import msgid_v2

    assert 76 not in {msgid_v2(f) for f in ap.sent}, "a command went to a vehicle the pilot had taken over"


def test_a_failsafe_exit_keeps_the_plan_in_run_for_the_re_entry():
    b, ap, heartbeat = _running_mission_bridge()
    heartbeat(3, status=5)  # POSCTL by the autopilot's failsafe (CRITICAL): the bridge comes back
    assert b.phase.value == "recover" and b.flight.phase == FlightPhase.RUN
