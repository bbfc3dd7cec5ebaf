"""The personalities against their autopilots' source (docs/autopilot-facts.md §2.26-§2.28, §3.18-§3.23):
ArduCopter's take-off profile, land-detector disarm, STATUSTEXT texts, declared parameter types, the
PARAM_VALUE echo to every link and copter defaults; PX4's take-off, landing, data-link and RC
parameters. Lockstep runs of the kit (rdv_mav.testing): simulated time, the same result every run."""

from __future__ import annotations

import math
import socket
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.testing import Sim
from sim.personality.ardupilot import ArduCopterAutopilot, ArduOptions, TakeoffProfile

GROUND = ("sitl.start_on_ground=true", "sitl.ground.enabled=true")
GUIDED, LAND = 4, 9


def _drain(conn):
    return lambda t: [None for _ in iter(lambda: conn.recv_match(blocking=False), None)]


def _params(sim: Sim, conn, sysid: int) -> dict:
    conn.mav.param_request_list_send(sysid, 1)
    sim.advance(0.1)
    return {m.param_id: m for _, m in sim.capture.from_vehicle.messages("PARAM_VALUE")}


def _alt(sim: Sim, z0: float) -> float:
    return z0 - sim.truth(1).position_ned_m[2]


@pytest.fixture
def copter():
    with Sim(personality="ardupilot", seed=3, sets=GROUND) as sim:
        conn = sim.connect(1)
        sim.every(0.05, _drain(conn))
        sim.advance(0.2)
        yield sim, conn, sim.endpoint(1).sysid


def test_ardupilot_takeoff_spool_jerk_limited_climb_and_land_detector_disarm(copter):
    """§3.20: nothing for MOT_SPOOL_TIME, then an S-curve (PSC_JERK_Z 5, WPNAV_ACCEL_Z 1 m/s^2,
    WPNAV_SPEED_UP 2.5 m/s): 9.5 m of a 10 m take-off after about 6-7 s, not 4.2 s. §3.21: LAND
    disarms LAND_DETECTOR_TRIGGER_SEC + spool-down (1.5 s) after touchdown, not at it."""
    sim, c, sid = copter
    c.mav.command_long_send(sid, 1, 176, 0, 1, GUIDED, 0, 0, 0, 0, 0)
    c.mav.command_long_send(sid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    sim.advance(0.2)
    assert sim.armed(1)
    z0 = sim.truth(1).position_ned_m[2]
    c.mav.command_long_send(sid, 1, 22, 0, 0, 0, 0, math.nan, 0, 0, 10.0)
    sim.advance(0.01)
    t0 = sim.t
    sim.advance(0.45)
    assert _alt(sim, z0) < 0.02  # spooling up
    sim.advance(0.55)
    assert _alt(sim, z0) < 0.3  # 1 s after the command: the jerk-limited start
    sim.run_until(lambda: _alt(sim, z0) >= 9.5, 15.0, what="9.5 m")
    took = sim.t - t0
    assert 5.8 <= took <= 7.5, took
    sim.advance(3.0)
    assert abs(_alt(sim, z0) - 10.0) < 0.1 and sim.mode(1) == "GUIDED"
    c.mav.command_long_send(sid, 1, 176, 0, 1, LAND, 0, 0, 0, 0, 0)
    sim.run_until(lambda: not sim.armed(1), 40.0, what="disarmed after LAND")
    sim.advance(0.1)  # the STATUSTEXT goes out with the next telemetry
    v = sim.summary()["vehicles"][0]
    touch, off = v["touchdowns"][-1]["t_s"], v["arming_events"][-1]
    assert off["why"] == "landing" and 1.45 <= off["t_s"] - touch <= 1.6
    texts = [m.text for _, m in sim.capture.from_vehicle.messages("STATUSTEXT")]
    assert texts.count("Arming motors") == 1 and texts[-1] == "Disarming motors"  # §3.22
    assert not any(t.startswith("Disarmed by") for t in texts)


def test_takeoff_profile_shape():
    """The S-curve: symmetric, never above the speed limit, its integral the distance."""
    p = TakeoffProfile(10.0, 2.5, 1.0, 5.0)
    dt = 0.001
    n = int(p.duration() / dt) + 1
    v = [p.speed_at(k * dt) for k in range(n)]
    assert max(v) == pytest.approx(2.5) and sum(v) * dt == pytest.approx(10.0, abs=0.01)
    assert p.duration() == pytest.approx(2 * 2.7 + (10.0 - 2.5 * 2.7) / 2.5)  # ramp 2.5/1 + 1/5 = 2.7 s
    short = TakeoffProfile(1.0, 2.5, 1.0, 5.0)
    assert short.peak() < 2.5 and sum(short.speed_at(k * dt) for k in range(int(short.duration() / dt) + 1)) * dt \
        == pytest.approx(1.0, abs=0.01)  # fmt: skip


def test_ardupilot_parameter_types_defaults_and_echo_to_every_link(copter):
    """§3.18: AP_Int8 parameters are MAV_PARAM_TYPE_INT8 (AP_Int16 INT16, AP_Int32 INT32, AP_Float
    REAL32); §3.23: copter defaults; §3.19: the PARAM_VALUE of a PARAM_SET reaches every link, the
    ground-station port too, with param_index -1 (65535)."""
    sim, c, sid = copter
    p = _params(sim, c, sid)
    types = {k: m.param_type for k, m in p.items()}
    assert types["DISARM_DELAY"] == types["ATC_ANGLE_BOOST"] == types["FRAME_CLASS"] == mavlink.MAV_PARAM_TYPE_INT8
    assert types["MOT_HOVER_LEARN"] == types["FENCE_ENABLE"] == mavlink.MAV_PARAM_TYPE_INT8
    assert types["LAND_SPEED"] == types["MAV_SYSID"] == mavlink.MAV_PARAM_TYPE_INT16
    assert types["GUID_OPTIONS"] == mavlink.MAV_PARAM_TYPE_INT32
    assert types["WPNAV_SPEED_UP"] == types["FENCE_RADIUS"] == types["GUID_TIMEOUT"] == mavlink.MAV_PARAM_TYPE_REAL32
    values = {k: m.param_value for k, m in p.items()}
    assert (values["FENCE_RADIUS"], values["FENCE_ALT_MAX"], values["FENCE_ENABLE"]) == (300.0, 100.0, 0.0)
    assert (values["WPNAV_SPEED_UP"], values["WPNAV_ACCEL_Z"], values["PSC_JERK_Z"]) == (250.0, 100.0, 5.0)
    assert (values["MOT_SPOOL_TIME"], values["DISARM_DELAY"], values["LAND_SPEED"]) == (0.5, 10.0, 50.0)
    # a second link: a ground station on the vehicle's "other" port (rdv-mav sitl's ground-station port is off
    # in the kit; anyone who talks to the SITL's bind port is on that link)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    try:
        mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        gcs.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), (sim.sitl.cfg.host, sim.sitl.cfg.bind_port_base))
        sim.advance(0.05)
        c.mav.param_set_send(sid, 1, b"FENCE_RADIUS", 150.0, mavlink.MAV_PARAM_TYPE_REAL32)
        sim.advance(0.05)
        got = []
        parser = mavlink.MAVLink(None)
        while True:
            try:
                data = gcs.recv(65535)
            except BlockingIOError:
                break
            got += [m for m in (parser.parse_buffer(data) or []) if m.get_type() == "PARAM_VALUE"]
    finally:
        gcs.close()
    assert [(m.param_id, m.param_value, m.param_index) for m in got] == [("FENCE_RADIUS", 150.0, 65535)]
    echo = [m for _, m in sim.capture.from_vehicle.messages("PARAM_VALUE") if m.param_id == "FENCE_RADIUS"][-1]
    assert (echo.param_value, echo.param_index) == (150.0, 65535)


def test_ardupilot_pure_logic_texts():
    ap = ArduCopterAutopilot(1, ArduOptions(position_ready_s=0.0), in_air=False)
    ap.set_mode(0.0, GUIDED)
    ap.arm(0.0, True, False)
    ap.arm(1.0, False, False)
    assert [t for _, t in ap.statustext] == ["Arming motors", "Disarming motors"]


@pytest.fixture
def px4():
    with Sim(personality="px4", seed=3, sets=GROUND) as sim:
        conn = sim.connect(1)
        sim.every(0.05, _drain(conn))
        sim.advance(0.2)
        yield sim, conn, sim.endpoint(1).sysid


def test_px4_takeoff_land_and_link_parameters(px4):
    """§2.20-§2.21, §2.26-§2.27: MIS_TAKEOFF_ALT 2.5 m at up to MPC_TKO_SPEED 1.5 m/s, landing at
    MPC_LAND_SPEED 0.7 m/s; NAV_DLL_ACT 0 (no action on a lost GCS link: a 12 s partition in Hold
    changes nothing), COM_DL_LOSS_T 10 s, COM_RC_IN_MODE 3 (no sticks: pilot modes refused)."""
    sim, c, sid = px4
    p = _params(sim, c, sid)
    got = {k: (m.param_type, m.param_value) for k, m in p.items()}
    assert got["MIS_TAKEOFF_ALT"] == (mavlink.MAV_PARAM_TYPE_REAL32, 2.5)
    assert got["MPC_TKO_SPEED"] == (mavlink.MAV_PARAM_TYPE_REAL32, 1.5)
    assert got["MPC_LAND_SPEED"][1] == pytest.approx(0.7)
    ints = {k: p[k] for k in ("NAV_DLL_ACT", "COM_DL_LOSS_T", "COM_RC_IN_MODE")}
    assert all(m.param_type == mavlink.MAV_PARAM_TYPE_INT32 for m in ints.values())
    decoded = {k: int.from_bytes(struct.pack("<f", m.param_value), "little") for k, m in ints.items()}
    assert decoded == {"NAV_DLL_ACT": 0, "COM_DL_LOSS_T": 10, "COM_RC_IN_MODE": 3}  # PX4 sends INT32 bytewise
    c.mav.command_long_send(sid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    sim.advance(0.1)
    z0 = sim.truth(1).position_ned_m[2]
    c.mav.command_long_send(sid, 1, 22, 0, 0, 0, 0, math.nan, 0, 0, math.nan)  # NaN: MIS_TAKEOFF_ALT
    sim.run_until(lambda: sim.mode(1) == "HOLD" and sim.t > 1.0, 10.0, what="take-off done")
    hist = [s for s in sim.truth_history(1) if s.t_s > 0.3]
    assert max(-s.velocity_ned_mps[2] for s in hist) <= 1.5 + 0.05
    assert abs(_alt(sim, z0) - 2.5) < 0.2
    c.mav.command_long_send(sid, 1, 176, 0, 1, 3, 0, 0, 0, 0, 0)  # POSCTL needs a pilot: refused
    sim.link(1).partition(12.0)
    sim.advance(12.5)
    assert sim.mode(1) == "HOLD" and sim.armed(1)  # NAV_DLL_ACT 0, and no stick input to switch to POSCTL
    c.mav.command_long_send(sid, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
    sim.run_until(lambda: sim.mode(1) == "LAND", 2.0)
    sim.advance(1.5)
    assert -sim.truth(1).velocity_ned_mps[2] == pytest.approx(-0.7, abs=0.05)
