"""The SITL over real UDP on 127.0.0.1 with pymavlink as the client (a real subprocess)."""

from __future__ import annotations

import time

import pytest

from tests.sitl_harness import client, command, rate_setpoint, sitl, stream_setpoints, wait

HOVER = 2.0 * 9.80665 / 40.0
OFFBOARD, HOLD, LAND, POSCTL = 393216, 50593792, 100925440, 196608
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3


@pytest.fixture(scope="module")
def vehicle_sitl(tmp_path_factory):
    with sitl(tmp_path_factory.mktemp("sitl"), "disturbances.enabled=false") as sp:
        yield sp


def test_discovery_heartbeat_is_px4_quadrotor(vehicle_sitl):
    conns = [client(vehicle_sitl.offboard + i) for i in range(vehicle_sitl.n)]
    try:
        for i, c in enumerate(conns):
            hb = wait(c, "HEARTBEAT", 3.0)
            assert hb is not None, f"vehicle {i + 1}: no heartbeat within 3 s"
            assert hb.get_srcSystem() == i + 1 and hb.get_srcComponent() == 1
            assert hb.autopilot == 12 and hb.type == 2  # MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR
            assert hb.base_mode & 1 and not hb.base_mode & 128 and hb.custom_mode == HOLD
            assert c.mavlink20()
        seqs = [m.get_seq() for m in (conns[0].recv_match(blocking=True, timeout=1.0) for _ in range(20)) if m]
        assert len(set(seqs)) == len(seqs) > 10  # sequence numbers advance (MAVProxy counts gaps as loss)
        # the ground-station port sees every vehicle
        gcs = client(vehicle_sitl.gcs)
        seen = set()
        deadline = time.monotonic() + 3.0
        while len(seen) < vehicle_sitl.n and time.monotonic() < deadline:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m:
                seen.add(m.get_srcSystem())
        gcs.close()
        assert seen == set(range(1, vehicle_sitl.n + 1))
    finally:
        for c in conns:
            c.close()


def test_arm_offboard_rules_and_failsafe_timing(vehicle_sitl):
    c = client(vehicle_sitl.offboard + 0)
    try:
        assert wait(c, "HEARTBEAT", 3.0)
        # armed without a setpoint stream, OFFBOARD is refused (PX4: docs/autopilot-facts.md §2.13)
        assert command(c, 1, 400, 1) == ACCEPTED
        hb = wait(c, "HEARTBEAT", 2.0, lambda m: m.base_mode & 128)
        assert hb is not None
        assert command(c, 1, 176, 1, 6, 0) == TEMPORARILY_REJECTED
        # stream for > 1 s, then OFFBOARD is accepted and the vehicle is released
        stream_setpoints(c, 1, HOVER, 1.2)
        rate_setpoint(c, 1, HOVER)
        assert command(c, 1, 176, 1, 6, 0) == ACCEPTED
        stream_setpoints(c, 1, HOVER, 0.5)
        hb = wait(c, "HEARTBEAT", 2.0, lambda m: m.custom_mode == OFFBOARD)
        assert hb is not None
        # disarming in flight is refused unless forced
        assert command(c, 1, 400, 0) == DENIED
        # stop the stream: the failsafe puts the vehicle in POSCTL COM_OF_LOSS_T + 0.4 s later (§2.14)
        hb = wait(c, "HEARTBEAT", 3.0, lambda m: m.custom_mode == POSCTL)
        assert hb is not None, "failsafe did not engage"
    finally:
        c.close()
    vehicle_sitl.stop()
    s = vehicle_sitl.summary()["vehicles"][0]
    fs = [mc for mc in s["mode_changes"] if mc["why"].startswith("failsafe")]
    assert len(fs) == 1 and s["failsafe_events"] == 1
    delay = fs[0]["t_s"] - fs[0]["last_setpoint_t_s"]
    assert abs(delay - 1.4) <= 0.004, f"failsafe {delay:.4f} s after the last setpoint (COM_OF_LOSS_T = 1 s + 0.4 s)"
    assert s["released_at_s"] is not None


@pytest.fixture
def fresh_sitl(tmp_path):
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        yield sp


def test_command_acks_intervals_requests_and_params(fresh_sitl):
    c = client(fresh_sitl.offboard + 1)
    try:
        assert wait(c, "HEARTBEAT", 3.0)
        assert command(c, 2, 183, 1, 1500) == UNSUPPORTED  # DO_SET_SERVO
        assert command(c, 2, 176, 1, 3, 0) == DENIED  # POSCTL needs a pilot
        assert command(c, 2, 176, 0, 6, 0) == UNSUPPORTED  # not a custom mode
        assert command(c, 2, 400, 3) == DENIED  # bad arm parameter
        # a command for another system id is not answered by this vehicle
        c.mav.command_long_send(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        assert wait(c, "COMMAND_ACK", 0.5) is None
        # SET_MESSAGE_INTERVAL changes the measured rate
        assert command(c, 2, 511, 31, 5000) == ACCEPTED  # ATTITUDE_QUATERNION at 200 Hz
        time.sleep(0.3)
        n, t0 = 0, None
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            m = c.recv_match(type="ATTITUDE_QUATERNION", blocking=True, timeout=0.5)
            if m is not None:
                t0 = t0 if t0 is not None else m.time_boot_ms
                n += 1
                t1 = m.time_boot_ms
        rate = (n - 1) / ((t1 - t0) / 1000.0)
        assert rate == pytest.approx(200.0, rel=0.02)
        assert command(c, 2, 511, 31, -1) == ACCEPTED  # disable
        time.sleep(0.2)
        c.recv_match(type="ATTITUDE_QUATERNION", blocking=False)
        while c.recv_match(blocking=False):
            pass
        assert wait(c, "ATTITUDE_QUATERNION", 0.5) is None
        assert command(c, 2, 511, 9999, 1000) == UNSUPPORTED
        # REQUEST_MESSAGE
        assert command(c, 2, 512, 242) == ACCEPTED
        home = wait(c, "HOME_POSITION", 2.0)
        assert home is not None and home.latitude == pytest.approx(43.6629e7, abs=1)
        assert command(c, 2, 512, 148) == ACCEPTED
        ver = wait(c, "AUTOPILOT_VERSION", 2.0)
        assert ver is not None and ver.uid == 2 and ver.capabilities & (1 << 13)  # MAVLINK2
        assert command(c, 2, 512, 1234) == UNSUPPORTED
        # parameter protocol
        c.mav.param_request_list_send(2, 1)
        names = set()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None:
                names.add(m.param_id)
                if len(names) == m.param_count:
                    break
        assert {"COM_OF_LOSS_T", "MPC_THR_HOVER", "MAV_SYS_ID"} <= names
        c.mav.param_set_send(2, 1, b"COM_OF_LOSS_T", 0.5, 9)
        pv = wait(c, "PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T")
        assert pv is not None and pv.param_value == pytest.approx(0.5)
    finally:
        c.close()
