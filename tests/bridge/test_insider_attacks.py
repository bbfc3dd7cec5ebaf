"""Insider attacks on a signed realtime swarm (issue 19): the SITL and three real bridge processes
over MAVLink UDP on 127.0.0.1, flight phases from the ground, keys from `rdv-mav keygen`. The
attacker holds vehicle 2's keys (its bridge's: one per graph edge, D170) and sends RDV_PHASE frames built
with pymavlink and signed with the project's Signer from the operator's address (the one non-bridge
address a bridge takes RDV_PHASE from). Vehicle 3 never gets ready (its arming is refused).
Assertions are on the flight's outcome (who handed over, who landed and why) and on the counted
rejections, never on wall-clock speed."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time

from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.signing import Signer, link_key_path, read_key
from tests.bridge_harness import set_args
from tests.sitl_harness import ROOT, free_port_block

THREE = ROOT / "configs" / "three_rate.toml"


def _wait_for(paths, text, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if all(p.exists() and text in p.read_text() for p in paths):
            return True
        time.sleep(0.2)
    return False


def test_forged_confirmations_and_a_future_stamp_from_one_vehicle_key_start_nobody(tmp_path):
    """Attack 1: one RDV_PHASE signed with vehicle 2's key, start = now + 3.5 s, ready = confirmed =
    all, while 3 is not ready (before: 1 and 2 handed over and flew 8 s beside an unready 3).
    Attack 2: one with vehicle 2's key at signing timestamp 2^47-1 (before: bridge 1 dropped every
    later genuine frame of 2 as replayed)."""
    n = 3
    b, o, g = free_port_block(2 * n + 2)
    op_port = o + 2 * n
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + n}", f"bridge.phases.operator_port={op_port}",
            "sitl.start_on_ground=true", "bridge.phases.enabled=true", "bridge.phases.takeoff_alt_m=5.0",
            "bridge.phases.start_lead_s=3.0", "sitl.lockstep_release_s=0", "bridge.max_arm_attempts=3",
            "bridge.phases.agree_timeout_s=10", "bridge.phases.on_timeout=\"land\"",
            'sitl.faults=[{vehicle = 3, text = "Preflight Fail: baro stale"}]', 'bridge.signing_key_dir="keys"']  # fmt: skip
    config = tmp_path / "three.toml"
    shutil.copy(THREE, config)
    assert subprocess.run([sys.executable, "-m", "rdv_mav", "keygen", str(config), *set_args(sets[-1:])], cwd=ROOT,
                          capture_output=True, timeout=60).returncode == 0  # fmt: skip
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(config), "--clock", "realtime", "--duration", "40",
           "--out", str(out), *set_args(sets)]  # fmt: skip
    swarm = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    key2 = {j: read_key(link_key_path(tmp_path / "keys", 2, j)) for j in (1, 3)}  # 2's keys to its neighbours
    run_id = int((out / "run_id").read_text()) if _wait_for([out / "run_id"], "\n", 30) else 0
    try:
        logs = [out / "bridge1.log", out / "bridge2.log"]
        assert _wait_for(logs, "phase wait_start:", 60), [p.read_text()[-800:] for p in logs if p.exists()]
        sc_sysids = [json.loads((out / f"bridge{i}" / "run_config.json").read_text())["scenario"]["vehicles"][i - 1]
                     .get("system_id", i) for i in (1, 2)]  # fmt: skip
        mav = mavlink.MAVLink(None, srcSystem=sc_sysids[1], srcComponent=191)
        now_us = int(time.time() * 1e6)
        forged = mav.rdv_phase_encode(now_us, now_us + 3_500_000, 0b111, 0b111, 0, 2, 4, 0b11, run_id, 0).pack(mav)
        forged = {j: Signer(key2[j], j, lambda: now_us + 100_000).sign(forged) for j in (1, 3)}  # within the window
        mav.seq += 1
        future = mav.rdv_phase_encode(now_us + 1, 0, 0b010, 0, 0, 2, 4, 0b01, run_id, 0).pack(mav)
        future = Signer(key2[1], 1, lambda: 0, start=2**47 - 2).sign(future)  # signing timestamp 2^47-1
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            tx.bind(("127.0.0.1", op_port))
            for j in (1, 3):  # 2's neighbours (the graph is a triangle)
                tx.sendto(forged[j], ("127.0.0.1", o + n + j - 1))
            tx.sendto(future, ("127.0.0.1", o + n))
        finally:
            tx.close()
        rc = swarm.wait(180)
        assert rc == 0, swarm.stderr.read()[-3000:]
    finally:
        if swarm.poll() is None:
            swarm.terminate()
            swarm.wait(30)
        swarm.stdout.close()
        swarm.stderr.close()
    s = {i: json.loads((out / f"bridge{i}" / "summary.json").read_text()) for i in (1, 2, 3)}
    for i in (1, 2):
        fp = s[i]["flight_phases"]
        phases = [p["phase"] for p in fp["timeline"]]
        assert "run" not in phases and phases[-2:] == ["land", "landed"], fp["timeline"]
        assert "not ready: [3]" in fp["timeline"][-2]["why"], fp["timeline"][-2]
        assert fp["handover_s"] is None and s[i]["time_in_offboard_s"] == 0.0 and s[i]["counters"]["ticks"] == 0
    fp1 = s[1]["flight_phases"]
    assert fp1["link"]["signing"]["rejected"]["future"] == 1, fp1["link"]["signing"]
    assert fp1["agreement"]["said"]["2"]["ready"] and fp1["agreement"]["said"]["2"]["ready_mask"] & 0b100 == 0
    # bridge 1 kept hearing vehicle 2 after the future stamp: far more accepted frames than before it
    assert fp1["link"]["accepted"] > 40, fp1["link"]
    fp3 = s[3]["flight_phases"]
    assert fp3["phase"] == "failed" and fp3["agreement"]["false_claims"].get("2", 0) >= 1, fp3["agreement"]
