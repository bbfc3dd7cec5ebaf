"""Standard clients nobody here wrote, installed from PyPI, against the real SITL:
MAVSDK-Python (native libmavsdk) as an offboard client, MAVProxy as a ground station."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.sitl_harness import ROOT, sitl

CLIENTS = ROOT / "tests" / "clients"


def _json_line(p: subprocess.CompletedProcess) -> dict:
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no JSON result; rc={p.returncode}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr[-3000:]}"
    return json.loads(lines[-1])


def test_mavsdk_discovers_reads_arms_and_flies_rate_offboard(tmp_path):
    pytest.importorskip("mavsdk", reason="pip install 'rdv-mav[test]' installs mavsdk")
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        p = subprocess.run(
            [sys.executable, str(CLIENTS / "mavsdk_client.py"), "--port", str(sp.offboard + 2), "--hold-s", "4",
             "--thrust", "0.49", "--timeout-s", "60"],
            capture_output=True, text=True, timeout=90, cwd=tmp_path,
        )  # fmt: skip
        r = _json_line(p)
        assert p.returncode == 0, r
        assert r["discovered"] and r["system_id"] == 3
        assert r["position"]["latitude_deg"] == pytest.approx(43.6629, abs=1e-4)
        assert r["attitude"] and not r["armed_before"] and r["armed_after_arm"]
        assert r["flight_mode_before"] == "HOLD" and r["flight_mode_in_offboard"] == "OFFBOARD"
        assert set(r["flight_modes_during_hold"]) == {"OFFBOARD"}
        assert r["offboard_held_s"] >= 4.0 and not r["errors"]
    s = sp.summary()["vehicles"][2]
    assert s["counters"]["setpoints_accepted"] >= 60  # MAVSDK streams ~20 Hz
    assert s["released_at_s"] is not None and s["dropped_total"] == 0
    assert any(mc["mode"] == "OFFBOARD" and mc["why"] == "commanded" for mc in s["mode_changes"])


def test_mavproxy_sees_all_vehicles_decodes_mode_and_arms(tmp_path):
    pytest.importorskip("MAVProxy", reason="pip install 'rdv-mav[test]' installs MAVProxy")
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        p = subprocess.run(
            [sys.executable, str(CLIENTS / "mavproxy_client.py"), "--port", str(sp.gcs), "--arm-sysid", "2",
             "--expect-vehicles", "5", "--timeout-s", "60"],
            capture_output=True, text=True, timeout=90, cwd=tmp_path,
        )  # fmt: skip
        r = _json_line(p)
        assert p.returncode == 0, r
        assert sorted(r["vehicles_seen"]) == [1, 2, 3, 4, 5]
        assert r["mode_seen"]["2"] == "LOITER"  # PX4 AUTO.LOITER, what MAVProxy calls HOLD
        assert r["armed"] is True
    s = sp.summary()["vehicles"]
    assert s[1]["armed"] is True and all(not v["armed"] for k, v in enumerate(s) if k != 1)
