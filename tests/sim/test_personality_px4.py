"""The PX4 personality against the real SITL process over UDP with pymavlink: one test per row of
the measured-PX4 table (docs/autopilot-facts.md §2). Timings are read in the SITL's simulated
time (message stamps, summary.json), never from the wall clock."""

from __future__ import annotations

import math
import re
import struct
import time

import pytest

from tests.sitl_harness import client, command, free_port_block, rate_setpoint, sitl, stream_setpoints, wait

HOVER = 2.0 * 9.80665 / 40.0
OFFBOARD, HOLD, POSCTL, LAND, TAKEOFF = 393216, 50593792, 196608, 100925440, 33816576
ACCEPTED, TEMPORARILY_REJECTED = 0, 1
UNINIT, STANDBY, ACTIVE, CRITICAL = 0, 3, 4, 5
QUIET = ("disturbances.enabled=false",)


def _heartbeat(c, cond, timeout=3.0):
    hb = wait(c, "HEARTBEAT", timeout, cond)
    assert hb is not None, "no matching HEARTBEAT"
    return hb


def _stream_until(c, sysid, cond, seconds, rate_hz=50.0):
    """Stream hover setpoints for ``seconds`` and return the first HEARTBEAT meeting ``cond``."""
    t0 = time.monotonic()
    k = 0
    found = None
    while time.monotonic() - t0 < seconds:
        nxt = t0 + k / rate_hz
        if time.monotonic() >= nxt:
            rate_setpoint(c, sysid, HOVER)
            k += 1
            continue
        m = c.recv_match(type="HEARTBEAT", blocking=True, timeout=max(0.0, nxt - time.monotonic()))
        if m is not None and found is None and cond(m):
            found = m
    return found


def _fields(hb):
    return hb.base_mode, hb.custom_mode, hb.system_status


def test_heartbeat_fields_and_offboard_entry_rules(tmp_path):
    """§2.2-2.5, §2.12, §2.13: heartbeats and the OFFBOARD/ARM acceptance table."""
    with sitl(tmp_path, *QUIET) as sp:
        c = client(sp.offboard + 0)
        c2 = client(sp.offboard + 1)
        try:
            assert _fields(_heartbeat(c, None)) == (29, HOLD, STANDBY)
            # disarmed, no stream: OFFBOARD is ACCEPTED, the status goes UNINIT, ARM is then refused
            assert command(c, 1, 176, 1, 6, 0) == ACCEPTED
            assert _fields(_heartbeat(c, lambda m: m.custom_mode == OFFBOARD)) == (1, OFFBOARD, UNINIT)
            assert command(c, 1, 400, 1) == TEMPORARILY_REJECTED
            # HOLD: ARM without a stream is accepted (on the ground in PX4; here the frozen start)
            assert command(c, 1, 176, 1, 4, 3) == ACCEPTED
            assert command(c, 1, 400, 1) == ACCEPTED
            assert _fields(_heartbeat(c, lambda m: m.base_mode & 128)) == (157, HOLD, ACTIVE)
            # armed in the air, no stream: OFFBOARD refused
            assert command(c, 1, 176, 1, 6, 0) == TEMPORARILY_REJECTED
            # with a stream: OFFBOARD accepted, base_mode 129
            stream_setpoints(c, 1, HOVER, 1.2)
            rate_setpoint(c, 1, HOVER)
            assert command(c, 1, 176, 1, 6, 0) == ACCEPTED
            rate_setpoint(c, 1, HOVER)
            assert _fields(_heartbeat(c, lambda m: m.custom_mode == OFFBOARD)) == (129, OFFBOARD, ACTIVE)
            # vehicle 2: stream first, then ARM and OFFBOARD both accepted
            stream_setpoints(c2, 2, HOVER, 1.2)
            rate_setpoint(c2, 2, HOVER)
            assert command(c2, 2, 400, 1) == ACCEPTED
            rate_setpoint(c2, 2, HOVER)
            assert command(c2, 2, 176, 1, 6, 0) == ACCEPTED
        finally:
            c.close()
            c2.close()


def _fly_offboard(c, sysid, seconds=1.2):
    stream_setpoints(c, sysid, HOVER, seconds)
    rate_setpoint(c, sysid, HOVER)
    assert command(c, sysid, 400, 1) == ACCEPTED
    rate_setpoint(c, sysid, HOVER)
    assert command(c, sysid, 176, 1, 6, 0) == ACCEPTED
    stream_setpoints(c, sysid, HOVER, 0.3)


def test_offboard_loss_posctl_critical_descent_and_return(tmp_path):
    """§2.6, §2.14-2.16: POSCTL / 209 / CRITICAL COM_OF_LOSS_T + 0.4 s after the last setpoint,
    descending at 0.85 m/s without RC; back to OFFBOARD by itself within 1.1 s of the stream."""
    with sitl(tmp_path, *QUIET) as sp:
        c = client(sp.offboard + 0)
        try:
            _fly_offboard(c, 1)
            hb = _heartbeat(c, lambda m: m.custom_mode == POSCTL, 4.0)
            assert _fields(hb) == (209, POSCTL, CRITICAL)
            time.sleep(1.5)  # the descent settles to its speed
            while c.recv_match(blocking=False):
                pass
            lp = wait(c, "LOCAL_POSITION_NED", 1.0)
            assert lp.vz == pytest.approx(0.85, abs=0.03)
            hb = _stream_until(c, 1, lambda m: m.custom_mode == OFFBOARD, 2.5)
            assert hb is not None and _fields(hb) == (129, OFFBOARD, ACTIVE)
        finally:
            c.close()
        sp.stop()
        s = sp.summary()["vehicles"][0]
        lost, back = [mc for mc in s["mode_changes"] if mc["why"].startswith("failsafe")]
        assert lost["mode"] == "POSCTL" and back["mode"] == "OFFBOARD"
        delay = lost["t_s"] - lost["last_setpoint_t_s"]
        assert 1.37 <= delay <= 1.47 and delay == pytest.approx(1.4, abs=0.004)
        resumed = float(re.search(r"resumed at ([0-9.]+) s", back["why"]).group(1))
        assert 0.0 < back["t_s"] - resumed <= 1.1
        assert s["failsafe_events"] == 1


@pytest.mark.parametrize("action,mode", [(4, LAND), (5, HOLD)])
def test_offboard_loss_action_land_and_hold_do_not_return(tmp_path, action, mode):
    """§2.17: COM_OBL_RC_ACT 4 = Land, 5 = Hold; those stay until a mode change."""
    with sitl(tmp_path, *QUIET) as sp:
        c = client(sp.offboard + 0)
        try:
            assert wait(c, "HEARTBEAT", 3.0)
            c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", action))[0], 6)  # INT32 bytewise
            pv = wait(c, "PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
            assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == action
            _fly_offboard(c, 1)
            assert _heartbeat(c, lambda m: m.custom_mode == mode, 4.0).system_status == CRITICAL
            hb = _stream_until(c, 1, lambda m: m.custom_mode != mode, 2.5)
            assert hb is None  # setpoints back: still in the failsafe mode
        finally:
            c.close()


def test_failsafe_descent_lands_and_disarms(tmp_path):
    """§2.15, §2.22: no RC, the POSCTL failsafe descends to the ground and PX4 disarms 2 s after."""
    with sitl(tmp_path, *QUIET, "sitl.ground.enabled=true", "sitl.ground.z_m=1.5", "vehicles.1.velocity_mps=[0,0,0]") as sp:
        c = client(sp.offboard + 0)
        try:
            _fly_offboard(c, 1)
            _heartbeat(c, lambda m: m.custom_mode == POSCTL, 4.0)
            hb = _heartbeat(c, lambda m: not m.base_mode & 128, 8.0)
            assert hb.custom_mode == POSCTL or hb.custom_mode == HOLD
            ess = wait(c, "EXTENDED_SYS_STATE", 2.0)
            assert ess.landed_state == 1  # ON_GROUND
        finally:
            c.close()
        sp.stop()
        s = sp.summary()["vehicles"][0]
        td = s["touchdowns"][0]
        assert not td["crash"] and td["speed_mps"] == pytest.approx(0.85, abs=0.1)
        off = [e for e in s["arming_events"] if not e["armed"]]
        t_td = td["t_s"] + s["released_at_s"]  # touchdowns are in scenario time, autopilot events since boot
        assert off and off[0]["why"] == "landing" and off[0]["t_s"] - t_td == pytest.approx(2.0, abs=0.01)


def test_hover_parameter_is_advertised_not_physics(tmp_path):
    """§2.18: MPC_THR_HOVER 0.5 (REAL32) by default whatever the physics' hover (0.49 here)."""
    with sitl(tmp_path, *QUIET, "sitl.hover_thrust_param=0.47", n=5) as sp, sitl(tmp_path, *QUIET) as sp0:
        for proc, want in ((sp0, 0.5), (sp, 0.47)):
            c = client(proc.offboard + 0)
            try:
                assert wait(c, "HEARTBEAT", 3.0)
                c.mav.param_request_read_send(1, 1, b"MPC_THR_HOVER", -1)
                pv = wait(c, "PARAM_VALUE", 2.0, lambda m: m.param_id == "MPC_THR_HOVER")
                assert pv.param_type == 9 and pv.param_value == pytest.approx(want)  # MAV_PARAM_TYPE_REAL32
                if proc is sp0:  # the EKF origin on request (REQUEST_MESSAGE 49): here the shared datum
                    assert command(c, 1, 512, 49) == ACCEPTED
                    org = wait(c, "GPS_GLOBAL_ORIGIN", 2.0)
                    assert (org.latitude, org.longitude, org.altitude) == (436629000, -793957000, 150000)
            finally:
                c.close()


def _rate_by_stamp(c, mtype, seconds):
    stamps = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = c.recv_match(type=mtype, blocking=True, timeout=0.2)
        if m is not None:
            stamps.append(m.time_boot_ms)
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)


@pytest.mark.parametrize("cap,lpos_hz", [(None, 125.0), (0.0, 250.0)])
def test_local_position_rate_cap(tmp_path, cap, lpos_hz):
    """§2.10: LOCAL_POSITION_NED capped (~124 Hz measured) when 250 Hz is asked; ATTITUDE_QUATERNION
    not; the cap is a setting (the paper scenario pins it off)."""
    sets = QUIET + ((f"sitl.local_position_max_hz={cap}",) if cap is not None else ())
    with sitl(tmp_path, *sets, config=_px4_defaults_config(tmp_path)) as sp:
        c = client(sp.offboard + 0)
        try:
            assert wait(c, "HEARTBEAT", 3.0)
            assert command(c, 1, 511, 32, 4000) == ACCEPTED
            assert command(c, 1, 511, 31, 4000) == ACCEPTED
            time.sleep(0.2)
            assert _rate_by_stamp(c, "LOCAL_POSITION_NED", 1.5) == pytest.approx(lpos_hz, rel=0.03)
            assert _rate_by_stamp(c, "ATTITUDE_QUATERNION", 1.0) == pytest.approx(250.0, rel=0.03)
        finally:
            c.close()


NOMINAL = {"ATTITUDE": 100, "ATTITUDE_QUATERNION": 50, "HIGHRES_IMU": 50, "GLOBAL_POSITION_INT": 50,
           "LOCAL_POSITION_NED": 30, "TIMESYNC": 10, "SYS_STATUS": 5, "EXTENDED_SYS_STATE": 5, "ODOMETRY": 30,
           "ALTITUDE": 10, "VFR_HUD": 10}  # fmt: skip


def test_default_streams_on_the_offboard_link(tmp_path):
    """§2.8, §2.9: about 27 message types unasked, at PX4's onboard rates, with real values."""
    with sitl(tmp_path, *QUIET, config=_px4_defaults_config(tmp_path)) as sp:
        c = client(sp.offboard + 0)
        try:
            counts: dict[str, int] = {}
            last: dict[str, object] = {}
            t_first = t_last = None
            deadline = time.monotonic() + 4.0
            while time.monotonic() < deadline:
                m = c.recv_match(blocking=True, timeout=0.2)
                if m is None:
                    continue
                name = m.get_type()
                counts[name] = counts.get(name, 0) + 1
                last[name] = m
                if name == "ATTITUDE":
                    t_first = m.time_boot_ms if t_first is None else t_first
                    t_last = m.time_boot_ms
        finally:
            c.close()
    span = (t_last - t_first) / 1000.0
    assert len(counts) >= 24, sorted(counts)
    for name, hz in NOMINAL.items():
        assert counts[name] / span == pytest.approx(hz, rel=0.12), name
    assert 2 <= counts["HEARTBEAT"] <= 5 and 2 <= counts["SYSTEM_TIME"] <= 5
    lp, od, alt, hud, gpi = (last[k] for k in ("LOCAL_POSITION_NED", "ODOMETRY", "ALTITUDE", "VFR_HUD", "GLOBAL_POSITION_INT"))
    assert (od.x, od.y, od.z) == pytest.approx((lp.x, lp.y, lp.z), abs=1e-3)  # frozen vehicle 1 at (10, 0, 0)
    assert od.x == pytest.approx(10.0) and alt.altitude_amsl == pytest.approx(150.0) and hud.alt == pytest.approx(150.0)
    assert gpi.alt == 150000 and last["TIMESYNC"].tc1 == 0 and last["TIMESYNC"].ts1 > 0
    assert last["EXTENDED_SYS_STATE"].landed_state == 1 and last["SYS_STATUS"].onboard_control_sensors_health & (1 << 28)


def _px4_defaults_config(tmp_path):
    """The paper config without what it pins in [sitl] (stream rates, uncapped position): PX4's defaults."""
    from tests.sitl_harness import PAPER

    text = PAPER.read_text()
    start = text.index("[sitl.streams_hz]")
    end = text.index("[sitl.ground]")
    text = "\n".join(ln for ln in (text[:start] + text[end:]).splitlines() if not ln.startswith("local_position_max_hz"))
    out = tmp_path / "paper_px4_defaults.toml"
    out.write_text(text + "\n")
    return out


def test_ground_station_traffic_leaves_from_18570_plus_i_socket(tmp_path):
    """§2.11: GCS traffic from a socket bound to gcs_bind_port_base + i (18570 + i by default)."""
    gcs_bind = free_port_block(3)[0]
    with sitl(tmp_path, *QUIET, f"sitl.gcs_bind_port_base={gcs_bind}", n=5) as sp:
        gcs = client(sp.gcs)
        try:
            seen = set()
            deadline = time.monotonic() + 3.0
            while len(seen) < sp.n and time.monotonic() < deadline:
                m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
                if m is not None:
                    seen.add(m.get_srcSystem())
            assert seen == set(range(1, sp.n + 1))
            want = {("127.0.0.1", gcs_bind + i) for i in range(sp.n)}
            assert gcs.clients == want  # pymavlink's udpin records every source address
            # the vehicle answers the ground station from that socket too (no new source appears)
            gcs.mav.param_request_read_send(2, 1, b"MAV_SYS_ID", -1)
            pv = wait(gcs, "PARAM_VALUE", 2.0, lambda m: m.get_srcSystem() == 2)
            assert pv is not None and gcs.clients == want
        finally:
            gcs.close()


def test_default_layout_binds_18570(tmp_path):
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl
    from tests.sitl_harness import PAPER

    assert parse_sitl(load_scenario(PAPER, [])).gcs_bind_port_base == 18570
    assert parse_sitl(load_scenario(PAPER, ["sitl.bind_port_base=30000"])).gcs_bind_port_base == 0  # OS-chosen


def test_arming_refused_for_health_with_statustext(tmp_path):
    """§2.19: an injected fault refuses ARM (TEMPORARILY_REJECTED) with an 'Arming denied' STATUSTEXT
    and the pre-arm health bit cleared; for a duration, or for the whole run."""
    faults = ('sitl.faults=[{vehicle = 1, text = "No valid data from Baro 0", until_s = 4.0}, '
              '{vehicle = 3, text = "Accel 0 inconsistent"}]')  # fmt: skip
    with sitl(tmp_path, *QUIET, faults) as sp:
        cs = [client(sp.offboard + i) for i in range(3)]
        try:
            assert all(wait(c, "HEARTBEAT", 3.0) for c in cs)
            st = wait(cs[0], "SYS_STATUS", 2.0)
            assert not st.onboard_control_sensors_health & (1 << 28)  # MAV_SYS_STATUS_PREARM_CHECK
            assert command(cs[0], 1, 400, 1) == TEMPORARILY_REJECTED
            txt = wait(cs[0], "STATUSTEXT", 1.0)
            assert txt is not None and txt.text == "Arming denied: No valid data from Baro 0" and txt.severity == 2
            assert command(cs[1], 2, 400, 1) == ACCEPTED  # only the faulty vehicle refuses
            assert command(cs[2], 3, 400, 1) == TEMPORARILY_REJECTED
            hb = wait(cs[0], "SYSTEM_TIME", 2.0)
            time.sleep(max(0.0, 4.2 - hb.time_boot_ms / 1000.0))
            for c in cs:
                while c.recv_match(blocking=False):
                    pass  # a backlog of telemetry would delay the ACKs
            assert command(cs[0], 1, 400, 1) == ACCEPTED  # the fault ended at 4 s
            assert command(cs[2], 3, 400, 1) == TEMPORARILY_REJECTED  # "until cleared": the whole run
        finally:
            for c in cs:
                c.close()
        sp.stop()
        v = sp.summary()["vehicles"]
        assert (v[0]["arming_refusals"], v[1]["arming_refusals"], v[2]["arming_refusals"]) == (1, 0, 2)


def test_fault_config_errors_name_the_key():
    from rdv_mav.config import ConfigError
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl
    from tests.sitl_harness import PAPER

    with pytest.raises(ConfigError, match=r"sitl\.faults\.1\.vehicle"):
        parse_sitl(load_scenario(PAPER, ['sitl.faults=[{vehicle = 9, text = "x"}]']))
    with pytest.raises(ConfigError, match=r"sitl\.faults\.1\.until_s"):
        parse_sitl(load_scenario(PAPER, ['sitl.faults=[{vehicle = 1, text = "x", from_s = 2.0, until_s = 1.0}]']))
    assert math.isinf(parse_sitl(load_scenario(PAPER, ['sitl.faults=[{vehicle = "*", text = "x"}]'])).faults[4][0].until_s)
