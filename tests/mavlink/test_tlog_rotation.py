"""Size-rotated tlogs (``bridge.tlog_max_bytes``): whole records per segment, a chain that reads as
one log, stale segments never mistaken for this run's, and a SIGKILL that can only cut the newest
segment. The replay across segments is checked bit-exactly in tests/replay/test_replay_reexec.py."""

from __future__ import annotations

import json
import time

import pytest
from pymavlink import mavutil

from rdv_mav.config import ConfigError
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.tlog import MIN_SEGMENT_BYTES, TlogWriter, iter_tlog, segment_path, tlog_segments
from rdv_mav.replay.reader import TlogReader
from tests.bridge_harness import bridge
from tests.sitl_harness import sitl


def _frames(n: int) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    mav.robust_parsing = True
    out = []
    for k in range(n):  # two sizes, so that segment boundaries fall at different offsets
        m = mav.heartbeat_encode(18, 8, 0, k, 4) if k % 3 else mav.statustext_encode(6, b"x" * (k % 40 + 1))
        out.append(m.pack(mav))
    return out


def test_writer_cuts_between_records_and_the_chain_reads_as_the_whole(tmp_path):
    frames = _frames(6000)
    one = TlogWriter(tmp_path / "one" / "b.tlog")
    rot = TlogWriter(tmp_path / "rot" / "b.tlog", max_bytes=MIN_SEGMENT_BYTES)
    for k, f in enumerate(frames):
        one.write(1_700_000_000_000_000 + k, f)
        rot.write(1_700_000_000_000_000 + k, f)
    one.close()
    rot.close()
    segs = tlog_segments(tmp_path / "rot" / "b.tlog")
    assert rot.segments == len(segs) >= 3
    assert segs[1] == segment_path(segs[0], 1) == tmp_path / "rot" / "b.0001.tlog"
    sizes = [p.stat().st_size for p in segs]
    assert all(s <= MIN_SEGMENT_BYTES for s in sizes) and sum(sizes) == (tmp_path / "one" / "b.tlog").stat().st_size
    assert all(s > MIN_SEGMENT_BYTES - 80 for s in sizes[:-1])  # full up to the last record that fits
    assert b"".join(p.read_bytes() for p in segs) == (tmp_path / "one" / "b.tlog").read_bytes()
    assert list(iter_tlog(segs[0])) == list(iter_tlog(tmp_path / "one" / "b.tlog"))
    n = 0
    for p in segs:  # each segment alone: pymavlink reads it to the end without a bad frame
        m = mavutil.mavlink_connection(str(p), dialect="common")
        while (msg := m.recv_match()) is not None:
            assert msg.get_type() != "BAD_DATA"
            n += 1
        m.close()
    assert n == len(frames)
    r = TlogReader(segs[0])
    assert [x.frame for x in r] == frames and r.stats.segments == len(segs)
    assert r.stats.file_bytes == sum(sizes)
    assert [x.frame for x in TlogReader(segs[1])] != frames  # a numbered segment reads alone


def test_follow_on_segments_of_an_earlier_run_are_removed_at_the_start(tmp_path):
    stale = [tmp_path / "b.tlog", tmp_path / "b.0001.tlog", tmp_path / "b.0002.tlog"]
    for p in stale:
        p.write_bytes(b"stale")
    w = TlogWriter(tmp_path / "b.tlog", max_bytes=MIN_SEGMENT_BYTES)
    w.write(1, _frames(1)[0])
    w.close()
    assert tlog_segments(tmp_path / "b.tlog") == [tmp_path / "b.tlog"]
    assert not stale[1].exists() and not stale[2].exists()


def test_a_segment_size_below_the_minimum_is_refused():
    with pytest.raises(ValueError, match="must be 0"):
        TlogWriter("/tmp/never.tlog", max_bytes=1000)
    from rdv_mav.bridge.config import parse_bridge
    from rdv_mav.scenarios.load import load_scenario

    with pytest.raises(ConfigError, match=r"bridge\.tlog_max_bytes = 1000.*at least 65536"):
        parse_bridge(load_scenario("configs/three_rate.toml", overrides=["bridge.tlog_max_bytes=1000"]))


def test_a_sigkilled_bridge_leaves_whole_segments_and_only_the_newest_cut(tmp_path):
    """Realtime bridge recording in 64 kB segments, SIGKILLed while flying: every closed segment is
    whole (rotation closes it before the next opens), the chain reads without garbage, and only the
    last segment may end inside a record."""
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        with bridge(tmp_path, sp, "bridge.tlog_max_bytes=65536") as (b, until, lines, out):
            assert until("OFFBOARD accepted"), "".join(lines)
            segs = []
            deadline = time.monotonic() + 60  # a few segments: ~0.5 s each at 250 Hz
            while len(segs) < 4 and time.monotonic() < deadline:
                time.sleep(0.2)
                segs = tlog_segments(out / "bridge.tlog")
            b.kill()
            b.wait(10)
    segs = tlog_segments(out / "bridge.tlog")
    assert len(segs) >= 4, [p.name for p in segs]
    for p in segs[:-1]:
        r = TlogReader(p, follow_segments=False)
        recs = list(r)
        assert recs and r.stats.truncated_tail_bytes == 0 and r.stats.garbage_bytes == 0, (p.name, r.stats)
        assert p.stat().st_size <= 65536
    whole = TlogReader(segs[0])
    ticks = sum(1 for x in whole if x.msgid == 44101)
    assert ticks > 0 and whole.stats.garbage_bytes == 0 and whole.stats.segments == len(segs)
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True
