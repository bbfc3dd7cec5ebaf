"""The rdv-mav dialect: reproducible generation, round trip, and mavlogdump reads our logs."""

from __future__ import annotations

import subprocess
import sys

from rdv_mav.mavlink import dialect
from rdv_mav.mavlink.tlog import TlogWriter, iter_tlog
from tests.conftest import ROOT


def test_generated_module_is_reproducible_from_the_xml():
    p = subprocess.run([sys.executable, "tools/gen_dialect.py", "--check"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "up to date" in p.stdout


def test_neighbour_state_round_trip_and_tlog_reader(tmp_path):
    m = dialect.MAVLink(None, srcSystem=3, srcComponent=191)
    pkt = m.rdv_neighbour_state_encode(10_004_000, 41, 1.25, -2.5, 1000.125, 0.5, 0.0, -1.0, [1, 0, 0, 0], 0.1, 0.2, 0.3,
                                       19.6, -0.5, 3, 1).pack(m)  # fmt: skip
    p = dialect.MAVLink(None)
    (msg,) = p.parse_buffer(pkt)
    assert msg.get_type() == "RDV_NEIGHBOUR_STATE" and msg.time_usec == 10_004_000 and msg.seq == 41
    assert (msg.x, msg.y, msg.z) == (1.25, -2.5, 1000.125)  # doubles: no loss at km range
    log = TlogWriter(tmp_path / "x.tlog")
    for k in range(5):
        log.write(1_000_000 + k, pkt)
    log.close()
    raw = (tmp_path / "x.tlog").read_bytes()
    (tmp_path / "trunc.tlog").write_bytes(raw[:-7])  # a truncated last record
    assert [t for t, _ in iter_tlog(tmp_path / "x.tlog")] == [1_000_000 + k for k in range(5)]
    assert len(list(iter_tlog(tmp_path / "trunc.tlog"))) == 4
    out = subprocess.run([sys.executable, "tools/mavlogdump.py", "--types", "RDV_NEIGHBOUR_STATE", str(tmp_path / "x.tlog")],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if "RDV_NEIGHBOUR_STATE" in ln]
    assert len(lines) == 5 and "seq : 41" in lines[0] and "vehicle_id : 3" in lines[0]


def test_bridge_tick_compute_time_is_a_uint32_extension_and_old_logs_still_decode():
    from rdv_mav.mavlink import dialect as mavlink
    from rdv_mav.replay.reader import PayloadDecoder, message_table

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    args = (1, 2, 3, 4, [0] * 8, [0] * 8, [0.0] * 8, [0.0] * 3, [0.0] * 3, 0.5, 19.6, 0.0, 65535, 0)
    new = mavlink.MAVLink_rdv_bridge_tick_message(*args, compute_us32=123456).pack(mav)
    old = mavlink.MAVLink_rdv_bridge_tick_message(*args, compute_us32=0).pack(mav)  # the extension truncated away
    assert len(old) < len(new)
    dec = PayloadDecoder(message_table().message_class(44101))
    i16, i32 = dec.index["compute_us"], dec.index["compute_us32"]
    f_new, f_old = dec(new), dec(old)
    assert (f_new[i16], f_new[i32]) == (65535, 123456) and (f_old[i16], f_old[i32]) == (65535, 0)
