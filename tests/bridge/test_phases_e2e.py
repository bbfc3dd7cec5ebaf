"""Flight phases end to end (bridge.phases, docs/phases.md): the real SITL and one bridge process per
vehicle over MAVLink UDP on 127.0.0.1, rate mode, every vehicle starting on the ground. Lockstep
where the assertion needs it (the hand-over tick); realtime where the run must go on without a
release (an arming refusal) or take a command from outside (rdv-mav land). Assertions are on
counts, orders, phases and SITL/autopilot clock stamps, never on wall-clock speed."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rdv_mav.mavlink.tlog import setpoints_and_armed
from tests.sitl_harness import ROOT, free_port_block

THREE = ROOT / "configs" / "three_rate.toml"
GROUND = ("sitl.start_on_ground=true", "bridge.phases.enabled=true", "bridge.phases.takeoff_alt_m=5.0",
          "bridge.phases.start_lead_s=3.0", "sitl.lockstep_release_s=0")  # fmt: skip
ARDU = ("sitl.autopilot=\"ardupilot\"",)


def _ports(n: int = 3) -> tuple[list[str], int]:
    b, o, g = free_port_block(2 * n + 2)  # the last two: the operator port and a wrong one
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + n}", f"bridge.phases.operator_port={o + 2 * n}"]  # fmt: skip
    return sets, o + 2 * n


def _swarm_cmd(out: Path, sets, clock: str, duration: float) -> list[str]:
    return [sys.executable, "-m", "rdv_mav", "swarm", str(THREE), "--clock", clock, "--duration", str(duration),
            "--out", str(out), "--no-plots", *[a for s in sets for a in ("--set", s)]]  # fmt: skip


def _bridge(out: Path, i: int) -> dict:
    return json.loads((out / f"bridge{i}" / "summary.json").read_text())


def _phases(s: dict) -> list[str]:
    return [p["phase"] for p in s["flight_phases"]["timeline"]]


def _keys(tmp_path: Path, sets: list[str]) -> Path:
    """A copy of the config with signing keys beside it (rdv-mav keygen): returns the config."""
    import shutil

    config = tmp_path / "three.toml"
    shutil.copy(THREE, config)
    sets.append('bridge.signing_key_dir="keys"')
    assert subprocess.run([sys.executable, "-m", "rdv_mav", "keygen", str(config), "--set", sets[-1]], cwd=ROOT,
                          capture_output=True, timeout=60).returncode == 0  # fmt: skip
    return config


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot", "px4-signed"])
def test_from_the_ground_take_off_hand_over_together_run_and_land(tmp_path, autopilot):
    """``px4-signed``: with signing keys, RDV_PHASE goes signed through the SITL's radio."""
    out = tmp_path / autopilot
    sets, _ = _ports()
    sets += [*GROUND, "bridge.phases.run_s=12", "bridge.phases.at_end=\"land\"", *(ARDU if autopilot == "ardupilot" else ())]
    cmd = _swarm_cmd(out, sets, "lockstep", 40.0)
    if autopilot == "px4-signed":
        config = _keys(tmp_path, sets)
        cmd = _swarm_cmd(out, sets, "lockstep", 40.0)
        cmd[cmd.index(str(THREE))] = str(config)
    swarm = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:  # --duration is an upper bound: the run is over once every vehicle has landed
        assert _wait_for([out / f"bridge{i}.log" for i in (1, 2, 3)], "phase landed:", 240, swarm), _tails(out)
    finally:
        _stop(swarm, out)
    sitl = json.loads((out / "sitl" / "summary.json").read_text())
    first_ticks, starts = set(), set()
    for i in (1, 2, 3):
        s = _bridge(out, i)
        fp = s["flight_phases"]
        want = ["health", "arm", "takeoff", "wait_start", "run", "land", "landed"]
        if autopilot == "ardupilot":
            want.insert(1, "mode")
        assert _phases(s) == want, (i, fp["timeline"])
        assert s["phase"] == "flight" and s["flight_phase"] == "landed", (s["phase"], s.get("flight_phase"))
        assert fp["failure"] is None and fp["confirmed_mask"] == 7 and fp["link"]["dropped"]["signature"] == 0, fp["link"]
        # (a "future" drop is possible before the release: the SITL's clock reaches each bridge at its own wall moment)
        assert fp["link"]["dropped"]["wrong_sender"] == fp["link"]["dropped"]["bounds"] == 0, fp["link"]
        assert ("signing" in fp["link"]) == (autopilot == "px4-signed") and fp["link"]["accepted"] > 0, fp["link"]
        starts.add(fp["start_s"])
        # the hand-over is noticed on the pre-release (wall-paced) telemetry: within a few ms of the start
        assert 0.0 <= fp["handover_s"] - fp["start_s"] < 0.1, fp
        sent = setpoints_and_armed(out / f"bridge{i}" / "bridge.tlog", sitl["vehicles"][i - 1]["system_id"])
        assert sent and all(armed for _, armed in sent), "a setpoint went to a disarmed vehicle"
        control = sorted({t for t, _ in sent if t > 0})  # stamp 0: the hover stream before the release
        first_ticks.add(control[0])
        # its own control time: the ticks it sent a control setpoint in (4 ms at 250 Hz), within two ticks
        assert abs(s["time_in_offboard_s"] - len(control) * 0.004) <= 0.008, (s["time_in_offboard_s"], len(control))
        assert abs(s["time_in_offboard_s"] - 12.0) < 0.1, s["time_in_offboard_s"]
        v = sitl["vehicles"][i - 1]
        assert not v["armed"], v
    assert len(first_ticks) == 1, first_ticks  # every vehicle's first control setpoint at the same tick
    assert len(starts) == 1, starts  # one agreed start time
    # take-off to the configured altitude: at the release (the hand-over) every vehicle hovers ~5 m up
    rows = (out / "sitl" / "ground_truth.csv").read_text().splitlines()
    head = rows[0].split(",")
    zi, ti = head.index("z_m"), head.index("t_s")
    z0 = [float(r.split(",")[zi]) for r in rows[1:4] if float(r.split(",")[ti]) == 0.0]
    assert len(z0) == 3 and all(-5.5 < z < -4.5 for z in z0), z0


def test_an_arming_refusal_ends_failed_with_the_reason_and_the_others_land(tmp_path):
    out = tmp_path / "refusal"
    sets, _ = _ports()
    sets += [*GROUND, "bridge.max_arm_attempts=3", "bridge.phases.agree_timeout_s=6", "bridge.phases.on_timeout=\"land\"",
             'sitl.faults=[{vehicle = 2, text = "Preflight Fail: baro stale"}]']  # fmt: skip
    swarm = subprocess.Popen(_swarm_cmd(out, sets, "realtime", 60.0), cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:  # the outcome is decided once 2 has failed and 1 and 3 have landed: stop the run there
        assert _wait_for([out / "bridge2.log"], "phase failed:", 50, swarm), _tails(out)
        assert _wait_for([out / "bridge1.log", out / "bridge3.log"], "phase landed:", 50, swarm), _tails(out)
    finally:
        _stop(swarm, out)
    s2 = _bridge(out, 2)
    assert s2["phase"] == "failed" and s2["flight_phases"]["phase"] == "failed", s2["flight_phases"]
    assert s2["counters"]["arm_refusals"] == 3 and "baro stale" in s2["failure"], (s2["counters"], s2["failure"])
    events = [e["event"] for e in s2["mode_events"]]
    assert sum("arming refused" in e and "baro stale" in e for e in events) == 3, events
    sitl = json.loads((out / "sitl" / "summary.json").read_text())
    assert sitl["vehicles"][1]["arming_refusals"] == 3 if "arming_refusals" in sitl["vehicles"][1] else True
    for i in (1, 3):
        s = _bridge(out, i)
        assert _phases(s) == ["health", "arm", "takeoff", "wait_start", "land", "landed"], s["flight_phases"]["timeline"]
        assert "not ready: [2]" in s["flight_phases"]["timeline"][-2]["why"]
        assert s["time_in_offboard_s"] == 0.0 and s["counters"]["ticks"] == 0  # never handed over
        sent = setpoints_and_armed(out / f"bridge{i}" / "bridge.tlog", sitl["vehicles"][i - 1]["system_id"])
        assert all(armed for _, armed in sent)


def _wait_for(paths, text, timeout, proc: subprocess.Popen | None = None):
    """Every file in ``paths`` holds ``text``: True; False after ``timeout`` or once ``proc`` has exited."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if all(p.exists() and text in p.read_text() for p in paths):
            return True
        if proc is not None and proc.poll() is not None:
            return all(p.exists() and text in p.read_text() for p in paths)
        time.sleep(0.2)
    return False


def _tails(out: Path) -> list[str]:
    return [p.read_text()[-800:] for p in sorted(out.glob("bridge*.log"))]


def _stop(swarm: subprocess.Popen, out: Path) -> None:
    """SIGTERM ``rdv-mav swarm`` once the outcome is in (rather than idling to --duration): it must
    exit 130 naming the signal as the only reason it stopped early (a child that crashed, or a run
    that ended by itself, fails the test) and every process must have written its summary (none
    missing or partial)."""
    try:
        assert swarm.poll() is None, "the swarm ended before the outcome was in"
        swarm.send_signal(signal.SIGTERM)
        _, err = swarm.communicate(timeout=60)
        assert swarm.returncode == 130 and "stopped early: signal SIGTERM\n" in err, (swarm.returncode, err[-3000:])
        s = json.loads((out / "summary.json").read_text())
        assert "partial" not in s and "max_pairwise_distance_m" in s, {k: s.get(k) for k in ("partial", "missing_summaries")}
    finally:
        if swarm.poll() is None:
            swarm.kill()
            swarm.wait(30)
        swarm.stdout.close()
        swarm.stderr.close()


@pytest.mark.parametrize("signed", [False, True])
def test_rdv_mav_land_lands_a_running_swarm_only_from_the_operator(tmp_path, signed):
    """Not signed: a request from another address is dropped. Signed (keys configured): an unsigned
    request from the operator's own address is dropped, the signed one lands every vehicle."""
    out = tmp_path / "land"
    config = THREE
    sets, op_port = _ports()
    sets += [*GROUND]
    if signed:
        config = _keys(tmp_path, sets)
    cmd = _swarm_cmd(out, sets, "realtime", 90.0)  # an upper bound: stopped once every vehicle has landed
    cmd[cmd.index(str(THREE))] = str(config)
    swarm = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        logs = [out / f"bridge{i}.log" for i in (1, 2, 3)]
        assert _wait_for(logs, "phase run:", 40, swarm), [p.read_text()[-800:] for p in logs if p.exists()]
        run_id = (out / "run_id").read_text().strip()  # rdv-mav swarm's id of this run (a land of another is dropped)
        land = [sys.executable, "-m", "rdv_mav", "land", str(config), "--run-id", run_id,
                *[a for s in sets for a in ("--set", s)]]  # fmt: skip
        if signed:  # the operator's address, no signature
            wrong = [*land, "--set", 'bridge.signing_key_dir=""']
        else:
            wrong = [*land, "--set", f"bridge.phases.operator_port={op_port + 1}"]
        r = subprocess.run(wrong, cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert r.returncode == 0, r.stderr
        time.sleep(1.0)
        assert not any("land-all request" in p.read_text() for p in logs)  # dropped
        r = subprocess.run(land, cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert r.returncode == 0 and "sent to 3 bridges" in r.stdout, (r.stdout, r.stderr)
        assert ("(signed)" in r.stdout) == signed, r.stdout
        assert _wait_for(logs, "phase landed:", 40, swarm), [p.read_text()[-800:] for p in logs]
    finally:
        _stop(swarm, out)  # every vehicle has landed: the rest of --duration would be idle
    sitl = json.loads((out / "sitl" / "summary.json").read_text())
    for i in (1, 2, 3):
        s = _bridge(out, i)
        tl = s["flight_phases"]["timeline"]
        assert [p["phase"] for p in tl][-3:] == ["run", "land", "landed"], tl
        assert "land-all request 1 from the operator" in tl[-2]["why"], tl
        assert s["flight_phases"]["link"]["land_requests"].get("operator") == 1, s["flight_phases"]["link"]
        dropped = s["flight_phases"]["link"]["dropped"]
        assert dropped["signature" if signed else "wrong_source"] >= 1, dropped
        assert not sitl["vehicles"][i - 1]["armed"]
        sent = setpoints_and_armed(out / f"bridge{i}" / "bridge.tlog", sitl["vehicles"][i - 1]["system_id"])
        assert all(armed for _, armed in sent)
