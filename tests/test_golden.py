"""Golden logs (tests/golden/, recorded by tools/record_golden.py before the bridge/SITL redesign):
behaviour kept, and shown kept, at every commit.

- Each recorded bridge (lockstep paper swarm, lockstep ArduPilot personality, realtime mission with
  flight phases, signed lockstep swarm) re-executes bit-exactly through today's bridge code
  (``rdv-mav replay --check``): same samples in, same measurement, controller, guard and thrust
  normalisation, same float32 setpoints out, for every tick the bridge recorded.
- The lockstep paper swarm run again today sends, from every bridge, the same setpoint and
  neighbour-state bytes as the golden run (SHA-256 over every frame after the release).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rdv_mav.replay.reexec import reexecute
from tests.sitl_harness import ROOT, free_port_block

GOLDEN = ROOT / "tests" / "golden"
CASES = sorted(p.name for p in GOLDEN.iterdir() if (p / "case.json").exists())
sys.path.insert(0, str(ROOT / "tools"))
from record_golden import stream_digests  # noqa: E402


def test_the_four_golden_recordings_are_here():
    assert CASES == ["ardupilot_lockstep", "mission_realtime", "paper_lockstep", "signed_lockstep"]


def _copy(case: str, tmp_path: Path) -> Path:
    """The recording in a scratch folder, its run config's scenario source made absolute (the signed
    case's keys are found beside it)."""
    d = tmp_path / case
    shutil.copytree(GOLDEN / case, d)
    rc = json.loads((d / "run_config.json").read_text())
    src = ROOT / rc["source"]
    if src.parent == GOLDEN / case:  # the signed case's scenario and keys: use the copies
        src = d / src.name
        for key in (d / "keys").iterdir():  # git keeps no 0600: the key reader refuses keys others can read
            key.chmod(0o600)
    rc["source"] = str(src)
    (d / "run_config.json").write_text(json.dumps(rc))
    return d


@pytest.mark.parametrize("case", CASES)
def test_golden_recording_re_executes_bit_exactly(case, tmp_path):
    d = _copy(case, tmp_path)
    meta = json.loads((d / "case.json").read_text())
    rep = reexecute(d / "bridge.tlog")
    assert rep.ticks == meta["ticks"] and rep.ticks_compared == rep.ticks, rep.as_dict()
    assert rep.setpoints_compared == rep.ticks, rep.as_dict()  # every golden tick sent its setpoint
    assert rep.mismatches == 0 and rep.max_abs_diff == 0.0, (rep.first_mismatch, rep.mismatch_fields)


def test_a_golden_recording_with_a_changed_gain_fails_the_check(tmp_path):
    """The check above can fail: the same log with the consensus gain 0.1 % off mismatches."""
    d = _copy("ardupilot_lockstep", tmp_path)
    rc = json.loads((d / "run_config.json").read_text())
    rc["scenario"]["controller"]["b"] = rc["scenario"]["controller"]["b"] * 1.001
    (d / "run_config.json").write_text(json.dumps(rc))
    rep = reexecute(d / "bridge.tlog")
    assert rep.mismatched_ticks > 0 and rep.first_mismatch is not None


def test_the_lockstep_paper_swarm_sends_the_golden_bytes(tmp_path):
    doc = json.loads((GOLDEN / "swarm_streams.json").read_text())
    case = doc["case"]
    n = len(doc["bridges"])
    b, o, g = free_port_block(2 * n)
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + n}", *case["sets"]]  # fmt: skip
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "rdv_mav", "swarm", str(ROOT / case["config"]), "--clock", case["clock"],
                        "--duration", str(case["duration"]), "--out", str(out), "--quiet", "--no-plots",
                        *[a for s in sets for a in ("--set", s)]], cwd=ROOT, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    for i, want in doc["bridges"].items():
        sysid = json.loads((out / f"bridge{i}" / "summary.json").read_text())["system_id"]
        got = stream_digests(out / f"bridge{i}" / "bridge.tlog", sysid)
        assert got == want, f"bridge {i}: {got} != golden {want}"
        assert want["setpoints"]["frames"] >= 250 * case["duration"]
