"""The autopilot watch (rdv_mav/bridge/autopilot/watch.py) and the STATUSTEXT/refusal log it feeds
(rdv_mav/bridge/statustext.py, ``AutopilotVoice``) as pure logic: real pymavlink messages in, Actions
out, nothing sent (the watch has no socket; the daemon carries its Actions out). The same paths end to
end: tests/bridge/test_bridge_autopilots.py, test_bridge_params.py, test_timesync.py."""

from __future__ import annotations

from rdv_mav.bridge.autopilot.params import ParamSet
from rdv_mav.bridge.config import parse_bridge
from rdv_mav.bridge.daemon import Bridge
from rdv_mav.bridge.statustext import REASON_WAIT_S, AutopilotVoice
from rdv_mav.bridge.supervisor.actions import Do
from rdv_mav.bridge.supervisor.entry import Phase
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.scenarios.load import load_scenario
from tests.conftest import ROOT

CMD_ARM = 400
MAV_RESULT_DENIED, MAV_RESULT_TEMPORARILY_REJECTED = 2, 1
MAV_STATE_ACTIVE, MAV_STATE_POWEROFF = 4, 7
COMP_ONBOARD = 191


def _bridge(*overrides: str) -> Bridge:
    """Vehicle 1 of the small mission in lockstep, no sockets: its watch is the one under test."""
    sc = load_scenario(ROOT / "configs" / "small_quad_mission.toml", list(overrides))
    return Bridge(sc, parse_bridge(sc), 0, clock="lockstep", out_dir="/nonexistent", log=lambda m: None)


def _hb(custom_mode: int = 0, armed: bool = False, status: int = MAV_STATE_ACTIVE) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(2, 12, 1 | (128 if armed else 0), custom_mode, status, 3)


def kinds(actions) -> list[Do]:
    return [a.kind for a in actions]


def test_the_first_heartbeat_says_found_and_fills_the_facts_and_sends_nothing():
    b = _bridge()
    w = b.watch
    out = w.message("HEARTBEAT", _hb(6 << 16, armed=True), 1.0)
    assert kinds(out) == [Do.NOTE, Do.FOUND]
    assert "autopilot sysid 1 found (PX4)" in out[0].text
    f = w.facts
    assert f.custom_mode == 6 << 16 and f.armed and f.in_control_mode and f.mode_name == "OFFBOARD"
    assert b.phase == Phase.WAIT_HEARTBEAT  # the watch decides no phase: the daemon carries FOUND out
    b._do(out, 1.0)
    assert b.phase == Phase.CONFIGURE
    # a later heartbeat is no news
    assert Do.FOUND not in kinds(w.message("HEARTBEAT", _hb(6 << 16, armed=True), 1.1))


def test_power_off_is_one_event_and_the_next_heartbeat_brings_the_autopilot_back():
    w = _bridge().watch
    out = w.message("HEARTBEAT", _hb(status=MAV_STATE_POWEROFF), 1.0)
    assert kinds(out) == [Do.EVENT] and "power-off" in out[0].text and w.powered_off
    assert w.message("HEARTBEAT", _hb(status=MAV_STATE_POWEROFF), 2.0) == []
    assert w.facts.custom_mode is None  # a power-off heartbeat is not a fact about the mode
    w.message("HEARTBEAT", _hb(), 3.0)
    assert not w.powered_off


def test_a_foreign_autopilot_is_named_once_with_the_fix_and_counted_every_time():
    w = _bridge().watch
    first = w.foreign_heartbeat(7)
    assert kinds(first) == [Do.NOTE] and "system id 7" in first[0].text and "configured as system id 1" in first[0].text
    assert w.foreign_heartbeat(7) == [] and w.foreign_sysids == {7: 2}
    assert "heartbeats from system id 7 arrive instead" in w.silence("127.0.0.1:14540")


def test_an_ack_for_a_ground_station_is_counted_not_taken():
    b = _bridge()
    b.entry.enter(Phase.ARM, 0.0)
    b.acks.sent(CMD_ARM)
    out = b.watch.message("COMMAND_ACK", mavlink.MAVLink_command_ack_message(CMD_ARM, MAV_RESULT_DENIED, 0, 0, 255, 190), 0.1)
    assert out == [] and b.counters["acks_not_for_us"] == 1 and b.watch.voice.arm_refusals == 0


def _refuse_arm(b: Bridge, now: float) -> list:
    b.acks.start(CMD_ARM)
    b.acks.sent(CMD_ARM)
    ack = mavlink.MAVLink_command_ack_message(CMD_ARM, MAV_RESULT_DENIED, 0, 0, b.sysid, COMP_ONBOARD)
    return b.watch.message("COMMAND_ACK", ack, now)


def test_an_arming_refusal_carries_the_reason_into_the_facts_and_decides_nothing():
    b = _bridge("bridge.max_arm_attempts=2")
    b.entry.enter(Phase.ARM, 0.0)
    said = b.watch.message("STATUSTEXT", mavlink.MAVLink_statustext_message(4, b"Arming denied: throttle not low"), 0.0)
    assert kinds(said) == [Do.NOTE] and "Arming denied" in said[0].text
    out = _refuse_arm(b, 0.1)  # the reason came 0.1 s before the ACK: reported at once
    assert kinds(out) == [Do.EVENT]
    assert "arming refused (DENIED): the autopilot says 'Arming denied: throttle not low' (attempt 1 of 2)" in out[0].text
    out = _refuse_arm(b, 0.2)
    assert kinds(out) == [Do.EVENT]  # the give-up is the plans' (one retry policy), not the watch's
    f = b.watch.facts
    assert f.arm_refusals == 2 and f.arm_refusal == "DENIED, the autopilot says 'Arming denied: throttle not low'"
    assert b.entry.phase == Phase.ARM and b.counters["arm_refusals"] == 2


def test_a_refusal_without_a_reason_is_reported_when_its_wait_is_over():
    b = _bridge()
    b.entry.enter(Phase.ARM, 0.0)
    assert _refuse_arm(b, 10.0) == []  # the STATUSTEXT may still come
    assert b.watch.due(10.0 + REASON_WAIT_S / 2) == []
    out = b.watch.due(10.0 + 2 * REASON_WAIT_S)
    assert kinds(out) == [Do.EVENT] and "the autopilot gave no reason (no STATUSTEXT)" in out[0].text
    assert b.watch.due(20.0) == []  # reported once


def test_timesync_requests_are_answered_and_replies_measured():
    w = _bridge().watch
    out = w.message("TIMESYNC", mavlink.MAVLink_timesync_message(0, 123_456), 0.0)
    assert kinds(out) == [Do.TIMESYNC] and out[0].timesync is not None and out[0].timesync[1] == 123_456
    sent = w.timesync.request(1_000_000_000)
    assert w.message("TIMESYNC", mavlink.MAVLink_timesync_message(5_000_000_000, sent), 0.0) == []
    assert w.timesync.summary()["replies"] == 1


def test_a_parameter_is_confirmed_or_written_again():
    b = _bridge()
    w = b.watch
    name, want = next(iter(w.params.pending.items()))  # set and confirmed before streaming
    wrong = mavlink.MAVLink_param_value_message(name.encode(), want + 1.0, 9, 1, 0)
    out = w.message("PARAM_VALUE", wrong, 0.0)
    assert kinds(out) == [Do.PARAM] and isinstance(out[0].param, ParamSet) and out[0].param.name == name
    right = mavlink.MAVLink_param_value_message(name.encode(), want, 9, 1, 0)
    out = w.message("PARAM_VALUE", right, 0.1)
    assert kinds(out) == [Do.NOTE] and f"autopilot parameter {name}" in out[0].text and "confirmed" in out[0].text
    assert name in w.params.confirmed


def test_a_malformed_origin_is_counted_and_moves_nothing():
    b = _bridge()
    before = b.origin.offset_ned_m
    out = b.watch.message("GPS_GLOBAL_ORIGIN", mavlink.MAVLink_gps_global_origin_message(2_000_000_000, 0, 0, 0), 0.0)
    assert out == [] and b.counters["rx_malformed"] == 1 and b.origin.offset_ned_m == before


def test_mode_refusals_are_reported_at_1_2_5_and_every_20():
    v = AutopilotVoice(3, 1.0, "OFFBOARD")
    reported = []
    for k in range(1, 41):
        r = v.refused(176, MAV_RESULT_TEMPORARILY_REJECTED, 100.0 * k)
        r = r or v.due(100.0 * k + 1.0)
        assert r is not None and r.arm_detail is None
        if r.event:
            reported.append(k)
    assert reported == [1, 2, 5, 20, 40]


def test_a_repeated_statustext_is_kept_but_logged_once():
    v = AutopilotVoice(3, 1.0, "OFFBOARD")
    assert v.heard(b"Preflight Fail: gyro\x00\x00", 3, 10, 0.0)[0] == "autopilot [ERROR]: Preflight Fail: gyro"
    assert v.heard("Preflight Fail: gyro", 3, 20, 0.1)[0] is None
    assert [m["t_ms"] for m in v.messages] == [10, 20]
