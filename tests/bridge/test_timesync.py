"""TIMESYNC clock-offset estimation (rdv_mav/bridge/timesync.py, decision D29): pure logic with
simulated clocks, then the bridge against the real SITL over UDP. The estimate must be exact when
both legs take equally long, must come from the least-queued sample, and must ignore answers to
requests the bridge never sent."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from random import Random

import pytest

from rdv_mav.bridge.timesync import TimeSync
from rdv_mav.mavlink.tlog import iter_tlog
from tests.sitl_harness import ROOT, free_port_block

OFFSET_NS = -1_765_000_000_123_456_789  # autopilot time minus bridge time (a clock since boot vs Unix time)


def _exchange(ts: TimeSync, t_ns: int, up_ns: int, down_ns: int) -> bool:
    """One request at bridge time ``t_ns``: ``up_ns`` to the autopilot, ``down_ns`` back."""
    ts1 = ts.request(t_ns)
    tc1 = t_ns + up_ns + OFFSET_NS  # the autopilot's clock when it answers
    return ts.reply(tc1, ts1, t_ns + up_ns + down_ns)


def test_symmetric_legs_give_the_exact_offset():
    ts = TimeSync()
    assert ts.offset_ns is None and ts.summary()["offset_s"] is None
    for k in range(5):
        assert _exchange(ts, 10**9 * k, 300_000 + 2 * k, 300_000 + 2 * k)
    assert ts.offset_ns == OFFSET_NS
    s = ts.summary()
    assert s["replies"] == s["requests"] == 5 and s["unmatched"] == 0
    assert abs(s["rtt_ms"]["min"] - 0.6) < 1e-9


def test_the_least_queued_sample_wins_and_its_error_is_half_the_asymmetry():
    """Queueing only ever lengthens a leg: samples with one long leg are off by half the extra
    delay; the estimate takes the shortest round trip, whose error is bounded by half of it."""
    rnd = Random(7)
    ts = TimeSync(window=32)
    for k in range(32):
        up = 200_000 + (rnd.randrange(20_000_000) if rnd.random() < 0.8 else 0)
        down = 200_000 + (rnd.randrange(20_000_000) if rnd.random() < 0.8 else 0)
        _exchange(ts, 10**9 * k, up, down)
    rtt, best = min(ts.samples)
    assert ts.offset_ns == best
    assert abs(ts.offset_ns - OFFSET_NS) <= rtt // 2
    # a sample with a 20 ms queue on the way back only: off by 10 ms, never chosen over the rest
    worst = TimeSync()
    _exchange(worst, 0, 200_000, 20_200_000)
    assert abs(worst.offset_ns - OFFSET_NS + 10_000_000) <= 1
    _exchange(worst, 10**9, 200_000, 200_000)
    assert worst.offset_ns == OFFSET_NS


def test_answers_to_requests_never_sent_are_counted_and_ignored():
    ts = TimeSync()
    _exchange(ts, 0, 100_000, 100_000)
    assert not ts.reply(5 * 10**18, 123, 10**9)  # a ts1 we never sent (another client's, or forged)
    assert not ts.reply(5 * 10**18, 0, 10**9)  # the same request answered twice: a replay
    ts1 = ts.request(2 * 10**9)
    assert not ts.reply(0, ts1, ts1 - 1)  # an answer "before" its request
    assert ts.offset_ns == OFFSET_NS and ts.unmatched == 3 and ts.replies == 1


def test_old_samples_leave_the_window():
    """The estimate follows the last ``window`` samples, so a clock that steps (an autopilot
    reboot) is followed once the old best sample has aged out."""
    ts = TimeSync(window=4)
    for k in range(4):
        _exchange(ts, 10**9 * k, 100_000, 100_000)
    for k in range(4, 8):
        ts1 = ts.request(10**9 * k)
        ts.reply(10**9 * k + 300_000 + OFFSET_NS + 5 * 10**9, ts1, 10**9 * k + 600_000)  # stepped 5 s
    assert ts.offset_ns == OFFSET_NS + 5 * 10**9


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_realtime_bridges_measure_the_sitl_clock(tmp_path, autopilot):
    """Three realtime bridges against the real SITL over UDP on 127.0.0.1: each gets TIMESYNC
    answers to its own requests only, and its estimate is the SITL's clock (simulated time since
    ``boot_unix_s``) against Unix time: -boot_unix_s within half the round trip plus the SITL's lag
    behind the wall clock (bounded here by 0.5 s, far below a sign, unit or epoch error)."""
    b, o, g = free_port_block(8)
    out = tmp_path / "run"
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + 4}", f'sitl.autopilot="{autopilot}"']  # fmt: skip
    cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(ROOT / "configs" / "three_rate.toml"), "--clock", "realtime",
           "--duration", "6", "--quiet", "--no-plots", "--out", str(out), *[a for s in sets for a in ("--set", s)]]  # fmt: skip
    t0 = time.time()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    boot = json.loads((out / "sitl" / "summary.json").read_text())["boot_unix_s"]
    assert t0 <= boot <= time.time()
    for i in (1, 2, 3):
        ts = json.loads((out / f"bridge{i}" / "summary.json").read_text())["timesync"]
        assert ts["replies"] >= 5 and ts["unmatched"] == 0 and ts["replies"] <= ts["requests"], ts
        assert abs(ts["offset_s"] + boot) <= ts["rtt_ms"]["max"] * 1e-3 / 2 + 0.5, (ts, boot)
        if autopilot == "px4":  # PX4 asks too (its TIMESYNC stream): the bridge answers with its own clock
            answers = [(int.from_bytes(f[10:18], "little", signed=True), t) for t, f in iter_tlog(out / f"bridge{i}" / "bridge.tlog")
                       if f[0] == 0xFD and f[6] == 191 and f[7] == 111 and f[8] == f[9] == 0]  # fmt: skip
            answers = [(tc1, t) for tc1, t in answers if tc1 != 0]
            assert answers and all(abs(tc1 * 1e-3 - t) < 1e6 for tc1, t in answers), answers[:3]  # tc1 in Unix ns
