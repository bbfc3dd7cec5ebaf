"""The bridge's links against a hostile sender on the same network (issue: a hostile network must not
fly, ground or stall a vehicle). Real SITL, real bridge process, real UDP on 127.0.0.1; the attacker
builds CRC-valid packets with the project's own dialect module."""

from __future__ import annotations

import json
import signal
import socket
import time

from rdv_mav.bridge.links import AutopilotAuthority, UdpEndpoint
from rdv_mav.mavlink import dialect as mavlink
from tests.bridge_harness import bridge, mode_changes
from tests.sitl_harness import sitl

PX4_HOLD = 50593792


def test_endpoint_reads_are_bounded_and_deferrals_counted():
    ep = UdpEndpoint("127.0.0.1", 0, rcvbuf=1 << 20, max_datagrams=64, max_bytes=1 << 20)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        addr = ep.sock.getsockname()
        for k in range(150):
            tx.sendto(b"x" * 10 + k.to_bytes(2, "little"), addr)
        time.sleep(0.05)  # loopback delivery is immediate; this only lets the kernel queue them
        first = ep.read()
        assert len(first) == 64 and ep.deferred == 1
        rest = []
        while len(rest) < 150 - 64:
            got = ep.read()
            assert len(got) <= 64
            rest += got
        # nothing lost, nothing reordered: the cap only defers
        seq = [int.from_bytes(d[-2:], "little") for d, _ in first + rest]
        assert seq == list(range(150))
        assert ep.read() == [] and ep.datagrams == 150
    finally:
        tx.close()
        ep.close()


def test_authority_locks_on_the_first_heartbeat_and_relocks_only_after_silence():
    a = AutopilotAuthority(relock_after_s=5.0)
    sitl_addr, other = ("127.0.0.1", 14580), ("127.0.0.1", 40000)
    assert a.believe(sitl_addr, False, 0.0) == (False, False)  # telemetry before any heartbeat: not believed
    assert a.believe(sitl_addr, True, 0.1) == (True, False) and a.address == sitl_addr
    assert a.before_lock == 1 and a.wrong_source == 0  # from the autopilot's own address: early, not wrong
    assert not a.admit(other, 0.2) and a.wrong_source == 1  # dropped before parsing
    assert a.believe(other, True, 0.3) == (False, False)  # a heartbeat from elsewhere does not move it
    assert a.admit(sitl_addr, 1.0) and a.believe(sitl_addr, False, 1.0) == (True, False)
    # the locked address silent for longer than relock_after_s: a heartbeat from a new address takes over
    assert a.admit(other, 6.5) and a.believe(other, False, 6.5) == (False, False)
    assert a.believe(other, True, 6.6) == (True, True) and a.address == other and a.relocks == 1


def _pack(mav, msg) -> bytes:
    return msg.pack(mav)


def test_spoofed_heartbeat_and_attitude_do_not_pause_or_steer_the_bridge(tmp_path):
    """One HOLD heartbeat with the autopilot's system id from another port used to pause the bridge for
    good (and the vehicle fell into HOLD/LAND); ATTITUDE_QUATERNION on the autopilot or the neighbour
    port was used as the vehicle's own attitude and moved the bridge's autopilot address."""
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        with bridge(tmp_path, sp) as (b, until, lines, out):
            assert until("OFFBOARD accepted"), "".join(lines)
            time.sleep(1.0)  # past the 0.25 s after the OFFBOARD ACK in which a stale heartbeat is ignored
            evil = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)  # claims to be vehicle 1's autopilot
            hb = _pack(evil, evil.heartbeat_encode(2, 12, 157, PX4_HOLD, 4))
            att = _pack(evil, evil.attitude_quaternion_encode(0, 0.0, 1.0, 0.0, 0.0, 5.0, 5.0, 5.0))
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                for k in range(100):
                    if k % 25 == 0:
                        tx.sendto(hb, ("127.0.0.1", sp.offboard))
                    tx.sendto(att, ("127.0.0.1", sp.offboard))
                    tx.sendto(att, ("127.0.0.1", sp.gcs + 10))  # the bridge's neighbour port
                    time.sleep(0.005)
            finally:
                tx.close()
            time.sleep(1.5)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
        sp.stop()
        modes = mode_changes(sp)
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "run", s["mode_events"]
    assert [m for m, _ in modes] == ["OFFBOARD"], modes  # the vehicle never left OFFBOARD
    links = s["links"]
    assert links["autopilot_address"] == ["127.0.0.1", sp.bind]  # still the SITL's, not the sender's
    assert links["autopilot_wrong_source"] >= 103, links
    # on the neighbour port the sender's address is not a configured peer: dropped before parsing
    assert s["neighbour_link"]["dropped"]["wrong_source"] == 100, s["neighbour_link"]
    assert not any("left OFFBOARD" in e["event"] for e in s["mode_events"]), s["mode_events"]


def test_a_killed_bridge_leaves_a_marked_partial_summary(tmp_path):
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        with bridge(tmp_path, sp) as (b, until, lines, out):
            assert until("OFFBOARD accepted"), "".join(lines)
            time.sleep(1.0)
            b.kill()
            b.wait(10)
        s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and s["component"] == "bridge" and s["phase"] == "run", s
    assert s["counters"]["ticks"] > 0 and s["counters"]["setpoints_sent"] > 0


# --- COMMAND_ACK matching (rdv_mav/bridge/links.py CommandAcks) ----------------------------------
def test_acks_count_only_ours_and_one_refusal_is_never_hidden_by_another_acceptance():
    from rdv_mav.bridge.links import ACCEPTED, IN_PROGRESS, CommandAcks

    a = CommandAcks(sysid=3, compid=191)
    a.start(511)
    for _ in range(3):
        a.sent(511)  # three SET_MESSAGE_INTERVAL requests in one round
    assert a.result(511) is None and a.pending(511) == 3
    assert not a.offer(511, 4, 255, 190)  # a ground station's refusal of its own request: not ours
    assert a.not_for_us == 1 and a.result(511) is None
    assert a.offer(511, ACCEPTED, 3, 191) and a.result(511) is None  # 1 of 3: still waiting
    assert a.offer(511, 2, 3, 191)  # DENIED for one stream ...
    assert a.offer(511, ACCEPTED, 0, 0)  # ... and accepted for the last (broadcast targets count as ours)
    assert a.result(511) == 2 and a.refusals(511) == [2] and a.pending(511) == 0
    a.start(511)  # a new round: the old refusal no longer counts ...
    assert a.offer(511, ACCEPTED, 3, 191) and a.unsolicited == 1 and a.result(511) is None  # ... nor a late answer
    a.sent(511)
    assert a.result(511) is None
    a.offer(511, ACCEPTED, 3, 191)
    assert a.result(511) == ACCEPTED
    a.start(400)
    a.sent(400)
    a.offer(400, IN_PROGRESS, 3, 191)
    assert a.result(400) == IN_PROGRESS and a.pending(400) == 1
    a.offer(400, ACCEPTED, 3, 191)
    assert a.result(400) == ACCEPTED and a.pending(400) == 0
    assert not a.offer(400, 4, 3, 1) and a.result(400) == ACCEPTED  # addressed to the autopilot's component 1


def test_a_refused_control_rate_stream_is_reported_and_the_vehicle_never_armed(tmp_path):
    """ATTITUDE_QUATERNION at the control rate refused (DENIED) while LOCAL_POSITION_NED's request,
    sent in the same round, is accepted: the bridge used to take the last ACK for the round's."""
    with sitl(tmp_path, "disturbances.enabled=false", "sitl.refused_interval_msgids=[31]") as sp:
        with bridge(tmp_path, sp) as (b, until, lines, out):
            assert until("refused the control-rate telemetry"), "".join(lines)
            time.sleep(3.0)  # several retry rounds
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
        sp.stop()
        v = sp.summary()["vehicles"][0]
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "configure", s["phase"]
    assert s["counters"]["interval_refusals"] >= 3, s["counters"]
    assert s["counters"]["setpoints_sent"] == 0 and not v["armed"] and not v["arming_events"], v
    assert sum("refused the control-rate telemetry" in e["event"] for e in s["mode_events"]) == 1  # said once


def test_a_refused_optional_stream_is_reported_and_the_vehicle_flies(tmp_path):
    """HIGHRES_IMU (the hover estimate's) refused: reported with its result, not hidden, not fatal."""
    with sitl(tmp_path, "disturbances.enabled=false", "sitl.refused_interval_msgids=[105]") as sp:
        with bridge(tmp_path, sp, "bridge.hover_estimate=true") as (b, until, lines, out):
            assert until("OFFBOARD accepted"), "".join(lines)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
        sp.stop()
    s = json.loads((out / "summary.json").read_text())
    ev = [e["event"] for e in s["mode_events"] if "optional stream-rate requests" in e["event"]]
    assert len(ev) == 1 and "refused 1 of 1" in ev[0] and "[105]" in ev[0] and "MAV_RESULT [2]" in ev[0], ev
    assert s["counters"]["interval_refusals"] == 1 and s["counters"]["setpoints_sent"] > 0
