"""Timing and dropout integration tests: the whole swarm (SITL + 5 bridge processes) over UDP on
127.0.0.1, lockstep where the assertion needs determinism. Scenarios are the paper's, noise-free
at 100 Hz control so that a run to rendezvous fits the CI budget (about 30 s wall each)."""

from __future__ import annotations

import json

from tests.test_bridge_e2e import swarm

FAST = ("disturbances.enabled=false", "controller.control_rate_hz=100")


def test_a_bridge_killed_and_restarted_mid_run_rejoins(tmp_path):
    out = tmp_path / "kill"
    s = swarm(out, *FAST, duration=110.0, timeout=400, extra=("--kill-bridge", "3@20:2"))
    assert s["exit_codes"]["bridge3"] == -9 and s["exit_codes"]["bridge3-restart1"] == 0, s["exit_codes"]
    assert [f.get("killed") or f.get("restarted") for f in s["faults"]] == ["bridge3", "bridge3-restart1"]
    assert s["bridges"]["3-restart1"]["phase"] == "run" and s["bridges"]["3-restart1"]["time_in_offboard_s"] > 50
    v3 = json.loads((out / "sitl" / "summary.json").read_text())["vehicles"][2]
    modes = [m["mode"] for m in v3["mode_changes"]]
    assert modes[0] == "OFFBOARD" and "HOLD" in modes and modes[-1] == "OFFBOARD", modes  # failsafe, then back
    for j in ("2", "4"):  # its neighbours saw it go, and come back with a fresh sequence
        nb = json.loads((out / f"bridge{j}" / "summary.json").read_text())["neighbours"]["3"]
        assert nb["sender_restarts"] == 1 and nb["faded_out_ticks"] > 100 and nb["out_of_order"] == 0, nb
    assert s["max_pairwise_distance_m"] < 0.5, s["max_pairwise_distance_m"]
