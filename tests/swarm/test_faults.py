"""The ``[[faults]]`` table end to end (docs/faults.md): real SITL and bridge processes in lockstep,
5 vehicles hovering 4 m up, one fault per vehicle, two runs (the SITL's kinds; the processes' kinds).
Each test asserts one kind's bridge reaction and vehicle outcome, as docs/faults.md reports them.

Times: the faults start at scenario time 1.0 s = simulated time 11.0 s since boot (the lockstep
release is at sitl.lockstep_release_s = 10 s)."""

from __future__ import annotations

import json
import sys

import pytest

from rdv_mav.mavlink.lockstep import LOCKSTEP_EPOCH_US
from rdv_mav.mavlink.tlog import iter_tlog
from tests.sitl_harness import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import envelope_study as study  # noqa: E402

T0 = 11.0  # the faults' start on the SITL's clock (s since boot)
RATE_HZ = 250  # the control rate: LOCAL_POSITION_NED's rate under the bridge
SITL_FAULTS = [
    {"time_s": 1.0, "vehicle": 1, "kind": "gps_off"},
    {"time_s": 1.0, "vehicle": 2, "kind": "motor_off", "motor": 1},
    {"time_s": 1.0, "vehicle": 3, "kind": "gyro_stuck"},
    {"time_s": 1.0, "vehicle": 4, "kind": "accel_stuck"},
    {"time_s": 1.0, "vehicle": 5, "kind": "stream_off", "stream": "LOCAL_POSITION_NED", "duration_s": 2.0},
    {"time_s": 1.0, "vehicle": 5, "kind": "gps_stuck"},
]
PROCESS_FAULTS = [
    {"time_s": 1.0, "vehicle": 1, "kind": "bridge_pause", "duration_s": 1.5},
    {"time_s": 1.0, "vehicle": 2, "kind": "link_partition", "duration_s": 1.5},
    {"time_s": 1.0, "vehicle": 3, "kind": "clock_step", "step_s": 5.0},
    {"time_s": 1.0, "vehicle": 4, "kind": "bridge_kill", "duration_s": 2.0},
    {"time_s": 1.0, "vehicle": 5, "kind": "neighbour_loss", "duration_s": 2.0},
]


def scenario(faults: list[dict], duration_s: float) -> dict:
    raw = study.scenario_raw(5, study.CASES[5]["mixed"], duration_s)
    raw["sitl"]["ground"] = {"enabled": True}
    raw["sitl"]["thrust"]["drag_N_per_mps"] = 0.0
    for v in raw["vehicles"]:
        v["position_m"][2] = -4.0
    raw["controller"]["anchor"]["target_ned_m"] = [0.0, 0.0, -4.0]
    raw["bridge"]["geofence"]["enabled"] = False
    raw["bridge"]["offboard_loss"] = {"timeout_s": 1.0}
    raw["faults"] = faults
    return raw


class Run:
    def __init__(self, path) -> None:
        self.path = path
        self.swarm = json.loads((path / "summary.json").read_text())
        self.sitl = json.loads((path / "sitl" / "summary.json").read_text())

    def v(self, i: int) -> dict:
        return self.sitl["vehicles"][i - 1]

    def bridge(self, name: str) -> dict:
        return json.loads((self.path / name / "summary.json").read_text())

    def events(self, name: str) -> list[tuple[int, str]]:
        """The bridge's mode events, without the wall-clock link-loss notes (docs/faults.md)."""
        return [(e["t_ms"], e["event"]) for e in self.bridge(name)["mode_events"]
                if "autopilot link lost" not in e["event"] and "autopilot link back" not in e["event"]]  # fmt: skip


def _tlog(r: Run, bridge: str, mtype: str) -> list[tuple[float, object]]:
    """``(s on the SITL's clock, message)`` of every ``mtype`` the bridge received (its tlog)."""
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    out = []
    for t_us, pkt in iter_tlog(r.path / bridge / "bridge.tlog"):
        for m in mav.parse_buffer(pkt) or []:
            if m.get_type() == mtype:
                out.append(((t_us - LOCKSTEP_EPOCH_US) / 1e6, m))
    return out


@pytest.fixture(scope="module")
def sitl_run(tmp_path_factory) -> Run:
    out = tmp_path_factory.mktemp("faults-sitl")
    study.run_swarm(scenario(SITL_FAULTS, 9.0), out, 9.0)
    return Run(out / "run")


@pytest.fixture(scope="module")
def process_run(tmp_path_factory) -> Run:
    out = tmp_path_factory.mktemp("faults-process")
    study.run_swarm(scenario(PROCESS_FAULTS, 7.0), out, 7.0)
    return Run(out / "run")


def _flies_on(r: Run, i: int, bridge: str) -> None:
    v = r.v(i)
    assert v["armed"] and v["mode"] == "OFFBOARD" and not v["crashed"], (v["mode_changes"], v["arming_events"])
    assert r.bridge(bridge)["phase"] == "run"


def _failsafe_then_back(r: Run, i: int, bridge: str) -> None:
    """PX4's offboard loss 1.4 s after the last setpoint (COM_OF_LOSS_T 1 + 0.4; COM_OBL_RC_ACT 0:
    POSCTL), cleared 0.5 s after the setpoints resume at 2.5 s (autopilot-facts §2.16): back in
    OFFBOARD by itself at 13.0 s. The bridge, silent from 11.0 to 12.5 s, sees no failsafe (its
    1 Hz heartbeat missed the 0.6 s in POSCTL) and flies on."""
    modes = [(round(m["t_s"], 3), m["mode"], m["why"]) for m in r.v(i)["mode_changes"]]
    assert len(modes) == 3 and modes[1] == (12.396, "POSCTL", "failsafe: offboard setpoints lost"), modes
    # the first setpoint after the fault's end: at 12.5 s unless the loaded machine made the bridge miss that tick
    t_back, mode, why = modes[2]
    assert mode == "OFFBOARD" and why.startswith("failsafe cleared: setpoints resumed at 12.5"), modes
    assert 13.0 <= t_back < 13.1, modes
    assert r.events(bridge) == [(17000, "the autopilot announced its power-off: control loop stopped")]
    _flies_on(r, i, bridge)


# --- the SITL's kinds -----------------------------------------------------------------------------------
def test_gps_off_stops_the_position_after_the_noaid_timeout_unnoticed(sitl_run):
    r = sitl_run
    # LOCAL_POSITION_NED stops 5 s after the GPS (EKF2_NOAID_TOUT): what the bridge received, on the SITL's clock
    t = [t for t, _ in _tlog(r, "bridge1", "LOCAL_POSITION_NED")]
    assert max(t) == pytest.approx(T0 + 5.0 - 1.0 / RATE_HZ, abs=0.005), max(t)
    assert sum(1 for x in t if T0 <= x < T0 + 5.0) == pytest.approx(5 * RATE_HZ, abs=2)
    assert r.events("bridge1") == [(19000, "the autopilot announced its power-off: control loop stopped")]
    _flies_on(r, 1, "bridge1")


def test_motor_off_crashes_and_the_bridge_stops(sitl_run):
    r = sitl_run
    v = r.v(2)
    assert v["crashed"] and not v["armed"] and len(v["touchdowns"]) == 1 and v["touchdowns"][0]["crash"]
    assert v["touchdowns"][0]["t_s"] <= 1.0 + 1.5  # scenario time: a 4 m fall, 1 s
    ev = r.events("bridge2")
    assert ev[0][1].startswith("the vehicle is disarmed in OFFBOARD") and T0 * 1000 < ev[0][0] <= (T0 + 1.5) * 1000, ev
    assert r.bridge("bridge2")["phase"] == "paused"
    assert r.bridge("bridge1")["neighbours"]["2"]["quarantines"] >= 1  # its neighbour saw the fall as a velocity jump


def test_gyro_stuck_crashes(sitl_run):
    r = sitl_run
    v = r.v(3)
    assert v["crashed"] and v["touchdowns"][0]["crash"] and 1.0 < v["touchdowns"][0]["t_s"] <= 1.0 + 6.0
    ev = r.events("bridge3")
    assert ev[0][1].startswith("the vehicle is disarmed in OFFBOARD"), ev
    assert r.bridge("bridge3")["phase"] == "paused"


def test_accel_stuck_is_flown_through(sitl_run):
    r = sitl_run
    acc = [(t, (m.xacc, m.yacc, m.zacc)) for t, m in _tlog(r, "bridge4", "HIGHRES_IMU")]  # the hover estimate's input
    after = {a for t, a in acc if t > T0 + 0.05}
    assert len(after) == 1 and len({a for t, a in acc if 10.0 < t < T0}) > 1  # frozen from the fault on
    assert r.events("bridge4") == [(19000, "the autopilot announced its power-off: control loop stopped")]
    _flies_on(r, 4, "bridge4")


def test_stream_off_goes_unnoticed_and_gps_stuck_freezes_the_fix(sitl_run):
    r = sitl_run
    t = [t for t, _ in _tlog(r, "bridge5", "LOCAL_POSITION_NED")]
    assert not [x for x in t if T0 + 0.002 < x < T0 + 2.0 - 0.002]  # 2 s without the stream, then back
    assert sum(1 for x in t if x >= T0 + 2.0) == pytest.approx(6 * RATE_HZ, abs=2)  # 13 s to the end at 19 s
    assert r.events("bridge5") == [(19000, "the autopilot announced its power-off: control loop stopped")]
    _flies_on(r, 5, "bridge5")
    # gps_stuck: the bridge does not read GPS_RAW_INT (it turns the stream off in lockstep), so the frozen fix
    # (tests/sim/test_failures.py) changes nothing it sees
    assert r.v(5)["failures"]["gps_stuck"]


# --- the processes' kinds -------------------------------------------------------------------------------
def test_bridge_pause_failsafe_then_reentry(process_run):
    r = process_run
    assert {"paused": "bridge1", "fault": 1, "kind": "bridge_pause", "sitl_time_s": 1.0} in r.swarm["faults"]
    assert {"resumed": "bridge1", "fault": 1, "kind": "bridge_pause", "sitl_time_s": 2.5} in r.swarm["faults"]
    _failsafe_then_back(r, 1, "bridge1")


def test_link_partition_failsafe_then_reentry(process_run):
    r = process_run
    assert r.v(2)["failures"]["partition_dropped"] > 0
    _failsafe_then_back(r, 2, "bridge2")


def test_clock_step_moves_the_companions_stamps_only(process_run):
    r = process_run
    jumps = []
    prev = None
    for t_us, _ in iter_tlog(r.path / "bridge3" / "bridge.tlog"):
        if prev is not None and t_us - prev > 1_000_000 and (prev - LOCKSTEP_EPOCH_US) / 1e6 > 10.5:
            jumps.append(((prev - LOCKSTEP_EPOCH_US) / 1e6, (t_us - prev) / 1e6))
        prev = t_us
    assert len(jumps) == 1 and jumps[0][0] == pytest.approx(T0, abs=0.01) and jumps[0][1] == pytest.approx(5.0, abs=0.01)
    assert [m["mode"] for m in r.v(3)["mode_changes"]] == ["OFFBOARD"]  # no failsafe
    assert r.events("bridge3") == [(17000, "the autopilot announced its power-off: control loop stopped")]
    _flies_on(r, 3, "bridge3")


def test_bridge_kill_and_restart(process_run):
    r = process_run
    assert {"killed": "bridge4", "fault": 4, "kind": "bridge_kill", "sitl_time_s": 1.0} in r.swarm["faults"]
    assert {"restarted": "bridge4-restart1", "fault": 4, "kind": "bridge_kill", "sitl_time_s": 3.0} in r.swarm["faults"]
    assert r.swarm["ended"]["bridge4"] == "was killed by SIGKILL" and r.swarm["stopped_by"] is None
    modes = [(round(m["t_s"], 3), m["mode"], m["why"]) for m in r.v(4)["mode_changes"]]
    assert modes[1] == (12.396, "POSCTL", "failsafe: offboard setpoints lost"), modes
    # the restarted bridge runs its start-up sequence (docs/bridge.md): its setpoints end the failsafe
    # (PX4 back to OFFBOARD by itself) or it commands OFFBOARD, whichever comes first; when depends on its
    # start-up in wall time, so only the order is asserted
    assert modes[2][1] == "OFFBOARD" and modes[2][0] > T0 + 2.0 and len(modes) == 3, modes
    assert modes[2][2] == "commanded" or modes[2][2].startswith("failsafe cleared: setpoints resumed"), modes
    _flies_on(r, 4, "bridge4-restart1")


def test_neighbour_loss_burst(process_run):
    r = process_run
    lost = r.v(5)["radio"]["fault_lost"]
    assert lost == {"out": 2 * 2 * RATE_HZ, "in": 2 * RATE_HZ}  # 2 s, loss 1: both neighbours out; 4 was dead in
    nb = r.bridge("bridge1")["neighbours"]["5"]
    assert nb["lost"] == 2 * RATE_HZ and nb["stale_ticks"] > 0
    _flies_on(r, 5, "bridge5")
