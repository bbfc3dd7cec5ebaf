"""The bridge and the autopilot's failsafe (real SITL, real bridge process, UDP on 127.0.0.1).

- An outage longer than COM_OF_LOSS_T (here: the bridge process stopped with SIGSTOP, a
  companion-computer hang) makes PX4's failsafe take the vehicle to POSCTL; the bridge notices,
  keeps commanding, and PX4 returns to OFFBOARD by itself (as measured on PX4 SIH).
- A mode change by a ground station is never overridden.
- ``bridge.reenter_after_failsafe = false`` keeps the bridge out after a failsafe.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from pymavlink import mavutil

from tests.bridge_harness import bridge, mode_changes
from tests.sitl_harness import ROOT, command, sitl, wait

PX4_OFFBOARD = 6 << 16
CUT_S = 12.0  # the link-proxy test's partition starts here (proxy clock): a loaded machine's start-up fits before it


def test_outage_past_the_offboard_timeout_then_px4_resumes_by_itself(tmp_path):
    """The companion computer hangs (SIGSTOP) for 2 s > COM_OF_LOSS_T: PX4 goes to POSCTL (CRITICAL)
    and returns to OFFBOARD by itself once setpoints come back (docs/autopilot-facts.md). The bridge
    hears the failsafe first (it reads what arrived during the stall before commanding again), keeps
    commanding, and never sends a mode request of its own."""
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        with bridge(tmp_path, sp) as (b, until, lines, out):
            assert until("OFFBOARD accepted"), "".join(lines)
            time.sleep(1.0)
            os.kill(b.pid, signal.SIGSTOP)  # the companion computer hangs: no setpoints for 2 s > COM_OF_LOSS_T
            time.sleep(2.0)
            os.kill(b.pid, signal.SIGCONT)
            assert until("left OFFBOARD by the autopilot's failsafe"), "".join(lines)
            assert until("returned to OFFBOARD by itself", 15), "".join(lines)
            time.sleep(1.0)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
        sp.stop()
        modes = mode_changes(sp)
    assert [m for m, _ in modes] == ["OFFBOARD", "POSCTL", "OFFBOARD"], modes
    assert modes[0][1] == "commanded" and modes[1][1].startswith("failsafe")
    assert not modes[2][1].startswith("commanded"), modes  # PX4 came back by itself, not on a request
    s = json.loads((out / "summary.json").read_text())
    c = s["counters"]
    assert c["failsafe_exits"] == 1 and c["autopilot_resumed"] == 1 and c["offboard_reentries"] == 0, c
    assert c["stalls"] >= 1, c
    assert s["phase"] == "run"
    ev = [e["event"] for e in s["mode_events"]]
    assert not any("asking for it" in e for e in ev), ev


def test_a_ground_station_mode_change_is_never_overridden(tmp_path):
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        # a ground station on vehicle 1's GCS port: it talks to that vehicle's own socket
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sp.bind}", source_system=255, source_component=190)
        try:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS: the SITL now sends to us too
            assert wait(gcs, "HEARTBEAT", 5) is not None
            with bridge(tmp_path, sp) as (b, until, lines, out):
                assert until("OFFBOARD accepted"), "".join(lines)
                time.sleep(0.5)
                while gcs.recv_match(blocking=False) is not None:
                    pass  # drain: a full receive buffer would drop the ACK
                gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
                assert command(gcs, 1, 176, 1, 4, 3) == 0  # PX4 AUTO.LOITER, by the ground station
                assert until("not by a failsafe"), "".join(lines)
                time.sleep(2.5)  # the bridge must not try to come back
                hb = wait(gcs, "HEARTBEAT", 3, lambda m: m.get_srcSystem() == 1)
                assert hb is not None and hb.custom_mode != PX4_OFFBOARD
                b.send_signal(signal.SIGTERM)
                assert b.wait(10) == 0
        finally:
            gcs.close()
        sp.stop()
        modes = mode_changes(sp)
    assert [m for m, _ in modes] == ["OFFBOARD", "HOLD"], modes
    s = json.loads((out / "summary.json").read_text())
    assert s["phase"] == "paused" and s["counters"]["offboard_reentries"] == 0


def test_reentry_can_be_switched_off(tmp_path):
    """With bridge.reenter_after_failsafe = false the bridge stays out after PX4's failsafe, and sends
    nothing that would bring PX4 back: after the stall it reads the failsafe heartbeat before its
    next tick, so not one setpoint reaches the autopilot."""
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        with bridge(tmp_path, sp, "bridge.reenter_after_failsafe=false") as (b, until, lines, out):
            assert until("OFFBOARD accepted"), "".join(lines)
            os.kill(b.pid, signal.SIGSTOP)
            time.sleep(2.0)
            os.kill(b.pid, signal.SIGCONT)
            assert until("staying out: bridge.reenter_after_failsafe = false"), "".join(lines)
            time.sleep(2.0)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
        sp.stop()
        modes = mode_changes(sp)
    s = json.loads((out / "summary.json").read_text())
    assert [m for m, _ in modes] == ["OFFBOARD", "POSCTL"], (modes, s["mode_events"])
    assert s["counters"]["failsafe_exits"] == 1 and s["counters"]["offboard_reentries"] == 0
    assert s["counters"]["autopilot_resumed"] == 0 and s["phase"] == "paused"


def test_autopilot_link_partition_through_the_link_proxy(tmp_path):
    """bridge <-> rdv-mav link <-> SITL, the link cut in both directions for 2.5 s (> COM_OF_LOSS_T):
    PX4's failsafe engages, the bridge reports the link loss and keeps commanding, and once the link
    is back PX4 returns to OFFBOARD by itself."""
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        bridge_port = sp.gcs + 20  # the bridge listens here; the proxy sits where the SITL sends
        proxy = subprocess.Popen(
            [sys.executable, "-m", "rdv_mav", "link", "--listen", f"127.0.0.1:{sp.offboard}", "--to",
             f"127.0.0.1:{bridge_port}", "--partition", f"{CUT_S}:{CUT_S + 2.5}", "--stats", str(tmp_path / "link.json"), "--quiet"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
        t_proxy = time.monotonic()
        try:
            with bridge(tmp_path, sp, f"bridge.autopilot_port_base={bridge_port}") as (b, until, lines, out):
                assert until("OFFBOARD accepted"), "".join(lines)
                assert time.monotonic() - t_proxy < CUT_S - 0.5, "OFFBOARD only after the partition began: start-up too slow"
                assert until("autopilot link lost", CUT_S + 2.0), "".join(lines)
                assert until("autopilot link back", 8), "".join(lines)
                time.sleep(2.0)
                b.send_signal(signal.SIGTERM)
                assert b.wait(10) == 0
        finally:
            proxy.send_signal(signal.SIGTERM)
            assert proxy.wait(10) == 0
            proxy.stderr.close()
        sp.stop()
        modes = mode_changes(sp)
    # PX4 left OFFBOARD during the partition and came back by itself when the bridge's setpoints (sent
    # all along) got through again
    assert [m for m, _ in modes] == ["OFFBOARD", "POSCTL", "OFFBOARD"], modes
    assert modes[1][1].startswith("failsafe") and not modes[2][1].startswith("commanded"), modes
    s = json.loads((out / "summary.json").read_text())
    c = s["counters"]
    assert c["autopilot_link_losses"] == 1 and c["offboard_reentries"] == 0, c
    # whether the bridge saw a POSCTL heartbeat depends on when PX4's 1 Hz heartbeat fell; if it did,
    # it also saw the return, and it never asked for OFFBOARD itself
    assert c["failsafe_exits"] == c["autopilot_resumed"] <= 1, c
    assert s["phase"] == "run"
    ev = [e["event"] for e in s["mode_events"]]
    assert any("autopilot link back" in e for e in ev), ev
    stats = json.loads((tmp_path / "link.json").read_text())
    # the proxy dropped both directions for the 2.5 s cut: the SITL's telemetry to the bridge (its
    # ATTITUDE_QUATERNION alone is 250 Hz once the bridge asked for it) and the bridge's output
    up, down = stats["up"]["impairment"], stats["down"]["impairment"]
    assert up["lost_partition"] > 2.5 * 250 and down["lost_partition"] > 0, (up, down)
    assert up["lost_random"] == up["lost_burst"] == down["lost_random"] == down["lost_burst"] == 0, (up, down)
