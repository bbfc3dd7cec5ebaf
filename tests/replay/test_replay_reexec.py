"""``rdv-mav replay --check``: a recorded bridge re-executes bit-exactly, and the check can fail."""

from __future__ import annotations

import json
import shutil

import pytest

from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.replay.reexec import reexecute, replay_bridge_log
from tests.bridge_harness import swarm


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "ls"
    # bridge 1 records in 64 kB segments (about 12 for this run): its replay runs across them
    swarm(out, "disturbances.enabled=true", duration=2.0, extra=("--bridge-set", "1:bridge.tlog_max_bytes=65536"))
    return out


def test_a_size_rotated_recording_is_a_chain_of_whole_tlogs(lockstep_run):
    from rdv_mav.mavlink.tlog import tlog_segments
    from rdv_mav.replay.reader import TlogReader

    segs = tlog_segments(lockstep_run / "bridge1" / "bridge.tlog")
    assert len(segs) >= 3 and [p.name for p in segs[:3]] == ["bridge.tlog", "bridge.0001.tlog", "bridge.0002.tlog"]
    assert all(p.stat().st_size <= 65536 for p in segs) and all(p.stat().st_size > 60000 for p in segs[:-1])
    s = json.loads((lockstep_run / "bridge1" / "summary.json").read_text())
    assert s["tlog_segments"] == len(segs)
    total = 0
    for p in segs:  # each segment alone is a sound tlog (a record is never split)
        r = TlogReader(p, follow_segments=False)
        total += sum(1 for _ in r)
        assert r.stats.truncated_tail_bytes == 0 and r.stats.garbage_bytes == 0 and r.stats.segments == 1
    whole = TlogReader(segs[0])
    assert sum(1 for _ in whole) == total == s["tlog_records"] and whole.stats.segments == len(segs)
    assert len(tlog_segments(lockstep_run / "bridge2" / "bridge.tlog")) == 1  # the others keep one file


def test_every_bridge_of_a_lockstep_run_replays_bit_exactly(lockstep_run, capsys):
    for i in range(1, 6):
        tl = lockstep_run / f"bridge{i}" / "bridge.tlog"
        assert replay_bridge_log(tl, check=True) == 0
        rep = json.loads((tl.parent / "replay" / "replay_summary.json").read_text())
        assert rep["ticks_compared"] >= 2 * 250 and rep["setpoints_compared"] == rep["ticks_compared"], rep
        assert rep["mismatches"] == 0 and rep["max_abs_diff"] == 0.0
        rows = (tl.parent / "replay" / "setpoints.csv").read_text().splitlines()
        assert len(rows) == rep["ticks"] + 1
    assert "bit-exact" in capsys.readouterr().out


def test_a_changed_gain_is_reported_as_a_mismatch(lockstep_run, tmp_path, capsys):
    d = tmp_path / "b1"
    shutil.copytree(lockstep_run / "bridge1", d)
    rc = json.loads((d / "run_config.json").read_text())
    rc["scenario"]["controller"]["b"] = rc["scenario"]["controller"]["b"] * 1.01
    (d / "run_config.json").write_text(json.dumps(rc))
    assert replay_bridge_log(d / "bridge.tlog", check=True) == 1
    rep = reexecute(d / "bridge.tlog")
    assert rep.mismatched_ticks > 0 and rep.max_abs_diff > 0 and rep.first_mismatch is not None
    assert "MISMATCH" in capsys.readouterr().out


def test_a_tampered_neighbour_message_is_a_mismatch_not_a_crash(lockstep_run, tmp_path):
    d = tmp_path / "b2"
    shutil.copytree(lockstep_run / "bridge2", d)
    data = bytearray((d / "bridge.tlog").read_bytes())
    # drop every 7th received RDV_NEIGHBOUR_STATE record from the log: the replay then uses other samples
    from rdv_mav.mavlink.tlog import iter_tlog

    out, k = bytearray(), 0
    for t, p in iter_tlog(d / "bridge.tlog"):
        if p[0] == 0xFD and msgid_v2(p) == 44100 and p[5] != 2:
            k += 1
            if k % 7 == 0:
                continue
        out += t.to_bytes(8, "big") + p
    assert len(out) < len(data)
    (d / "bridge.tlog").write_bytes(bytes(out))
    rep = reexecute(d / "bridge.tlog")
    assert rep.mismatched_ticks > 0


def test_missing_run_config_names_the_fix(lockstep_run, tmp_path, capsys):
    d = tmp_path / "b3"
    d.mkdir()
    shutil.copy(lockstep_run / "bridge3" / "bridge.tlog", d / "bridge.tlog")
    assert replay_bridge_log(d / "bridge.tlog", check=True) == 2
    assert "run_config.json" in capsys.readouterr().err
