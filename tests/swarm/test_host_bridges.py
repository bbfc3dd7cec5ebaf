"""``rdv-mav swarm --host-bridges`` (D190): the lockstep bridges as separate endpoints in a few
processes send and receive exactly what they send in their own processes.

Real processes, real UDP on 127.0.0.1, the real SITL; lockstep, so nothing depends on speed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rdv_mav.bridge.host import parse_vehicles
from rdv_mav.swarm.launcher import host_groups
from tests.sitl_harness import ROOT, free_port_block

sys.path.insert(0, str(ROOT / "tools"))
from record_golden import stream_digests  # noqa: E402

GOLDEN = json.loads((ROOT / "tests" / "golden" / "swarm_streams.json").read_text())


def _swarm(out: Path, *extra: str, duration: float | None = None, sets: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    case = GOLDEN["case"]
    n = len(GOLDEN["bridges"])
    b, o, g = free_port_block(2 * n)
    allsets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
               f"bridge.neighbour_port_base={o + n}", *case["sets"], *sets]  # fmt: skip
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(ROOT / case["config"]), "--clock", case["clock"],
           "--duration", str(duration or case["duration"]), "--out", str(out), "--quiet",
           *[a for s in allsets for a in ("--set", s)], *extra]  # fmt: skip
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def _digests(out: Path) -> dict[str, dict]:
    got = {}
    for i in GOLDEN["bridges"]:
        sysid = json.loads((out / f"bridge{i}" / "summary.json").read_text())["system_id"]
        got[i] = stream_digests(out / f"bridge{i}" / "bridge.tlog", sysid)
    return got


def test_hosted_bridges_send_the_same_bytes_as_bridge_processes(tmp_path):
    own, hosted = tmp_path / "own", tmp_path / "hosted"
    p = _swarm(own)
    assert p.returncode == 0, p.stderr[-3000:]
    p = _swarm(hosted, "--host-bridges", "2")
    assert p.returncode == 0, p.stderr[-3000:]
    a, h = _digests(own), _digests(hosted)
    for i in GOLDEN["bridges"]:
        assert h[i] == a[i], f"bridge {i}: hosted {h[i]} != own process {a[i]}"
        assert h[i] == GOLDEN["bridges"][i]  # and both are the golden run's bytes
    s = json.loads((hosted / "summary.json").read_text())
    assert set(s["exit_codes"]) == {"sitl", "host1", "host2"} and set(s["exit_codes"].values()) == {0}
    assert s["deterministic"] is True and not s.get("partial")
    assert sorted(s["bridges"]) == sorted(GOLDEN["bridges"])
    for i in GOLDEN["bridges"]:  # each bridge its own endpoint, summary and log
        bs = json.loads((hosted / f"bridge{i}" / "summary.json").read_text())
        assert bs["counters"]["ticks"] == json.loads((own / f"bridge{i}" / "summary.json").read_text())["counters"]["ticks"]
        lines = (hosted / f"bridge{i}.log").read_text().splitlines()
        assert lines and all(ln.startswith(f"[bridge {i}] ") for ln in lines), lines[:3]
        assert any("(hosted)" in ln for ln in lines) and any(ln.startswith(f"[bridge {i}] stopped:") for ln in lines)
        assert (hosted / f"bridge{i}" / "run_config.json").exists()


def test_host_bridges_is_lockstep_only_and_refuses_kill_bridge(tmp_path):
    p = _swarm(tmp_path / "rt", "--host-bridges", "--clock", "realtime")
    assert p.returncode == 2 and "--host-bridges needs --clock lockstep" in p.stderr
    p = _swarm(tmp_path / "k", "--host-bridges", "--kill-bridge", "2@0.5")
    assert p.returncode == 2 and "--kill-bridge" in p.stderr
    assert not (tmp_path / "rt" / "sitl").exists() and not (tmp_path / "k" / "sitl").exists()


def test_a_hosted_bridge_refuses_realtime():
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "bridge", str(ROOT / "configs" / "paper_table1.toml"),
                        "--vehicles", "1,2", "--out", "x"], cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2 and "--vehicles needs --clock lockstep" in p.stderr
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "bridge", str(ROOT / "configs" / "paper_table1.toml"),
                        "--vehicles", "1,2", "--clock", "lockstep", "--out", "x", "--vehicle-set", "3:bridge.retry_s=2"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2 and "--vehicle-set '3:bridge.retry_s=2'" in p.stderr and not (ROOT / "x").exists()


def test_host_groups_and_vehicle_lists():
    assert host_groups(5, 2) == [[0, 1, 2], [3, 4]]
    assert host_groups(5, 1) == [[0, 1, 2, 3, 4]]
    assert host_groups(3, 8) == [[0], [1], [2]]
    assert sum(host_groups(20, 3), []) == list(range(20))
    assert parse_vehicles("1,3,5", 5) == [1, 3, 5]
    for bad in ("", "1,1", "0", "6", "a"):
        with pytest.raises(ValueError, match="--vehicles"):
            parse_vehicles(bad, 5)
