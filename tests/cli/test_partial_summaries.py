"""A SITL or a bridge killed with SIGKILL (no handler runs) still leaves a summary.json, marked
partial; a normal stop replaces it with the complete one (docs/outputs.md)."""

from __future__ import annotations

import json
import signal
import time

from tests.sitl_harness import sitl


def test_a_killed_sitl_leaves_a_marked_partial_summary(tmp_path):
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        time.sleep(1.0)
        sp.proc.send_signal(signal.SIGKILL)
        sp.proc.wait(10)
        s = json.loads((sp.out / "summary.json").read_text())
    assert s["partial"] is True and s["component"] == "sitl" and len(s["vehicles"]) == 5, s
    assert s["sim_time_s"] > 0.0 and s["release_time_s"] is None


def test_a_stopped_sitl_replaces_it_with_the_complete_summary(tmp_path):
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        time.sleep(1.0)
        sp.stop()
        s = sp.summary()
    assert "partial" not in s and s["exit_reason"] and s["vehicles"][0]["counters"]
