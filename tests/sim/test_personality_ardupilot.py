"""The ArduCopter personality against the real SITL over UDP and TCP with pymavlink
(docs/autopilot-facts.md §3). Times are the SITL's simulated time."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

from sim.personality import ArduCopterAutopilot, ArduOptions
from tests.sitl_harness import ROOT, client, free_port_block, sitl, wait

THREE = ROOT / "configs" / "three_rate.toml"

STABILIZE, GUIDED, LAND = 0, 4, 9
ACCEPTED, FAILED = 0, 4
HOVER = 2.0 * 9.80665 / 40.0
ARDU = ("disturbances.enabled=false", 'sitl.autopilot="ardupilot"', "sitl.ekf_position_ready_s=3.0")


def _drain(c):
    while c.recv_match(blocking=False):
        pass


def cmd(c, sysid, command_id, *params, timeout=3.0):
    _drain(c)
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(sysid, 1, command_id, 0, *p)
    ack = wait(c, "COMMAND_ACK", timeout, lambda m: m.command == command_id)
    return None if ack is None else ack.result


def _param(c, sysid, name, value=None):
    _drain(c)
    if value is None:
        c.mav.param_request_read_send(sysid, 1, name.encode(), -1)
    else:
        c.mav.param_set_send(sysid, 1, name.encode(), float(value), 6)  # float-encoded (§3.16)
    pv = wait(c, "PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert pv is not None, name
    return pv.param_value


def _until_sim(c, t_s):
    st = wait(c, "HEARTBEAT", 3.0)
    assert st is not None
    _drain(c)
    while True:
        m = wait(c, "SYSTEM_TIME", 0.0) or wait(c, "ATTITUDE", 2.0)
        if m is None or m.time_boot_ms / 1000.0 >= t_s:
            return
        time.sleep(0.1)


def _stream(c, sysid, seconds, thrust=HOVER, rate_hz=50.0):
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        nxt = t0 + k / rate_hz
        if time.monotonic() >= nxt:
            c.mav.set_attitude_target_send(0, sysid, 1, 128, [0.0] * 4, 0.0, 0.0, 0.0, thrust)
            k += 1
        else:
            c.recv_match(blocking=True, timeout=nxt - time.monotonic())


def test_heartbeat_sysid_guided_needs_position_and_params(tmp_path):
    """§3.1-3.5, §3.9, §3.16: heartbeat fields, GUIDED/ARM refused before the position, accepted
    (disarmed too) after; parameters as floats."""
    with sitl(tmp_path, *ARDU) as sp:
        c = client(sp.offboard + 1)
        try:
            hb = wait(c, "HEARTBEAT", 3.0)
            assert hb.get_srcSystem() == 2  # the configured sysid is the bundled SITL's default
            assert (hb.autopilot, hb.type, hb.custom_mode, hb.base_mode, hb.system_status) == (3, 2, STABILIZE, 81, 3)
            assert cmd(c, 2, 176, 1, GUIDED) == FAILED
            txt = wait(c, "STATUSTEXT", 1.0)
            assert txt is not None and txt.text == "Mode change to GUIDED failed: requires position"
            assert cmd(c, 2, 400, 1) == FAILED
            assert wait(c, "STATUSTEXT", 1.0).text == "PreArm: Need Position Estimate"
            assert _param(c, 2, "GUID_OPTIONS") == 0.0 and _param(c, 2, "ATC_ANGLE_BOOST") == 1.0
            assert _param(c, 2, "GUID_TIMEOUT") == pytest.approx(3.0) and _param(c, 2, "DISARM_DELAY") == 10.0
            assert _param(c, 2, "MOT_THST_HOVER") == pytest.approx(0.39) and _param(c, 2, "MAV_SYSID") == 2.0
            assert _param(c, 2, "GUID_OPTIONS", 8) == 8.0 and _param(c, 2, "ATC_ANGLE_BOOST", 0) == 0.0
            _until_sim(c, 3.2)
            assert cmd(c, 2, 176, 1, GUIDED) == ACCEPTED  # while DISARMED (§3.10)
            hb = wait(c, "HEARTBEAT", 2.0, lambda m: m.custom_mode == GUIDED)
            assert hb.base_mode == 81 and hb.system_status == 3  # disarmed: check the armed bit, not the mode
            assert cmd(c, 2, 400, 1) == ACCEPTED
            hb = wait(c, "HEARTBEAT", 2.0, lambda m: m.base_mode & 128)
            assert hb.base_mode == 217 and hb.system_status == 4  # GUIDED holding position, armed
        finally:
            c.close()


def test_sysid_comes_up_as_1_when_asked(tmp_path):
    """§3.5: instances come up as sysid 1 unless MAV_SYSID is set; sitl.sysid reproduces it."""
    with sitl(tmp_path, *ARDU, 'sitl.sysid="autopilot_default"') as sp:
        cs = [client(sp.offboard + i) for i in range(2)]
        try:
            assert [wait(c, "HEARTBEAT", 3.0).get_srcSystem() for c in cs] == [1, 1]
        finally:
            for c in cs:
                c.close()


def test_guided_setpoints_guid_options_and_timeout(tmp_path):
    """§3.6-3.8, §3.11: rate setpoints need GUID_OPTIONS bit 3; after GUID_TIMEOUT the vehicle
    levels and holds altitude, still GUIDED, no CRITICAL."""
    # three_rate.toml: no pinned [sitl.streams_hz] (the paper config pins its own set), so the
    # personality's defaults apply
    with sitl(tmp_path, *ARDU, config=THREE, n=3) as sp:
        c = client(sp.offboard + 0)
        try:
            assert wait(c, "HEARTBEAT", 3.0)
            _until_sim(c, 3.2)
            assert cmd(c, 1, 176, 1, GUIDED) == ACCEPTED and cmd(c, 1, 400, 1) == ACCEPTED
            _stream(c, 1, 0.5)  # refused: thrust would be a climb rate
            assert _param(c, 1, "GUID_OPTIONS", 8) == 8.0
            _param(c, 1, "ATC_ANGLE_BOOST", 0)
            _stream(c, 1, 1.0, rate_hz=50.0)
            # a pitch rate tilts it (0.5 rad/s for 0.3 s), zero rates hold the tilt; then silence:
            # after GUID_TIMEOUT it levels itself
            t0 = time.monotonic()
            while time.monotonic() - t0 < 0.3:
                c.mav.set_attitude_target_send(0, 1, 1, 128, [0.0] * 4, 0.0, 0.5, 0.0, HOVER)
                time.sleep(0.02)
            _stream(c, 1, 0.3)
            hb = wait(c, "HEARTBEAT", 2.0)
            assert hb.base_mode == 209  # armed, GUIDED flying attitude setpoints (no position control)
            c.mav.command_long_send(1, 1, 511, 0, 30, 20000, 0, 0, 0, 0, 0)  # ATTITUDE at 50 Hz
            att = wait(c, "ATTITUDE", 2.0)
            assert att.pitch > 0.1  # still tilted: the last setpoint holds until GUID_TIMEOUT
            time.sleep(5.0)  # past GUID_TIMEOUT (3 s) and the levelling
            _drain(c)
            att = wait(c, "ATTITUDE", 2.0)
            lp = wait(c, "GLOBAL_POSITION_INT", 0.5)
            hb = wait(c, "HEARTBEAT", 2.0)
            assert hb.custom_mode == GUIDED and hb.system_status == 4  # still GUIDED, ACTIVE (not CRITICAL)
            assert abs(att.pitch) < 0.05 and abs(att.roll) < 0.05
            assert lp is None  # ArduCopter streams nothing unasked (§3.13)
        finally:
            c.close()
        sp.stop()
    s = sp.summary()["vehicles"][0]
    assert s["counters"]["setpoints_unsupported"] >= 20 and s["mode_changes"] == [
        {"t_s": s["mode_changes"][0]["t_s"], "mode": "GUIDED", "why": "commanded", "last_setpoint_t_s": None}]
    assert s["failsafe_events"] == 0
    assert abs(s["final_state"]["velocity_ned_mps"][2]) < 0.05  # altitude held


def test_ground_takeoff_relative_land_and_auto_disarm(tmp_path):
    """§3.10, §3.15: NAV_TAKEOFF in GUIDED with a relative altitude, LAND mode disarms on landing,
    an armed vehicle left on the ground disarms after DISARM_DELAY and stays in GUIDED."""
    with sitl(tmp_path, *ARDU, "sitl.start_on_ground=true", "sitl.ground.enabled=true", extra=("--speed", "2")) as sp:
        c = client(sp.offboard + 0)
        c2 = client(sp.offboard + 1)
        try:
            assert wait(c, "HEARTBEAT", 3.0) and wait(c2, "HEARTBEAT", 3.0)
            _until_sim(c, 3.2)
            for k, sid in ((c, 1), (c2, 2)):
                assert cmd(k, sid, 176, 1, GUIDED) == ACCEPTED and cmd(k, sid, 400, 1) == ACCEPTED
            assert cmd(c, 1, 22, 0, 0, 0, math.nan, 0, 0, 3.0) == ACCEPTED  # 3 m above home
            c.mav.command_long_send(1, 1, 511, 0, 33, 100000, 0, 0, 0, 0, 0)
            gpi = wait(c, "GLOBAL_POSITION_INT", 8.0, lambda m: m.relative_alt > 2900)
            assert gpi is not None and gpi.relative_alt < 3100
            assert cmd(c, 1, 176, 1, LAND) == ACCEPTED
            assert wait(c, "HEARTBEAT", 15.0, lambda m: not m.base_mode & 128) is not None
            hb2 = wait(c2, "HEARTBEAT", 12.0, lambda m: not m.base_mode & 128)  # DISARM_DELAY
            assert hb2 is not None and hb2.custom_mode == GUIDED
        finally:
            c.close()
            c2.close()
        sp.stop()
    v = sp.summary()["vehicles"]
    assert v[0]["touchdowns"] and not v[0]["touchdowns"][0]["crash"]
    assert [e["why"] for e in v[0]["arming_events"]] == ["command", "landing"]
    on2, off2 = v[1]["arming_events"]
    assert off2["why"] == "auto disarm" and off2["t_s"] - on2["t_s"] == pytest.approx(10.0, abs=0.01)


def test_tcp_serial0_listener(tmp_path):
    """§3.14: a TCP listener on tcp_port_base + 10 i besides the UDP offboard link."""
    base = free_port_block(1)[0]
    with sitl(tmp_path, *ARDU, f"sitl.tcp_port_base={base}", n=5) as sp:
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 20}", source_system=250)
        try:
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
            assert hb is not None and hb.get_srcSystem() == 3 and hb.autopilot == 3
            conn.mav.param_request_read_send(3, 1, b"MAV_SYSID", -1)
            pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
            assert pv is not None and pv.param_value == 3.0
        finally:
            conn.close()
    assert sp.proc.returncode == 0


def test_hover_learning_pure_logic():
    """§3.12: MOT_THST_HOVER moves from its unlearned value toward the thrust that holds altitude,
    with a 10 s time constant, only near-level vertical flight, and not when MOT_HOVER_LEARN = 0."""
    ap = ArduCopterAutopilot(1, ArduOptions(hover_thrust=0.39))
    for _ in range(10000):
        ap.hover_learn(0.001, 0.363, 0.0)
    expected = 0.363 + (0.39 - 0.363) * math.exp(-10.0 / 10.0)
    assert ap.pval("MOT_THST_HOVER") == pytest.approx(expected, abs=2e-4)
    before = ap.pval("MOT_THST_HOVER")
    ap.hover_learn(1.0, 0.8, 1.0)  # climbing: not learned
    assert ap.pval("MOT_THST_HOVER") == before
    ap.set_param("MOT_HOVER_LEARN", 0)
    ap.hover_learn(1.0, 0.3, 0.0)
    assert ap.pval("MOT_THST_HOVER") == before


def test_hover_learning_over_mavlink(tmp_path):
    """§3.12: MOT_THST_HOVER read over MAVLink moves from 0.39 toward the thrust that holds
    altitude (0.49 for the paper's vehicle) while it hovers in GUIDED."""
    with sitl(tmp_path, *ARDU, "vehicles.1.velocity_mps=[0,0,0]", extra=("--speed", "2")) as sp:
        c = client(sp.offboard + 0)
        try:
            assert wait(c, "HEARTBEAT", 3.0)
            _param(c, 1, "GUID_OPTIONS", 8)
            _param(c, 1, "ATC_ANGLE_BOOST", 0)
            _until_sim(c, 3.2)
            assert cmd(c, 1, 176, 1, GUIDED) == ACCEPTED and cmd(c, 1, 400, 1) == ACCEPTED
            _stream(c, 1, 5.0)  # ~10 s simulated at hover thrust
            learned = _param(c, 1, "MOT_THST_HOVER")
        finally:
            c.close()
    # 10 s with a 10 s time constant: 0.49 - 0.10 e^-1 = 0.453 (the stream's start and end are not exact)
    assert 0.44 < learned < 0.47


def test_ardupilot_default_ports():
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl
    from tests.sitl_harness import PAPER

    cfg = parse_sitl(load_scenario(THREE, ['sitl.autopilot="ardupilot"']))  # no pinned stream table
    assert cfg.tcp_port_base == 5760 and cfg.local_position_max_hz == 0.0
    assert cfg.stream_rates_hz["ATTITUDE"] == 0.0 and cfg.stream_rates_hz["HEARTBEAT"] == 1.0
    assert parse_sitl(load_scenario(PAPER, [])).tcp_port_base == -1  # PX4: no TCP listener
