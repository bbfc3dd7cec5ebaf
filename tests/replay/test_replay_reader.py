"""The robust tlog reader and the log summary (rdv_mav/replay/reader.py, summary.py, cli.py).

Synthetic logs (real frames from pymavlink's encoders: rdv-mav, common and ardupilotmega, MAVLink
1 and 2, signed) damaged in every way the reader must survive; a product bridge log from a real
short lockstep swarm; and a real MAVProxy-recorded log against the real SITL, whose counts must
equal pymavlink's own reading of the same file.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import ardupilotmega as apm_v1  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as apm_v2  # noqa: E402

from rdv_mav.mavlink import dialect as rdv  # noqa: E402
from rdv_mav.mavlink.tlog import iter_tlog  # noqa: E402
from rdv_mav.replay import cli as replay_cli  # noqa: E402
from rdv_mav.replay.reader import TlogReader, _crc_stdlib, message_table, pack_record  # noqa: E402
from rdv_mav.replay.summary import bridge_series, format_summary, summarise  # noqa: E402
from tests.sitl_harness import PAPER, ROOT, free_port_block, sitl  # sets MAVLINK20=1 before mavutil

T0 = 1_767_225_600_000_000  # 2026-01-01 in Unix µs
UNKNOWN_ID = 42424  # in no dialect pymavlink ships (checked below)


# --- building logs ------------------------------------------------------------------------------
def _mav(mod, sysid: int, compid: int):
    return mod.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def frames_pool() -> list[bytes]:
    """One frame of each kind the reader must handle."""
    out = []
    m = _mav(rdv, 1, 1)
    out.append(bytes(m.heartbeat_encode(2, 12, 157, 50593792, 3).pack(m)))
    out.append(bytes(m.attitude_quaternion_encode(1234, 1.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3).pack(m)))
    out.append(bytes(m.local_position_ned_encode(1234, 1.5, -2.5, -10.0, 0.1, 0.2, 0.3).pack(m)))
    b = _mav(rdv, 2, 191)
    out.append(bytes(b.rdv_neighbour_state_encode(10_000_000, 7, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3, [1, 0, 0, 0], 0.0, 0.0, 0.0,
                                                  19.6, 0.0, 2, 1).pack(b)))  # fmt: skip
    a2 = _mav(apm_v2, 3, 1)
    out.append(bytes(a2.ahrs2_encode(0.1, 0.2, 0.3, 100.0, 435000000, 79000000).pack(a2)))  # ardupilotmega, v2
    a1 = _mav(apm_v1, 4, 1)
    out.append(bytes(a1.ahrs_encode(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7).pack(a1)))  # ardupilotmega, MAVLink 1
    out.append(bytes(a1.heartbeat_encode(2, 3, 81, 0, 4).pack(a1)))  # common, MAVLink 1
    s = _mav(apm_v2, 5, 1)
    s.signing.secret_key, s.signing.sign_outgoing, s.signing.link_id, s.signing.timestamp = bytes(range(32)), True, 1, 1
    out.append(bytes(s.heartbeat_encode(2, 3, 81, 0, 4).pack(s)))  # signed
    return out


def unknown_frame(seq: int = 0, payload: bytes = b"\x01\x02\x03\x04", msgid: int = UNKNOWN_ID) -> bytes:
    hdr = bytes((0xFD, len(payload), 0, 0, seq, 9, 1, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
    c = _crc_stdlib(hdr[1:] + payload + b"\x00")
    return hdr + payload + bytes((c & 0xFF, c >> 8))


def records(frames: list[bytes], dt_us: int = 4000) -> list[tuple[int, bytes]]:
    return [(T0 + k * dt_us, f) for k, f in enumerate(frames)]


def log_bytes(recs) -> bytes:
    return b"".join(pack_record(t, f) for t, f in recs)


def read(data: bytes):
    r = TlogReader.from_bytes(data)
    out = [(x.t_us, x.frame) for x in r]
    return out, r.stats


# --- the basics ---------------------------------------------------------------------------------
def test_crc_paths_match_pymavlink():
    rng = random.Random(5)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        assert _crc_stdlib(data) == rdv.x25crc(data).crc


def test_message_table_holds_every_set_and_agrees_with_the_product_dialect():
    from pymavlink.dialects.v20 import all as every

    t = message_table()
    assert UNKNOWN_ID not in t.names
    assert t.name(44100) == "RDV_NEIGHBOUR_STATE" and t.name(44101) == "RDV_BRIDGE_TICK"
    assert t.name(178) == "AHRS2" and t.name(11030) == "ESC_TELEMETRY_1_TO_4"  # ardupilotmega
    for msgid, cls in rdv.mavlink_map.items():
        assert t.crc_extra[msgid] == cls.crc_extra
        if msgid in every.mavlink_map:
            assert every.mavlink_map[msgid].crc_extra == cls.crc_extra and every.mavlink_map[msgid].msgname == cls.msgname


def test_clean_log_reads_exactly_with_versions_and_decoding():
    pool = frames_pool() + [unknown_frame()]
    recs = records(pool)
    r = TlogReader.from_bytes(log_bytes(recs))
    got = list(r)
    assert [(x.t_us, x.frame) for x in got] == recs
    assert [x.version for x in got] == [2, 2, 2, 2, 2, 1, 1, 2, 2]
    assert [x.known for x in got] == [True] * 8 + [False]
    assert (got[3].sysid, got[3].compid, got[3].msgid) == (2, 191, 44100)
    s = r.stats
    assert (s.records, s.v1_frames, s.v2_frames, s.signed_frames, s.unknown_frames) == (9, 2, 7, 1, 1)
    assert (s.garbage_bytes, s.resyncs, s.crc_failures, s.truncated_tail_bytes, s.time_backwards) == (0, 0, 0, 0, 0)
    assert s.unknown_ids == {UNKNOWN_ID: 1}
    nb = r.table.decode(got[3].frame)
    assert nb.get_type() == "RDV_NEIGHBOUR_STATE" and nb.seq == 7 and nb.u == pytest.approx(19.6)
    assert r.table.decode(got[4].frame).get_type() == "AHRS2"
    assert r.table.decode(got[5].frame).accel_weight == pytest.approx(0.4)  # MAVLink 1 AHRS


def test_garbage_anywhere_is_skipped_counted_and_every_record_recovered():
    recs = records(frames_pool() * 3)
    junk = [b"\x00" * 3, b"garbage!" * 5, bytes(range(40, 90)), b"\xfd\x05\x00", b"\xfe\x09" + b"\x11" * 30]
    data, expect_junk = b"", 0
    data += junk[0]  # before the first record
    expect_junk += len(junk[0])
    for k, (t, f) in enumerate(recs):
        data += pack_record(t, f)
        if k % 5 == 2:
            g = junk[(k // 5) % len(junk)]
            data += g
            expect_junk += len(g)
    got, s = read(data)
    assert got == recs
    assert s.garbage_bytes == expect_junk and s.resyncs >= 5 and s.crc_failures == 0


def test_truncated_last_record_is_counted_at_every_cut():
    recs = records(frames_pool())
    full = log_bytes(recs)
    last = len(pack_record(*recs[-1]))
    for cut in range(1, last):
        got, s = read(full[:-cut])
        assert got == recs[:-1], cut
        assert s.truncated_tail_bytes == last - cut and s.garbage_bytes == 0, cut


def test_crc_failure_skips_only_the_damaged_record():
    recs = records(frames_pool())
    data = bytearray(log_bytes(recs))
    off = sum(len(pack_record(t, f)) for t, f in recs[:2]) + 8 + 12  # record 2 (LOCAL_POSITION_NED): a payload byte
    data[off] ^= 0x40
    got, s = read(bytes(data))
    assert got == recs[:2] + recs[3:]
    assert s.crc_failures == 1 and s.crc_failure_ids == {32: 1} and s.garbage_bytes == 0


def test_unknown_ids_between_known_frames_are_kept_and_counted():
    pool = frames_pool()
    frames = [pool[0], unknown_frame(1), unknown_frame(2, b"\xff" * 40), pool[1], unknown_frame(3, msgid=0xABCDE)]
    got, s = read(log_bytes(records(frames)))
    assert [f for _, f in got] == frames
    assert s.unknown_frames == 3 and s.unknown_ids == {UNKNOWN_ID: 2, 0xABCDE: 1}
    # a long run of them (a private dialect's stream), alone in a file
    run = [unknown_frame(k % 256, bytes((k % 251,)) * (1 + k % 40)) for k in range(3000)]
    got, s = read(log_bytes(records(run)))
    assert [f for _, f in got] == run and s.unknown_frames == 3000 and s.garbage_bytes == 0


def test_timestamps_stepping_back_are_counted_and_kept():
    pool = frames_pool()
    stamps = [T0, T0 + 10, T0 + 20, T0 - 5_000_000, T0 - 4_999_990, T0 + 30, T0 + 29]
    recs = [(t, pool[k % len(pool)]) for k, t in enumerate(stamps)]
    got, s = read(log_bytes(recs))
    assert got == recs
    assert s.time_backwards == 2 and s.largest_backward_us == 5_000_020
    assert s.first_backward_offset == sum(len(pack_record(t, f)) for t, f in recs[:3])


def test_two_frames_recorded_under_one_stamp_are_both_read():
    pool = frames_pool()
    data = pack_record(T0, pool[0]) + pack_record(T0 + 4, pool[1] + pool[2]) + pack_record(T0 + 8, pool[3])
    got, s = read(data)
    assert got == [(T0, pool[0]), (T0 + 4, pool[1]), (T0 + 4, pool[2]), (T0 + 8, pool[3])]
    assert s.untimed_frames == 1 and s.garbage_bytes == 0


_POOL = frames_pool() + [unknown_frame(5)]


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    items=st.lists(st.tuples(st.integers(0, len(_POOL) - 1), st.integers(0, 10**7),
                             st.binary(max_size=40).map(lambda b: b.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00"))),
                   min_size=1, max_size=30),
    cut=st.integers(0, 30),
)  # fmt: skip
def test_property_records_survive_garbage_without_start_markers(items, cut):
    """Every record back, every garbage byte counted, any truncation of the last record counted.
    (An unknown-id frame has no CRC to vouch for it: it needs a sound record after it, so the
    generator puts no garbage directly after one.)"""
    recs, data, junk = [], b"", 0
    for i, dt, g in items:
        f = _POOL[i]
        if f == _POOL[-1]:
            g = b""
        recs.append((T0 + dt, f))
        data += pack_record(T0 + dt, f) + g
        junk += len(g)
    # keep the timestamp and start marker of a cut record after an unknown-id frame (its evidence)
    keep = 9 if len(recs) > 1 and recs[-2][1] == _POOL[-1] else 1
    cut = min(cut, len(pack_record(*recs[-1])) - keep) if data.endswith(pack_record(*recs[-1])) else 0
    if cut:
        data = data[:-cut]
    got, s = read(data)
    if cut:
        assert got == recs[:-1] and s.truncated_tail_bytes == len(pack_record(*recs[-1])) - cut
    else:
        # a few bytes at the very end cannot be told from an incomplete record: counted as a truncated tail
        last_g = items[-1][2] if _POOL[items[-1][0]] != _POOL[-1] else b""
        tail = len(last_g) if len(last_g) <= 8 else 0
        assert got == recs and s.garbage_bytes == junk - tail and s.truncated_tail_bytes == tail


def test_seeded_random_garbage_with_start_markers():
    rng = random.Random(11)
    pool = frames_pool()
    lost = 0
    for trial in range(40):
        recs, data = [], b""
        for k in range(60):
            f = pool[rng.randrange(len(pool))]
            recs.append((T0 + 1000 * k, f))
            data += pack_record(T0 + 1000 * k, f)
            if rng.random() < 0.3:
                data += bytes(rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(rng.randrange(1, 60)))
        got, s = read(data)
        assert set(got) <= set(recs), trial  # never an invented record
        lost += len(recs) - len(got)
    assert lost == 0


def test_empty_and_tiny_inputs():
    assert read(b"")[0] == []
    got, s = read(b"\x00" * 7)
    assert got == [] and s.truncated_tail_bytes == 7
    got, s = read(b"\x01" * 500)
    assert got == [] and s.garbage_bytes == 500


# --- the summary --------------------------------------------------------------------------------
def test_summary_counts_rates_losses_and_gaps(tmp_path):
    m = _mav(rdv, 1, 1)
    recs = []
    for k in range(101):  # 50 Hz attitude for 2 s, 5 sequence numbers missing (never sent)
        if 40 <= k < 45:
            m.seq = (m.seq + 1) % 256
            continue
        recs.append((T0 + 20_000 * k, bytes(m.attitude_quaternion_encode(k, 1, 0, 0, 0, 0, 0, 0).pack(m))))
        m.seq = (m.seq + 1) % 256  # pack() does not advance it (send() does)
    g = _mav(rdv, 255, 190)
    for k in range(3):
        recs.append((T0 + 1_000_000 * k + 7, bytes(g.heartbeat_encode(6, 8, 0, 0, 0).pack(g))))
        g.seq += 1
    recs.sort()
    recs.append((T0 + 3_000_000, unknown_frame()))  # 1 s after the last attitude
    p = tmp_path / "x.tlog"
    p.write_bytes(log_bytes(recs) + pack_record(T0 + 3_000_004, recs[0][1])[:20])  # and a truncated last record
    s = summarise(p)
    d = s.as_dict()
    json.dumps(d)
    assert d["records"] == 96 + 3 + 1 and not d["bridge_log"]
    at = d["by_type"]["ATTITUDE_QUATERNION"]
    assert at["count"] == 96 and at["rate_hz"] == pytest.approx(95 / 2.0) and at["max_gap_s"] == pytest.approx(0.12)
    src = d["by_source"]["1:1"]
    assert src["seq_lost"] == 5 and src["seq_other"] == 0 and src["types"] == {"ATTITUDE_QUATERNION": 96}
    gcs = d["by_source"]["255:190"]
    assert gcs["mav_type"] == "MAV_TYPE_GCS" and gcs["autopilot"] == "MAV_AUTOPILOT_INVALID"
    assert d["largest_gaps"][0]["gap_s"] == pytest.approx(1.0, abs=1e-4) and d["largest_gaps"][0]["after_s"] == pytest.approx(2.0, abs=1e-4)
    assert d["span_s"] == pytest.approx(3.0) and d["duration_s"] == pytest.approx(3.0)
    assert d["skipped"]["unknown_ids"] == {str(UNKNOWN_ID): 1} and d["skipped"]["truncated_tail_bytes"] == 20
    text = format_summary(s)
    assert "ATTITUDE_QUATERNION" in text and "1 frames of unknown ids (id 42424: 1)" in text
    assert "20 bytes of a truncated last record" in text


# --- the CLI ------------------------------------------------------------------------------------
def cli(*argv: str) -> int:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="command")
    replay_cli.add_parser(sub)
    return replay_cli.run(ap.parse_args(["replay", *argv]))


def test_cli_bad_input_exits_2_naming_the_fix(tmp_path, capsys):
    assert cli(str(tmp_path / "nope.tlog")) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "bridge.tlog").write_bytes(b"")
    assert cli(str(tmp_path / "b")) == 2
    assert "did you mean" in capsys.readouterr().err
    assert cli(str(tmp_path / "b" / "bridge.tlog")) == 2
    assert "is empty" in capsys.readouterr().err
    (tmp_path / "junk.tlog").write_bytes(b"\x01" * 100)
    assert cli(str(tmp_path / "junk.tlog")) == 2
    assert "holds no MAVLink record" in capsys.readouterr().err
    good = tmp_path / "g.tlog"
    good.write_bytes(log_bytes(records(frames_pool())))
    assert cli(str(good), "--speed", "2") == 2
    assert "only apply with --play" in capsys.readouterr().err
    assert cli(str(good), "--play", "127.0.0.1:9", "--check") == 2
    assert cli(str(good), "--play", "127.0.0.1", "--speed", "1") == 2
    assert "HOST:PORT" in capsys.readouterr().err
    assert cli(str(good), "--play", "127.0.0.1:9", "--types", "HEARTBEET") == 2
    assert "HEARTBEET" in capsys.readouterr().err
    assert cli(str(good), "--play", "127.0.0.1:9", "--speed", "nan") == 2
    assert cli(str(good), "--run-config", "x.json") == 2


def test_cli_check_on_a_foreign_log_refuses_and_json_goes_to_stdout(tmp_path, capsys):
    good = tmp_path / "g.tlog"
    good.write_bytes(log_bytes(records(frames_pool())))
    assert cli(str(good), "--check") == 2
    cap = capsys.readouterr()
    assert "messages by type" in cap.out and "re-execution needs a bridge" in cap.err
    assert cli(str(good), "--json", "-") == 0
    d = json.loads(capsys.readouterr().out)
    assert d["records"] == 8 and d["frames"]["mavlink1"] == 2
    assert d["by_source"]["4:1"]["autopilot"] == "MAV_AUTOPILOT_ARDUPILOTMEGA"  # from its MAVLink 1 heartbeat
    assert d["by_type"]["AHRS2"]["count"] == 1 and d["by_type"]["AHRS"]["count"] == 1  # ardupilotmega messages
    assert cli(str(good), "--out", str(tmp_path / "o")) == 0
    assert json.loads((tmp_path / "o" / "log_summary.json").read_text())["records"] == 8


# --- a product bridge log (real short lockstep swarm) -------------------------------------------
@pytest.fixture(scope="module")
def swarm_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run"
    b, o, g = free_port_block(10)
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + 5}", "disturbances.enabled=true"]  # fmt: skip
    args = [sys.executable, "-m", "rdv_mav", "swarm", str(PAPER), "--clock", "lockstep", "--duration", "2", "--no-plots", "--out", str(out),
            *[a for s in sets for a in ("--set", s)]]  # fmt: skip
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-3000:]
    return out


def test_bridge_log_reads_like_the_products_reader_and_summary_matches_the_bridges_own(swarm_run):
    for i in (1, 3):
        tlog = swarm_run / f"bridge{i}" / "bridge.tlog"
        r = TlogReader(tlog)
        assert [(x.t_us, x.frame) for x in r] == list(iter_tlog(tlog))
        st_ = r.stats
        assert st_.records > 3000 and st_.garbage_bytes == st_.crc_failures == st_.unknown_frames == st_.truncated_tail_bytes == 0
        s = summarise(tlog)
        assert s.is_bridge_log and s.recorder.startswith("rdv-mav bridge (system")
        own = json.loads((swarm_run / f"bridge{i}" / "summary.json").read_text())
        b = s.bridge
        assert b["vehicle"] == i and b["clock"] == "lockstep"
        assert b["ticks"] == own["counters"]["ticks"] and b["setpoints_sent"] == own["counters"]["ticks"]
        assert b["loop_period_ms"]["max"] == pytest.approx(own["loop_period_ms"]["max"])
        assert b["telemetry_age_ms"]["max"] == pytest.approx(own["telemetry_age_ms"]["max"])
        assert set(b["neighbours"]) == set(own["neighbours"])
        for j, nb in own["neighbours"].items():
            mine = b["neighbours"][j]
            for k in ("received", "lost", "duplicates", "out_of_order", "stale_ticks", "faded_out_ticks"):
                assert mine[k] == nb[k], (i, j, k)
            assert mine["age_ms"]["p50"] == pytest.approx(nb["age_ms"]["p50"]) and mine["age_ms"]["n"] == nb["age_ms"]["n"]
        assert s.as_dict()["by_source"][f"{i}:1"]["seq_lost"] == 0  # the autopilot link on loopback loses nothing
        assert b["telemetry_seq_lost"] == 0


def test_bridge_series_is_what_the_loop_did(swarm_run):
    b = bridge_series(swarm_run / "bridge2" / "bridge.tlog")
    assert b.vehicle_id == 2 and b.clock == "lockstep"
    assert len(b.tick_us) >= 2 * 250 and set(b.loop_period_ms.tolist()) == {4.0}
    # the wall-clock cost of each lockstep tick (RDV_BRIDGE_TICK.wall_interval_us): 0 only at the first
    assert b.wall_interval_us[0] == 0 and (b.wall_interval_us[1:] > 0).all()
    assert b.summary()["wall_interval_ms"]["n"] == len(b.tick_us) - 1
    assert (b.telemetry_age_ms == 0.0).all()  # lockstep: the tick's own telemetry
    assert sorted(b.neighbours) == [1, 3]
    for nb in b.neighbours.values():
        # none at the first tick, then one tick old (a bridge that missed lockstep_timeout_s on a
        # loaded machine leaves a gap at the start: allowed, but then it is exactly one tick old)
        a = nb.age_ms
        assert np.isnan(a[0]) and np.isnan(a).sum() <= 3 and (a[~np.isnan(a)] == 4.0).all(), a[:6]
    x0 = {j: a[0, 1:4].tolist() for j, a in b.states.items()}
    assert x0[1] == [10.0, 0.0, 0.0] and x0[2] == [0.0, 10.0, 0.0] and x0[3] == [0.0, 0.0, 0.0]  # Table I, shared datum


def test_cli_check_on_a_bridge_log_runs_the_reexecution(swarm_run, capsys):
    tlog = swarm_run / "bridge4" / "bridge.tlog"
    rc = cli(str(tlog), "--check", "--out", str(swarm_run / "replay4"))
    out = capsys.readouterr().out
    assert "bridge: vehicle 4" in out and "check:" in out
    assert rc == 0 and "bit-exact" in out
    assert (swarm_run / "replay4" / "log_summary.json").exists()


# --- a real MAVProxy log against the real SITL --------------------------------------------------
def record_with_mavproxy(tmp_path: Path, gcs_port: int, seconds: float) -> Path:
    home = tmp_path / "mavproxy_home"
    home.mkdir()
    log = tmp_path / "mav.tlog"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "DBUS_SESSION_BUS_ADDRESS")}
    env.update(HOME=str(home), MAVLINK20="1", TERM="dumb", PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    cmd = [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{gcs_port}", f"--logfile={log}",
           "--default-modules=link", "--source-system=255", "--mavversion=2.0", "--non-interactive",
           "--cmd=set flushlogs 1"]  # fmt: skip
    p = subprocess.Popen(cmd, cwd=home, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 2000):
            assert p.poll() is None, p.stdout.read().decode()[-2000:]
            time.sleep(0.1)
        time.sleep(seconds)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)  # MAVProxy's own clean shutdown (quit_handler)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)  # our child's own process group, by id
                p.wait(5)
        p.stdin.close()
        p.stdout.close()
    assert log.stat().st_size > 10000
    return log


def pymavlink_counts(path: Path) -> tuple[Counter, Counter, int]:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="all")
    by_type, by_src, bad = Counter(), Counter(), 0
    while True:
        m = conn.recv_msg()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            bad += 1
            continue
        by_type[m.get_type()] += 1
        by_src[f"{m.get_srcSystem()}:{m.get_srcComponent()}"] += 1
    conn.close()
    return by_type, by_src, bad


def test_mavproxy_log_against_the_real_sitl_is_read_and_summarised(tmp_path, capsys):
    pytest.importorskip("MAVProxy", reason="pip install 'rdv-mav[test]' installs MAVProxy")
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        log = record_with_mavproxy(tmp_path, sp.gcs, 3.0)
    s = summarise(log)
    d = s.as_dict()
    by_type, by_src, bad = pymavlink_counts(log)
    assert bad == 0
    assert {k: v["count"] for k, v in d["by_type"].items()} == dict(by_type)
    assert {k: v["count"] for k, v in d["by_source"].items()} == dict(by_src)
    assert not d["bridge_log"] and d["skipped"]["crc_failures"] == 0 and d["skipped"]["garbage_bytes"] == 0
    vehicles = {k: v for k, v in d["by_source"].items() if v["component"] == 1}
    assert sorted(vehicles) == ["1:1", "2:1", "3:1", "4:1", "5:1"]
    for k, v in vehicles.items():
        assert v["autopilot"] == "MAV_AUTOPILOT_PX4" and v["mav_type"] == "MAV_TYPE_QUADROTOR", k
        assert v["seq_lost"] == 0, k  # loopback
        assert v["types"]["ATTITUDE_QUATERNION"] >= 100, k
    att = d["by_type"]["ATTITUDE_QUATERNION"]
    assert att["sources"] == 5 and att["rate_hz"] == pytest.approx(5 * 50.0, rel=0.1)  # 50 Hz per vehicle
    assert d["by_source"]["255:230"]["mav_type"] == "MAV_TYPE_GCS"  # MAVProxy logs what it sends too
    assert d["span_s"] > 3.0 and d["earliest_stamp_utc"] is not None

    # the same log damaged as a field log can be: a truncated last record, garbage, a clock step back
    raw = log.read_bytes()
    n = len(list(TlogReader(log)))
    rec_len = [len(pack_record(x.t_us, x.frame)) for x in TlogReader(log)]
    mid = sum(rec_len[: n // 2])
    stepped = bytearray(raw[:mid])
    junk = b"\x00\xfd\x07junk\xfe" * 3
    stepped += junk
    for x in list(TlogReader(log))[n // 2 :]:
        stepped += pack_record(x.t_us - 3_600_000_000, x.frame)  # the recorder's clock stepped back one hour
    damaged = tmp_path / "damaged.tlog"
    damaged.write_bytes(bytes(stepped[:-5]))
    ds = summarise(damaged).as_dict()
    assert ds["records"] == n - 1
    assert ds["skipped"]["garbage_bytes"] == len(junk) and ds["skipped"]["truncated_tail_bytes"] == rec_len[-1] - 5
    assert ds["time_backwards"]["records"] == 1 and ds["time_backwards"]["largest_s"] > 3599.0

    assert cli(str(damaged)) == 0
    out = capsys.readouterr().out
    assert "not an rdv-mav bridge" in out and "MAV_AUTOPILOT_PX4" in out and "1 steps back" in out
    assert cli(str(log), "--check") == 2
    assert "re-execution needs a bridge" in capsys.readouterr().err
