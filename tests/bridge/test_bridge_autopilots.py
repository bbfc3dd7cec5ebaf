"""The bridge's autopilot adapters end to end against the bundled SITL's personalities (real SITL,
real bridge process, UDP on 127.0.0.1): what docs/autopilot-facts.md says PX4 and ArduCopter do,
and what the bridge must do about it (docs/decisions.md D25-D27)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.mavlink.tlog import iter_tlog
from tests.bridge_harness import bridge, mode_changes
from tests.sitl_harness import PAPER, ROOT, command, random_port_base, sitl, wait

ARDU = ("sitl.autopilot=\"ardupilot\"", "sitl.ekf_position_ready_s=6.0", "controller.output_mode=\"rate\"",
        "disturbances.enabled=false")  # fmt: skip
BRIDGE_ARDU = ("bridge.autopilot=\"ardupilot\"", "controller.output_mode=\"rate\"")
SETPOINT_IDS = (82, 139)


def _msgid(p: bytes) -> int:
    return msgid_v2(p)


def test_ardupilot_guided_first_then_arm_and_guid_timeout_only_holds(tmp_path):
    """ArduPilot: GUIDED is refused until the EKF has a position (the reason is logged), the bridge
    enters GUIDED before arming, and a 4 s stall (> GUID_TIMEOUT 3 s) only makes the vehicle level and
    hold: no mode change, no failsafe, and the bridge resumes commanding."""
    with sitl(tmp_path, *ARDU) as sp:
        with bridge(tmp_path, sp, *BRIDGE_ARDU) as (b, until, lines, out):
            assert until("GUIDED refused", 20), "".join(lines)
            assert until("GUIDED and armed; running the rendezvous controller", 20), "".join(lines)
            time.sleep(1.0)
            os.kill(b.pid, signal.SIGSTOP)
            time.sleep(4.0)
            os.kill(b.pid, signal.SIGCONT)
            time.sleep(2.0)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
        sp.stop()
        modes = mode_changes(sp)
        veh = sp.summary()["vehicles"][0]
    assert [m for m, _ in modes] == ["GUIDED"], modes  # GUID_TIMEOUT is not a mode change
    assert veh["armed"], veh
    s = json.loads((out / "summary.json").read_text())
    c = s["counters"]
    assert s["phase"] == "run" and c["failsafe_exits"] == 0 and c["stalls"] >= 1, (s["phase"], c)
    assert c["mode_refusals"] >= 1 and c["arm_refusals"] == 0, c
    refusal = [e["event"] for e in s["mode_events"] if "GUIDED refused" in e["event"]]
    assert refusal and "requires position" in refusal[0], s["mode_events"]
    assert s["autopilot_params"]["confirmed"] == {"GUID_OPTIONS": 8.0, "ATC_ANGLE_BOOST": 0.0}
    # order on the wire: the accepted DO_SET_MODE comes before the first ARM the bridge sends
    t_guided = t_arm = None
    for t, p in iter_tlog(out / "bridge.tlog"):
        mid = _msgid(p)
        if mid == 77 and p[6] == 1 and t_guided is None:  # COMMAND_ACK from the autopilot
            cmd, result = p[10] | (p[11] << 8), p[12]
            if cmd == 176 and result == 0:
                t_guided = t
        if mid == 76 and p[6] == 191 and t_arm is None and (p[10 + 28] | (p[10 + 29] << 8)) == 400:
            t_arm = t  # COMMAND_LONG: 7 floats, then command (uint16)
    assert t_guided is not None and t_arm is not None and t_guided < t_arm, (t_guided, t_arm)


def test_ardupilot_disarmed_in_guided_is_never_streamed_to(tmp_path):
    """A ground station force-disarms the vehicle: ArduPilot stays in GUIDED, disarmed. The bridge
    must stop streaming at the first disarmed heartbeat (the issue saw 8,469 setpoints streamed to a
    disarmed ArduCopter)."""
    with sitl(tmp_path, *ARDU) as sp:
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sp.bind}", source_system=255, source_component=190)
        try:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
            assert wait(gcs, "HEARTBEAT", 5) is not None
            with bridge(tmp_path, sp, *BRIDGE_ARDU) as (b, until, lines, out):
                assert until("running the rendezvous controller", 25), "".join(lines)
                time.sleep(1.0)
                while gcs.recv_match(blocking=False) is not None:
                    pass
                assert command(gcs, 1, 400, 0, 21196) == 0  # force disarm
                assert until("disarmed", 5), "".join(lines)
                time.sleep(1.5)
                b.send_signal(signal.SIGTERM)
                assert b.wait(10) == 0
        finally:
            gcs.close()
        sp.stop()
        veh = sp.summary()["vehicles"][0]
    assert not veh["armed"] and veh["mode"] == "GUIDED", veh
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "paused" and s["counters"]["disarmed_stops"] == 1, s["counters"]
    # no setpoint after the first disarmed heartbeat from the autopilot (after it had been armed)
    armed_seen, first_disarmed, late = False, None, 0
    for t, p in iter_tlog(out / "bridge.tlog"):
        mid = _msgid(p)
        if mid == 0 and p[6] == 1 and len(p) >= 10 + 9:
            armed = bool(p[10 + 6] & 128)  # HEARTBEAT payload: custom_mode u32, type, autopilot, base_mode
            armed_seen |= armed
            if armed_seen and not armed and first_disarmed is None:
                first_disarmed = t
        elif mid in SETPOINT_IDS and p[6] == 191 and first_disarmed is not None:
            late += 1
    assert first_disarmed is not None and late == 0, (first_disarmed, late)


def test_an_arming_refusal_is_surfaced_bounded_and_ends_failed(tmp_path):
    """PX4 refuses to arm for health, with a STATUSTEXT reason: the bridge logs the reason with each
    refusal, stops after bridge.max_arm_attempts, and ends in phase failed with the reason."""
    fault = 'sitl.faults=[{vehicle = 1, text = "No valid data from Baro 0"}]'
    with sitl(tmp_path, "disturbances.enabled=false", fault) as sp:
        with bridge(tmp_path, sp, "bridge.max_arm_attempts=3", "bridge.retry_s=0.3") as (b, until, lines, out):
            assert until("giving up", 25), "".join(lines)
            time.sleep(0.5)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
        sp.stop()
        veh = sp.summary()["vehicles"][0]
    assert not veh["armed"]
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "failed" and s["counters"]["arm_refusals"] == 3, (s["phase"], s["counters"])
    assert "No valid data from Baro 0" in s["failure"], s["failure"]
    refusals = [e["event"] for e in s["mode_events"] if e["event"].startswith("arming refused")]
    assert len(refusals) == 3 and all("Baro 0" in r and "TEMPORARILY_REJECTED" in r for r in refusals), refusals
    assert s["counters"]["setpoints_sent"] > 0  # the pre-arm stream, then nothing more was tried
    assert any(m["text"].startswith("Arming denied") for m in s["autopilot_statustext"])


def test_a_wrong_system_id_is_named_with_the_fix(tmp_path):
    """ArduPilot instances come up as system id 1 unless MAV_SYSID / --sysid is set: the bridge of
    vehicle 2 says exactly that instead of looping 'no heartbeat from sysid 2'."""
    with sitl(tmp_path, *ARDU, "sitl.sysid=\"autopilot_default\"") as sp:
        out = tmp_path / "bridge2"
        cmd = [sys.executable, "-m", "rdv_mav", "bridge", str(PAPER), "--vehicle", "2", "--out", str(out),
               "--set", f"sitl.offboard_port_base={sp.offboard}", "--set", f"bridge.neighbour_port_base={sp.gcs + 10}",
               "--set", "bridge.heartbeat_timeout_s=1.0", *[a for s in BRIDGE_ARDU for a in ("--set", s)]]  # fmt: skip
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        seen: list[str] = []
        try:  # until the line comes (a loaded machine may take seconds to start the bridge), then 2 more heartbeats
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not any("is on this port" in x for x in seen):
                line = p.stderr.readline()
                if not line:
                    break
                seen.append(line)
            time.sleep(2.5)
        finally:
            p.send_signal(signal.SIGTERM)
            _, rest = p.communicate(timeout=30)
        err = "".join(seen) + rest
    assert "system id 1 is on this port, but vehicle 2 is configured as system id 2" in err, err
    assert "MAV_SYSID = 2" in err and "--sysid 2" in err, err
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "wait_heartbeat" and s["foreign_autopilot_sysids"].get("1", 0) >= 2, s


THREE = ROOT / "configs" / "three_rate.toml"


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_three_vehicles_in_rate_mode_fly_both_personalities_with_one_config(tmp_path, autopilot, clock):
    """configs/three_rate.toml, the same config apart from sitl.autopilot (the bridges follow it):
    each personality is entered its own way (PX4: arm, OFFBOARD; ArduPilot: GUIDED after the EKF
    position, then arm) and the swarm meets when the in-process simulator says it does."""
    from rdv_mav.scenarios.load import load_scenario
    from rdv_mav.simulation import FixedStepSimulator

    ref = FixedStepSimulator(load_scenario(THREE)).run(16.0).summary["time_to_rendezvous_s"]
    out = tmp_path / "run"
    w = 10
    base = random_port_base(4 * w)
    sets = [f'sitl.autopilot="{autopilot}"', f"sitl.bind_port_base={base}", f"sitl.offboard_port_base={base + w}",
            f"sitl.gcs_port={base + 2 * w}", f"bridge.neighbour_port_base={base + 3 * w}"]  # fmt: skip
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(THREE), "--clock", clock, "--duration", "16", "--quiet", "--no-plots",
           "--out", str(out), *[a for s in sets for a in ("--set", s)]]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    if clock == "lockstep":  # the same ticks as in-process: the same meeting time
        assert s["time_to_rendezvous_s"] == pytest.approx(ref, rel=0.05), (s["time_to_rendezvous_s"], ref)
    else:  # realtime: the vehicles are released as each enters OFFBOARD, so only the outcome is checked
        assert s["time_to_rendezvous_s"] is not None and s["time_to_rendezvous_s"] < 16.0, s["time_to_rendezvous_s"]
    # lockstep ends where in-process ends (< 1 cm at 16 s); realtime releases each vehicle when the
    # scheduler lets it enter OFFBOARD, so its final spread depends on load (1.6 cm seen at load 4):
    # it is held to the config's rendezvous tolerance, the metric's own definition of "met"
    assert s["max_pairwise_distance_m"] < (0.01 if clock == "lockstep" else 0.1), s["max_pairwise_distance_m"]
    mode = "OFFBOARD" if autopilot == "px4" else "GUIDED"
    for i in (1, 2, 3):
        b = json.loads((out / f"bridge{i}" / "summary.json").read_text())
        assert b["autopilot"] == autopilot and b["phase"] == "run" and b["counters"]["failsafe_exits"] == 0, b["phase"]
        assert b["output_mode"] == "rate" and b["counters"]["disarmed_stops"] == 0
    sitl_modes = [[m["mode"] for m in v["mode_changes"]] for v in json.loads((out / "sitl" / "summary.json").read_text())["vehicles"]]
    assert all(m == [mode] for m in sitl_modes), sitl_modes


def test_the_shared_frame_offset_comes_from_the_autopilots_ekf_origin(tmp_path):
    """The SITL's vehicle 1 has its local origin 5 m north, 3 m west and 1 m below the datum; the
    bridge is NOT told (its config says 0): it takes the offset from GPS_GLOBAL_ORIGIN and the
    datum, to the resolution of the message (1e-7 deg, about 1 cm)."""
    with sitl(tmp_path, "disturbances.enabled=false", "vehicles.1.local_origin_ned_m=[5.0, -3.0, 1.0]") as sp:
        with bridge(tmp_path, sp) as (b, until, lines, out):
            assert until("OFFBOARD accepted"), "".join(lines)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
    s = json.loads((out / "summary.json").read_text())
    fo = s["frame_origin"]
    assert fo["source"] == "autopilot", fo
    assert all(abs(a - e) < 0.012 for a, e in zip(fo["offset_ned_m"], (5.0, -3.0, 1.0))), fo
