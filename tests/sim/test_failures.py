"""MAV_CMD_INJECT_FAILURE in the bundled SITL (autopilot-facts §2.30-§2.34, §3.29) and the ``[[faults]]``
table's parser: the pure logic, then a real SITL process answering a pymavlink client."""

from __future__ import annotations

import math

import pytest

from rdv_mav.config import ConfigError
from rdv_mav.config.faults import parse_faults
from sim.autopilot import ACCEPTED, DENIED, UNSUPPORTED
from sim.failures import (
    EKF2_NOAID_TOUT_S,
    TYPE_GARBAGE,
    TYPE_OFF,
    TYPE_OK,
    TYPE_STUCK,
    TYPE_WRONG,
    UNIT_ACCEL,
    UNIT_BATTERY,
    UNIT_GPS,
    UNIT_GYRO,
    UNIT_MAVLINK,
    UNIT_MOTOR,
    UNIT_RC,
    Failures,
    QuadMixer,
    px4_inject,
)
from tests.sitl_harness import ROOT, client, command, drain, sitl, wait

STATE = (1.0, 2.0, -3.0, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
GYRO = (0.01, -0.02, 0.03)
ACC = (0.1, 0.2, -9.8)


def inject(f: Failures, unit: float, kind: float, inst: float = 0.0, enabled: bool = True, t: float = 1.0) -> int:
    return px4_inject(enabled, f, (unit, kind, inst, 0.0, 0.0, 0.0, 0.0), t, STATE, lambda: GYRO, lambda: ACC)


def test_px4_answers_as_px4():
    f = Failures()
    assert inject(f, UNIT_GPS, TYPE_OFF, enabled=False) == DENIED  # SYS_FAILURE_EN 0
    assert f.gps_off_at is None
    assert inject(f, UNIT_GPS, TYPE_OFF) == ACCEPTED and f.gps_off_at == 1.0
    assert inject(f, UNIT_GPS, TYPE_STUCK) == ACCEPTED and f.gps_stuck == STATE and f.gps_off_at == 1.0
    assert inject(f, UNIT_GPS, TYPE_WRONG) == ACCEPTED
    assert inject(f, UNIT_GPS, TYPE_OK) == ACCEPTED and f.gps_off_at is None and f.gps_stuck is None
    assert inject(f, UNIT_GYRO, TYPE_STUCK) == ACCEPTED and f.gyro_stuck == GYRO and f.dynamics
    assert inject(f, UNIT_GYRO, TYPE_OFF) == ACCEPTED and f.gyro_stuck is None and f.gyro_off
    assert inject(f, UNIT_GYRO, TYPE_OK) == ACCEPTED and not f.gyro_off
    assert inject(f, UNIT_ACCEL, TYPE_STUCK) == ACCEPTED and f.accel_stuck == ACC
    assert inject(f, UNIT_GYRO, TYPE_GARBAGE) == UNSUPPORTED  # a listed unit, a type nobody implements
    for unit in (UNIT_RC, UNIT_MAVLINK, 5, 102, 103, 77):  # optical flow, servo, avoidance, unknown
        assert inject(f, unit, TYPE_OFF) == UNSUPPORTED, unit
    assert inject(f, UNIT_BATTERY, TYPE_WRONG) == ACCEPTED  # accepted, no consumer here
    assert inject(f, UNIT_GPS, math.nan) == UNSUPPORTED
    assert inject(f, UNIT_GYRO, TYPE_STUCK, inst=2) == ACCEPTED and f.gyro_stuck is None  # a second gyro: none here


def test_px4_motor_instances():
    f = Failures()
    assert inject(f, UNIT_MOTOR, TYPE_OFF, inst=2) == ACCEPTED and f.motors_off == 0b0010
    assert inject(f, UNIT_MOTOR, TYPE_OFF, inst=9) == ACCEPTED and f.motors_off == 0b0010  # beyond the ESCs: nothing
    assert inject(f, UNIT_MOTOR, TYPE_OK, inst=9) == UNSUPPORTED  # FailureInjector.cpp: ok needs 0..8
    assert inject(f, UNIT_MOTOR, TYPE_STUCK, inst=1) == UNSUPPORTED
    assert inject(f, UNIT_MOTOR, TYPE_OFF, inst=0) == ACCEPTED and f.motors_off == 0xF
    assert inject(f, UNIT_MOTOR, TYPE_OK, inst=0) == ACCEPTED and f.motors_off == 0


def test_hidden_streams_follow_the_gps_and_noaid_timeout():
    f = Failures()
    assert not f.hidden_streams(0.0)
    inject(f, UNIT_GPS, TYPE_OFF, t=10.0)
    assert f.hidden_streams(10.0) == {"GPS_RAW_INT", "GPS_STATUS"}
    assert "LOCAL_POSITION_NED" in f.hidden_streams(10.0 + EKF2_NOAID_TOUT_S)
    inject(f, UNIT_GPS, TYPE_OK, t=16.0)
    assert not f.hidden_streams(16.0)


def test_quad_mixer_cuts_a_rotor():
    m = QuadMixer(40.0, 0.5)
    u, tau = m.cut(20.0, (0.1, -0.05, 0.02), 0)  # nothing cut, within limits: the same wrench
    assert u == pytest.approx(20.0) and tau == pytest.approx((0.1, -0.05, 0.02), abs=1e-12)
    u, tau = m.cut(20.0, (0.0, 0.0, 0.0), 0b0001)  # motor 1 (front right) off at hover
    assert u == pytest.approx(15.0)
    assert tau[0] > 0.1 and tau[1] < -0.1 and abs(tau[2]) > 0.01  # rolls right-side down, pitches nose down, yaws


def _raw(*entries: dict) -> dict:
    return {"faults": list(entries)}


def test_faults_table_parses_and_names_the_bad_key():
    got = parse_faults(_raw({"time_s": 2.0, "vehicle": 3, "kind": "motor_off", "motor": 2},
                            {"time_s": 1.0, "vehicle": 1, "kind": "bridge_kill", "duration_s": 2.0}), 3, "x.toml")  # fmt: skip
    assert [f.kind for f in got] == ["bridge_kill", "motor_off"] and got[1].motor == 2 and got[0].end_s == 3.0
    bad = [({"time_s": 1.0, "vehicle": 1, "kind": "meteor"}, "faults.1.kind"),
           ({"time_s": -1.0, "vehicle": 1, "kind": "gps_off"}, "faults.1.time_s"),
           ({"time_s": 1.0, "vehicle": 4, "kind": "gps_off"}, "faults.1.vehicle"),
           ({"time_s": 1.0, "vehicle": 1, "kind": "gps_off", "duration_s": -2}, "faults.1.duration_s"),
           ({"time_s": 1.0, "vehicle": 1, "kind": "bridge_pause"}, "faults.1.duration_s"),
           ({"time_s": 1.0, "vehicle": 1, "kind": "motor_off", "motor": 5}, "faults.1.motor"),
           ({"time_s": 1.0, "vehicle": 1, "kind": "stream_off", "stream": "NOPE"}, "faults.1.stream"),
           ({"time_s": 1.0, "vehicle": 1, "kind": "clock_step", "step_s": 0}, "faults.1.step_s"),
           ({"time_s": 1.0, "vehicle": 1, "kind": "gps_off", "motor": 1}, "faults.1.motor")]  # fmt: skip
    for entry, key in bad:
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            parse_faults(_raw(entry), 3, "x.toml", streams={"LOCAL_POSITION_NED"})


# --- a real SITL process ----------------------------------------------------------------------------
def test_sitl_inject_failure_over_mavlink(tmp_path):
    """PX4: SYS_FAILURE_EN is an INT32 0 (DENIED), then 1: GPS off stops GPS_RAW_INT, ok brings it back."""
    with sitl(tmp_path, "disturbances.enabled=false", n=5) as sp:
        c = client(sp.offboard)
        try:
            assert wait(c, "HEARTBEAT", 5.0)
            c.mav.param_request_read_send(1, 1, b"SYS_FAILURE_EN", -1)
            pv = wait(c, "PARAM_VALUE", 3.0, lambda m: m.param_id == "SYS_FAILURE_EN")
            assert pv is not None and pv.param_type == 6 and pv.param_value == 0.0  # INT32 (bytewise 0 is 0.0)
            assert command(c, 1, 511, 24, 100000) == ACCEPTED  # GPS_RAW_INT at 10 Hz (the config pins fewer streams)
            drain(c)
            assert command(c, 1, 420, UNIT_GPS, TYPE_OFF, 0) == DENIED
            assert wait(c, "GPS_RAW_INT", 2.0) is not None  # still streaming
            c.mav.param_set_send(1, 1, b"SYS_FAILURE_EN", 1.401298464324817e-45, 6)  # INT32 1, bytewise
            assert wait(c, "PARAM_VALUE", 3.0, lambda m: m.param_id == "SYS_FAILURE_EN") is not None
            drain(c)
            assert command(c, 1, 420, UNIT_GPS, TYPE_OFF, 0) == ACCEPTED
            drain(c)
            assert wait(c, "GPS_RAW_INT", 1.5) is None  # the receiver is off
            assert command(c, 1, 420, UNIT_RC, TYPE_OFF, 0) == UNSUPPORTED
            assert command(c, 1, 420, UNIT_GPS, TYPE_OK, 0) == ACCEPTED
            assert wait(c, "GPS_RAW_INT", 2.0) is not None
        finally:
            c.close()


def test_ardupilot_does_not_know_the_command(tmp_path):
    """ArduCopter has no MAV_CMD_INJECT_FAILURE handler: UNSUPPORTED, and no SYS_FAILURE_EN (§3.29)."""
    with sitl(tmp_path, "disturbances.enabled=false", 'sitl.autopilot="ardupilot"', "sitl.tcp_port_base=-1", n=5) as sp:
        c = client(sp.offboard)
        try:
            assert wait(c, "HEARTBEAT", 5.0)
            assert command(c, 1, 420, UNIT_GPS, TYPE_OFF, 0) == UNSUPPORTED
            c.mav.param_request_read_send(1, 1, b"SYS_FAILURE_EN", -1)
            assert wait(c, "PARAM_VALUE", 1.0, lambda m: m.param_id == "SYS_FAILURE_EN") is None
        finally:
            c.close()


def test_stuck_gps_repeats_its_fix_and_off_hides_the_streams():
    """Streams and telemetry encoders of a real slot: a stuck receiver's GPS_RAW_INT keeps the fix of the
    moment it stuck while the vehicle moves; GPS off hides GPS_RAW_INT, then LOCAL_POSITION_NED."""
    from pymavlink.dialects.v20 import common as mavlink

    from rdv_mav.dynamics import DisturbanceModel
    from rdv_mav.scenarios.load import load_scenario
    from sim.config import parse_sitl
    from sim.slot import make_slot
    from sim.streams import Streams

    sc = load_scenario(str(ROOT / "configs" / "paper_table1.toml"))
    cfg = parse_sitl(sc)
    slot = make_slot(0, sc, cfg, DisturbanceModel(sc.disturbances, sc.n, 1), lambda: 0)
    streams = Streams(cfg, 0.004)
    mav = mavlink.MAVLink(None)

    def fix() -> tuple[int, int, int]:
        m = mav.parse_char(streams.emit(slot, "offboard", "GPS_RAW_INT", 1.0, 0.0))
        return m.lat, m.lon, m.alt

    v = slot.vehicle
    first = fix()
    v.fail.gps_stuck = tuple(v.state)
    v.state = (v.state[0] + 5.0, v.state[1] - 3.0, v.state[2] - 2.0, *v.state[3:])
    assert fix() == first  # stuck: the old fix
    v.fail.gps_stuck = None
    assert fix() != first  # healthy again: where the vehicle is
    slot.streams["offboard"]["GPS_RAW_INT"] = [0.1, 0.0]  # scheduled (the config pins fewer streams)
    assert "GPS_RAW_INT" in streams.due(slot, "offboard", 0.5)
    v.fail.gps_off_at = 1.0
    due = streams.due(slot, "offboard", 1.0)
    assert "GPS_RAW_INT" not in due and "LOCAL_POSITION_NED" in due
    assert "LOCAL_POSITION_NED" not in streams.due(slot, "offboard", 1.0 + EKF2_NOAID_TOUT_S)


def test_clock_step_bases_and_the_launchers_schedule(monkeypatch, tmp_path):
    """The bridge's stepped clock (rdv_mav/bridge/link/clock.py) and the launcher's side (rdv_mav/swarm/faults.py)."""
    from rdv_mav.bridge.link.clock import CLOCK_STEP_ENV, make_clock
    from rdv_mav.swarm.faults import FaultRunner, check

    c = make_clock("lockstep", (11000, -2.0))
    c.saw(10996)
    before = (c.log_us(), c.sign_us(), c.neighbour_rx_us(), c.shared_s(), c.sample_us(10996))
    c.saw(11000)
    assert c.log_us() - before[0] == 4000 - 2_000_000 and c.sign_us() == c.log_us() == c.verify_us()
    assert c.neighbour_rx_us() == 11_000_000 - 2_000_000 and c.shared_s() == pytest.approx(9.0)
    assert c.sample_us(11000) == 11_000_000  # the autopilot's clock does not step
    monkeypatch.setenv(CLOCK_STEP_ENV, "nonsense")
    with pytest.raises(ValueError, match=CLOCK_STEP_ENV):
        make_clock("realtime")
    monkeypatch.delenv(CLOCK_STEP_ENV)
    faults = parse_faults(_raw({"time_s": 2.0, "vehicle": 1, "kind": "clock_step", "step_s": 5.0},
                               {"time_s": 1.0, "vehicle": 2, "kind": "bridge_pause", "duration_s": 1.5},
                               {"time_s": 1.0, "vehicle": 3, "kind": "bridge_kill", "duration_s": 2.0},
                               {"time_s": 1.0, "vehicle": 3, "kind": "gps_off"}), 3, "x.toml")  # fmt: skip
    with pytest.raises(ValueError, match="needs --clock lockstep"):
        check(faults, "realtime")
    r = FaultRunner(faults, "lockstep", 10.0, tmp_path, lambda m: None, [])
    assert r.bridge_env(0) == {CLOCK_STEP_ENV: "12000:5.0"} and r.bridge_env(1) == {}
    assert [(t, what, f.vehicle) for t, _, what, f in r.events] == [(1.0, "stop", 2), (1.0, "kill", 3), (2.5, "cont", 2),
                                                                    (3.0, "restart", 3)]  # fmt: skip
    assert r.sitl_env() == {"RDV_MAV_FAULT_HOLDS": "1"}
