"""Realtime phases on the autopilot's clock (D191, D192): a realtime swarm whose SITL runs slower than
the wall clock (``sitl.speed = 0.6``) and is stopped with SIGSTOP bursts in the run phase still flies
``bridge.phases.run_s`` of the vehicles' own time; the bridges report the drift and the swarm marks
the run ``timing_degraded``.

Real processes and UDP on 127.0.0.1. Realtime, but nothing here depends on how fast the machine is:
the SITL's clock is slower than the wall clock by construction (speed 0.6), and a run phase counted on
the wall clock would give about 0.6 x run_s of control whatever the load (checked: that build fails)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.sitl_harness import ROOT, free_port_block

RUN_S = 3.0


def _children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _sitl_pid(swarm_pid: int) -> int | None:
    for c in _children(swarm_pid):
        try:
            if b"\0sitl\0" in Path(f"/proc/{c}/cmdline").read_bytes():
                return c
        except OSError:
            pass
    return None


def test_a_slow_and_stopped_realtime_sitl_still_gets_run_s_of_control(tmp_path):
    n = 3
    b, o, g = free_port_block(2 * n + 2)
    out = tmp_path / "run"
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", "sitl.gcs_port=0",
            f"bridge.neighbour_port_base={o + n}", f"bridge.phases.operator_port={o + 2 * n}", "sitl.speed=0.6",
            "sitl.start_on_ground=true", "bridge.phases.enabled=true", f"bridge.phases.run_s={RUN_S}",
            "bridge.phases.start_lead_s=2"]  # fmt: skip
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(ROOT / "configs" / "three_rate.toml"), "--clock", "realtime",
           "--duration", "13", "--out", str(out), "--quiet", *[a for s in sets for a in ("--set", s)]]  # fmt: skip
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stops = 0
    try:
        deadline = time.monotonic() + 240
        log = out / "bridge1.log"
        while time.monotonic() < deadline and p.poll() is None:  # wait for the hand-over, then starve the SITL
            if log.exists() and "phase run:" in log.read_text():
                break
            time.sleep(0.05)
        pid = _sitl_pid(p.pid)
        assert pid is not None and p.poll() is None
        for _ in range(3):  # 0.3 s stopped (under bridge.link_loss_s: no link loss), 0.3 s running
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(pid, signal.SIGCONT)
            stops += 1
            time.sleep(0.3)
        stdout, stderr = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    assert p.returncode == 0, stderr[-3000:]
    assert stops == 3
    s = json.loads((out / "summary.json").read_text())
    assert s["timing_degraded"] is True and "TIMING DEGRADED" in stdout
    for i in range(1, n + 1):
        bs = json.loads((out / f"bridge{i}" / "summary.json").read_text())
        phases = [x["phase"] for x in bs["flight_phases"]["timeline"]]
        assert "run" in phases and phases[phases.index("run") + 1] == "land", phases
        # run_s of the vehicle's own (simulated) time: control time is counted in autopilot time_boot_ms
        assert abs(bs["time_in_offboard_s"] - RUN_S) <= 0.1, bs["time_in_offboard_s"]
        tl = bs["flight_phases"]["timeline"]
        run_wall = tl[phases.index("run") + 1]["t_s"] - tl[phases.index("run")]["t_s"]
        assert run_wall > RUN_S / 0.6 - 0.2, run_wall  # ... which took longer on the wall clock
        c = bs["autopilot_clock"]
        assert c["degraded"] and c["max_behind_s"] > 1.0 and c["rate"] < 0.7, c
        assert s["bridges_autopilot_clock_behind_s"][str(i)] == c["max_behind_s"]


def test_a_bridge_behind_the_autopilot_clock_marks_the_swarm_run(tmp_path):
    """score(): the SITL kept up, but a bridge saw the autopilot's clock fall 1.5 s behind -> degraded;
    lockstep bridges (no autopilot_clock) and a SITL without pacing leave it null."""
    from rdv_mav.swarm.cli import _degraded
    from rdv_mav.swarm.launcher import score
    from tests.conftest import paper

    for behind, want in ((1.5, True), (0.2, False), (None, None)):
        out = tmp_path / f"s{behind}"
        (out / "sitl").mkdir(parents=True)
        (out / "bridge1").mkdir()
        clock = "lockstep" if behind is None else "realtime"
        (out / "sitl" / "summary.json").write_text(json.dumps({"component": "sitl", "clock": clock,
                                                               "timing_degraded": None if behind is None else False}))  # fmt: skip
        ac = None if behind is None else {"max_behind_s": behind, "degraded": behind > 1.0}
        (out / "bridge1" / "summary.json").write_text(json.dumps({"component": "bridge", "autopilot_clock": ac}))
        s = score(paper(), out, {"children": {"sitl": 0, "bridge1": 0}, "ended": {}, "faults": []})
        assert s["timing_degraded"] is want, (behind, s["timing_degraded"])
        note = _degraded(s)
        assert ("TIMING DEGRADED" in note and "1.50 s behind" in note) if want else note == ""
