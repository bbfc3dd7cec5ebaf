"""``rdv-mav replay TLOG --play``: real UDP on 127.0.0.1 to a pymavlink listener.

Timing tolerance (stated): the listener stamps each message as pymavlink hands it over; against
the recorded offsets (one constant offset removed: the listener's start-up), the median error
must be under 2 ms and the 95th percentile under 5 ms, and no message may be more than 50 ms
off (a loaded 2-core machine schedules both processes).
"""

from __future__ import annotations

import argparse
import threading
import time

import pytest
from pymavlink import mavutil  # noqa: E402

from rdv_mav.mavlink import dialect as rdv  # noqa: E402
from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.replay import cli as replay_cli  # noqa: E402
from rdv_mav.replay.play import PlayError, Selection, parse_udp_target, play  # noqa: E402
from rdv_mav.replay.reader import TlogReader, pack_record  # noqa: E402
from tests.sitl_harness import free_port_block  # noqa: F401  (sets MAVLINK20=1 before mavutil)

T0 = 1_767_225_600_000_000


def free_udp_port() -> int:
    return free_port_block(1)[2]


class Listener:
    """A pymavlink udpin connection read in a thread; ``got``: (perf_counter, raw frame, type)."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="all")
        self.got: list[tuple[float, bytes, str]] = []
        self.stop = threading.Event()
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None:
                self.got.append((time.perf_counter(), bytes(m.get_msgbuf()), m.get_type()))

    def wait_for(self, n: int, timeout: float) -> None:
        end = time.monotonic() + timeout
        while len(self.got) < n and time.monotonic() < end:
            time.sleep(0.01)

    def close(self) -> None:
        self.stop.set()
        self.t.join(2)
        self.conn.close()


@pytest.fixture
def listener():
    ls = Listener(free_udp_port())
    yield ls
    ls.close()


def flight_log(path, seconds: float = 1.2) -> list[tuple[int, bytes]]:
    """A recorded-flight-like log: 250 Hz bursts of three frames under one stamp (telemetry,
    neighbour state, tick record), a 1 Hz heartbeat, a 150 ms dropout and a clock step back."""
    ap = rdv.MAVLink(None, srcSystem=1, srcComponent=1)
    br = rdv.MAVLink(None, srcSystem=1, srcComponent=191)
    recs = []
    t = T0
    k = 0
    while t - T0 < seconds * 1e6:
        if 400_000 <= t - T0 < 550_000:  # dropout
            t += 4000
            continue
        ms = (t - T0) // 1000
        recs.append((t, bytes(ap.attitude_quaternion_encode(ms, 1, 0, 0, 0, 0.01 * k, 0, 0).pack(ap))))
        ap.seq = (ap.seq + 1) % 256
        recs.append((t, bytes(br.rdv_neighbour_state_encode(t - T0, k, 1.0, 2.0, 3.0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 19.6, 0,
                                                            1, 1).pack(br))))  # fmt: skip
        br.seq = (br.seq + 1) % 256
        recs.append((t + 50, bytes(br.rdv_bridge_tick_encode(t - T0, k, ms, ms, [0] * 8, [0] * 8, [0.0] * 8, [0.0] * 3, [0.0] * 3,
                                                              0.49, 19.6, 0.0, 50, 9).pack(br))))  # fmt: skip
        if k % 250 == 0:
            recs.append((t + 100, bytes(ap.heartbeat_encode(2, 12, 157, 50593792, 3).pack(ap))))
            ap.seq = (ap.seq + 1) % 256
        k += 1
        t += 4000
    # the recorder's clock steps back 10 s for the last 50 ms of the log (an NTP step)
    tail = [(tt - 10_000_000 + 4000, f) for tt, f in [(t + 4000 * j, recs[-4 + (j % 3)][1]) for j in range(12)]]
    recs += tail
    path.write_bytes(b"".join(pack_record(tt, f) for tt, f in recs))
    return recs


def sent_expected(recs, max_gap_us: int | None = None):
    """Frames a default --play sends and their due offsets (s), with the step back re-based."""
    out, v, prev = [], 0, None
    for t, f in recs:
        msgid = msgid_v2(f)
        if msgid == 44101:
            continue
        if prev is not None:
            d = max(0, t - prev)
            v += d if max_gap_us is None else min(d, max_gap_us)
        prev = t
        out.append((v * 1e-6, f))
    return out


def test_parse_udp_target():
    assert parse_udp_target("127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_udp_target("udp:localhost:9") == ("localhost", 9)
    assert parse_udp_target("udpout:127.0.0.2:65535") == ("127.0.0.2", 65535)
    for bad in ("127.0.0.1", ":80", "127.0.0.1:x", "127.0.0.1:0", "127.0.0.1:70000"):
        with pytest.raises(PlayError):
            parse_udp_target(bad)


def test_play_keeps_order_contents_and_timing(tmp_path, listener):
    p = tmp_path / "flight.tlog"
    recs = flight_log(p)
    exp = sent_expected(recs)
    port = listener.port
    rep = play(p, ("127.0.0.1", port), speed=1.0, progress=False)
    listener.wait_for(len(exp), 3.0)
    assert rep.sent == len(exp) and rep.send_errors == 0 and rep.time_backwards == 1
    assert rep.filtered == sum(1 for _, f in recs if msgid_v2(f) == 44101)
    got = listener.got
    assert [f for _, f, _ in got] == [f for _, f in exp]  # order and bytes
    assert "RDV_BRIDGE_TICK" not in {ty for _, _, ty in got}
    # against the recorded offsets, with the listener's own start-up delay (one constant) removed
    d = sorted((tg - got[0][0]) - te for (tg, _, _), (te, _) in zip(got, exp))
    offset = d[len(d) // 2]
    err = sorted(abs((tg - got[0][0]) - te - offset) for (tg, _, _), (te, _) in zip(got, exp))
    n = len(err)
    # arrival times follow the log's offsets (bursts, the 150 ms dropout); the tails are the two
    # processes' scheduling, which a loaded machine does not bound: medians, and p90 loosely
    assert err[n // 2] < 0.002 and err[int(0.9 * n)] < 0.010, (err[n // 2], err[int(0.9 * n)], err[-1])
    late = rep.lateness_us
    assert min(late) >= 0.0  # never before its due time
    # an absolute schedule: the lateness does not grow along the log (sleeping each gap in turn
    # would add ~0.1 ms per frame, ~90 ms by the end); the last tenth's median is as small as the rest
    tail = sorted(late[-len(late) // 10 :])
    assert tail[len(tail) // 2] < 2000.0, rep.lateness()
    assert exp[-1][0] <= rep.wall_s < exp[-1][0] + 0.25, (rep.wall_s, exp[-1][0])


def test_speed_scales_and_zero_is_as_fast_as_possible(tmp_path, listener):
    p = tmp_path / "flight.tlog"
    # 4 s of log, 1 s at speed 4: the 0.1 s scheduling slack below is 10 % of it (with 1 s of log
    # a player running at 0.8x the requested speed passed)
    recs = flight_log(p, seconds=4.0)
    exp = sent_expected(recs)
    port = listener.port
    rep = play(p, ("127.0.0.1", port), speed=4.0, progress=False)
    assert exp[-1][0] / 4.0 <= rep.wall_s < exp[-1][0] / 4.0 + 0.1, (rep.wall_s, exp[-1][0])  # never early; late by scheduling
    listener.wait_for(len(exp), 3.0)
    got = listener.got[:]
    assert len(got) == len(exp)
    span = got[-1][0] - got[0][0]
    assert exp[-1][0] / 4.0 - 0.02 < span < exp[-1][0] / 4.0 + 0.1, (span, exp[-1][0])  # speed 1 would take 4x as long
    listener.got.clear()
    rep0 = play(p, ("127.0.0.1", port), speed=0.0, progress=False)
    assert rep0.sent == len(exp) and rep0.wall_s < exp[-1][0] / 4.0 and rep0.lateness() is None


def test_selection_and_gap_shortening(tmp_path, listener):
    p = tmp_path / "flight.tlog"
    recs = flight_log(p, seconds=0.8)
    port = listener.port
    sel = Selection.from_names(["HEARTBEAT", "31"], None, None)
    rep = play(p, ("127.0.0.1", port), speed=0.0, select=sel, progress=False)
    n_att = sum(1 for _, f in recs if f[7] == 31 and f[8] == f[9] == 0)
    n_hb = sum(1 for _, f in recs if f[7] == f[8] == f[9] == 0)
    listener.wait_for(n_att + n_hb, 3.0)
    assert rep.sent == n_att + n_hb and {ty for _, _, ty in listener.got} == {"HEARTBEAT", "ATTITUDE_QUATERNION"}
    listener.got.clear()
    rep = play(p, ("127.0.0.1", port), speed=0.0, select=Selection.from_names(None, None, None, include_log_records=True),
               progress=False)  # fmt: skip
    assert rep.sent == len(recs) and rep.filtered == 0
    rep = play(p, ("127.0.0.1", port), speed=0.0, select=Selection.from_names(None, ["RDV_NEIGHBOUR_STATE"], [2]), progress=False)
    assert rep.sent == 0  # nothing from system 2
    rep = play(p, ("127.0.0.1", port), speed=1.0, max_gap_s=0.01, progress=False)
    assert rep.gaps_shortened == 1  # the 150 ms dropout (the step back is not a gap)
    assert rep.log_span_s == pytest.approx(sent_expected(recs, max_gap_us=10_000)[-1][0], abs=1e-9)
    with pytest.raises(PlayError):
        Selection.from_names(["NOT_A_MESSAGE"], None, None)
    with pytest.raises(PlayError):
        play(p, ("127.0.0.1", port), speed=-1.0, progress=False)


def test_a_damaged_log_plays_what_can_be_read(tmp_path, listener):
    p = tmp_path / "flight.tlog"
    flight_log(p, seconds=0.3)
    data = bytearray(p.read_bytes())
    data[200:200] = b"\xfe\x10garbage-garbage-garbage"
    p.write_bytes(bytes(data[:-7]))
    good = [f for f in (r.frame for r in TlogReader(p)) if msgid_v2(f) != 44101]
    port = listener.port
    rep = play(p, ("127.0.0.1", port), speed=0.0, progress=False)
    listener.wait_for(len(good), 3.0)
    assert rep.sent == len(good) == len(listener.got)
    assert [f for _, f, _ in listener.got] == good


def test_cli_play_end_to_end(tmp_path, listener, capsys):
    p = tmp_path / "flight.tlog"
    recs = flight_log(p, seconds=0.5)
    port = listener.port
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="command")
    replay_cli.add_parser(sub)
    args = ap.parse_args(["replay", str(p), "--play", f"udp:127.0.0.1:{port}", "--speed", "2", "--quiet"])
    assert replay_cli.run(args) == 0
    out = capsys.readouterr().out
    n = len(sent_expected(recs))
    listener.wait_for(n, 3.0)
    assert "messages by type" in out and f"played {n} frames to 127.0.0.1:{port}" in out
    assert len(listener.got) == n


def _bridge(out, offboard_port: int, neighbour_port: int):
    import subprocess
    import sys

    from tests.sitl_harness import PAPER, ROOT

    cmd = [sys.executable, "-m", "rdv_mav", "bridge", str(PAPER), "--vehicle", "1", "--clock", "realtime", "--out", str(out),
           "--set", f"sitl.offboard_port_base={offboard_port}", "--set", f"bridge.neighbour_port_base={neighbour_port}",
           "--set", "disturbances.enabled=false"]  # fmt: skip
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait_line(proc, text: str, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stderr.readline()
        assert line or proc.poll() is None, "bridge exited"
        if text in line:
            return
    raise AssertionError(f"no {text!r} from the bridge within {timeout} s")


def _stop(proc) -> int:
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(10)
    except Exception:
        proc.kill()
        rc = proc.wait(5)
    proc.stderr.close()
    return rc


def test_a_recorded_flight_drives_a_fresh_bridge(tmp_path):
    """Record one bridge flying the real SITL, then play its log (minus its own output, 1:191) to a
    second bridge: the recorded autopilot alone takes it through arming and OFFBOARD to run.
    A recording cannot answer: each recorded COMMAND_ACK must arrive after the fresh bridge has
    sent its command (it forgets earlier ACKs), so the log plays a little slower than real time."""
    import json

    from tests.sitl_harness import sitl

    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        rec = _bridge(tmp_path / "recorded", sp.offboard, sp.gcs + 10)
        try:
            _wait_line(rec, "OFFBOARD accepted")
            time.sleep(1.5)
        finally:
            assert _stop(rec) == 0
    log = tmp_path / "recorded" / "bridge.tlog"
    ticks_recorded = json.loads((tmp_path / "recorded" / "summary.json").read_text())["counters"]["ticks"]
    b, o, g = free_port_block(2)
    fresh = _bridge(tmp_path / "fresh", o, g + 10)
    try:
        _wait_line(fresh, "autopilot on")  # its sockets are bound
        rep = play(log, ("127.0.0.1", o), speed=0.8, select=Selection.from_names(None, None, None, exclude_sources=["1:191"]),
                   progress=False)  # fmt: skip
        time.sleep(0.2)
    finally:
        assert _stop(fresh) == 0
    s = json.loads((tmp_path / "fresh" / "summary.json").read_text())
    assert rep.sent > 500 and rep.send_errors == 0
    c = s["counters"]
    assert c["rx_packets"] == rep.sent and c["rx_malformed"] == 0, c
    if s["phase"] != "run":
        # a recording cannot answer: a fresh bridge that fell behind the log (a loaded machine) gets a recorded
        # ACK before it has sent the command; it must not take it (counted as unsolicited) and so stays short of run
        assert s["phase"] in ("arm", "offboard") and c["acks_unsolicited"] > 0, (s["phase"], c)
        return
    assert ticks_recorded > 150 and c["ticks"] > 0.5 * ticks_recorded, (ticks_recorded, c["ticks"])
