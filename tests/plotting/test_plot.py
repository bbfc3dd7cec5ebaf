"""``rdv-mav plot``: Figure 3 and the timing plot from a real swarm run folder, a bridge log, a
foreign log and a simulate folder; and the series behind the plots, checked against what was
put into the logs."""

from __future__ import annotations

import argparse
import subprocess
import sys

import numpy as np
import pytest

from rdv_mav.mavlink import dialect as rdv
from rdv_mav.plotting import cli as plot_cli
from rdv_mav.plotting.timing import local_position_tracks, resample_tracks, source_series
from rdv_mav.replay.reader import pack_record
from rdv_mav.replay.summary import bridge_series
from tests.sitl_harness import PAPER, ROOT, free_port_block

T0 = 1_767_225_600_000_000


def plot(*argv: str) -> int:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="command")
    plot_cli.add_parser(sub)
    return plot_cli.run(ap.parse_args(["plot", *argv]))


def drawn(png) -> float:
    """Fraction of coloured pixels: the data lines (axes, grid and text are grey; an empty frame
    of four axes scores 0)."""
    import matplotlib.image as mpimg

    img = mpimg.imread(str(png))[..., :3]
    return float((img.max(axis=-1) - img.min(axis=-1) > 0.25).mean())


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("plot") / "run"
    b, o, g = free_port_block(10)
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
            f"bridge.neighbour_port_base={o + 5}", "disturbances.enabled=false"]  # fmt: skip
    # --no-plots: the figures under test are rdv-mav plot's, drawn from this folder below
    args = [sys.executable, "-m", "rdv_mav", "swarm", str(PAPER), "--clock", "lockstep", "--duration", "2", "--no-plots",
            "--out", str(out), *[a for s in sets for a in ("--set", s)]]  # fmt: skip
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-3000:]
    return out


def test_run_folder_gives_figure3_and_timing(run_dir, tmp_path, capsys):
    out = tmp_path / "png"
    assert plot(str(run_dir), "--out", str(out)) == 0
    printed = capsys.readouterr().out
    for name in ("figure3.png", "timing.png"):
        assert f"wrote {out / name}" in printed
        assert (out / name).stat().st_size > 20000 and drawn(out / name) > 0.004, name
    assert plot(str(run_dir), "--only", "timing") == 0
    assert (run_dir / "timing.png").exists() and not (run_dir / "figure3.png").exists()


def test_bridge_log_and_bridge_folder(run_dir, capsys):
    assert plot(str(run_dir / "bridge3")) == 0  # the folder resolves to its bridge.tlog
    printed = capsys.readouterr().out
    for name in ("bridge_figure3.png", "bridge_timing.png"):
        assert f"wrote {run_dir / 'bridge3' / name}" in printed
        assert drawn(run_dir / "bridge3" / name) > 0.004
    b = bridge_series(run_dir / "bridge3" / "bridge.tlog")
    assert sorted(b.states) == [2, 3, 4]  # its own state and its two neighbours', from the neighbour link
    t, x, v, names = resample_tracks(b.states)
    assert names == ["vehicle 2", "vehicle 3", "vehicle 4"]
    assert x[0, 1].tolist() == [0.0, 0.0, 0.0] and x[0, 0].tolist() == [0.0, 10.0, 0.0]  # Table I
    assert t[-1] == pytest.approx(2.0, abs=0.01)


def test_simulate_folder_gives_figure3_and_says_why_no_timing(tmp_path, capsys):
    from rdv_mav.scenarios.load import load_scenario
    from rdv_mav.simulation import FixedStepSimulator
    from rdv_mav.simulation.output import write_run

    sc = load_scenario(PAPER)
    res = FixedStepSimulator(sc, disturbances=False).run(1.0)
    write_run(tmp_path / "sim", res, sc, {})
    (tmp_path / "sim" / "figure.png").unlink(missing_ok=True)
    assert plot(str(tmp_path / "sim")) == 0
    cap = capsys.readouterr()
    assert "figure3.png" in cap.out and "no timing plot" in cap.err
    assert drawn(tmp_path / "sim" / "figure3.png") > 0.004


def foreign_log(path, lossy: bool = True):
    """Two vehicles' LOCAL_POSITION_NED at 50 Hz (straight lines), vehicle 2 losing 3 frames."""
    recs = []
    for sysid, v in ((1, (1.0, 0.0, 0.0)), (2, (0.0, -2.0, 0.5))):
        m = rdv.MAVLink(None, srcSystem=sysid, srcComponent=1)
        for k in range(100):
            t = k * 0.02
            if lossy and sysid == 2 and 50 <= k < 53:
                m.seq += 1
                continue
            f = bytes(m.local_position_ned_encode(int(t * 1000), v[0] * t, v[1] * t, v[2] * t, *v).pack(m))
            m.seq = (m.seq + 1) % 256
            recs.append((T0 + int(t * 1e6) + 300 * sysid, f))
    recs.sort()
    path.write_bytes(b"".join(pack_record(t, f) for t, f in recs))


def test_foreign_log_gives_position_figure_and_per_source_timing(tmp_path, capsys):
    p = tmp_path / "gcs.tlog"
    foreign_log(p)
    assert plot(str(p)) == 0
    printed = capsys.readouterr().out
    assert "gcs_figure3.png" in printed and "gcs_timing.png" in printed
    assert drawn(tmp_path / "gcs_timing.png") > 0.004
    tracks = local_position_tracks(p)
    assert sorted(tracks) == [1, 2] and len(tracks[1]) == 100 and len(tracks[2]) == 97
    t, x, v, names = resample_tracks(tracks)
    assert names == ["vehicle 1", "vehicle 2"]
    k = np.searchsorted(t, 1.5)
    assert x[k, 1, 1] == pytest.approx(-2.0 * (t[k] - 0.0003), abs=1e-9)  # interpolated on a straight line
    assert np.isnan(x[0, 1]).all() and not np.isnan(x[0, 0]).any()  # vehicle 2 starts 0.3 ms later: no data yet
    ss = {(s.system, s.component): s for s in source_series(p)}
    assert ss[(2, 1)].lost_n.tolist() == [3] and ss[(2, 1)].lost_t_s[0] == pytest.approx(1.06, abs=1e-3)
    assert ss[(1, 1)].lost_n.tolist() == [] and ss[(1, 1)].main_type == "LOCAL_POSITION_NED"


def test_bridge_series_losses_stale_and_ages_on_a_realtime_log(tmp_path):
    """A realtime bridge-like log: neighbour 2 skips seq 10..14 and then goes silent, the
    autopilot link loses 3 frames, and ticks carry the fades the bridge applied."""
    ap = rdv.MAVLink(None, srcSystem=1, srcComponent=1)
    nb = rdv.MAVLink(None, srcSystem=2, srcComponent=191)
    me = rdv.MAVLink(None, srcSystem=1, srcComponent=191)
    recs = []
    nb_seq = 0
    for k in range(100):
        t = T0 + 4000 * k
        if k not in (30, 31, 32):
            recs.append((t, bytes(ap.attitude_quaternion_encode(k * 4, 1, 0, 0, 0, 0, 0, 0).pack(ap))))
        ap.seq = (ap.seq + 1) % 256
        if k < 60:
            if nb_seq == 10:
                nb_seq = 15
            recs.append((t + 100, bytes(nb.rdv_neighbour_state_encode(t - 1000, nb_seq, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0,
                                                                         19.6, 0, 2, 1).pack(nb))))  # fmt: skip
            last_nb = nb_seq
            nb_seq += 1
        fade = 1.0 if k < 85 else 0.5
        recs.append((t + 500, bytes(me.rdv_bridge_tick_encode(t + 400, k + 1, k * 4 if k not in (30, 31, 32) else 29 * 4, 0,
                                                              [2] + [0] * 7, [last_nb] + [0] * 7, [fade] + [0.0] * 7,
                                                              [0.0] * 3, [0.0] * 3, 0.49, 19.6, 0.0, 40, 9).pack(me))))  # fmt: skip
    p = tmp_path / "bridge.tlog"
    p.write_bytes(b"".join(pack_record(t, f) for t, f in recs))
    b = bridge_series(p)
    assert b.clock == "realtime" and b.system_id == 1 and len(b.tick_us) == 100
    assert np.allclose(b.loop_period_ms, 4.0)
    n2 = b.neighbours[2]
    assert n2.received == 60 and n2.lost_n.tolist() == [5]
    assert n2.age_ms[:60] == pytest.approx(1.4)  # tick at t+400 µs, sample stamped t-1000
    assert n2.age_ms[99] == pytest.approx(1.4 + 4 * 40)  # the last sample (k = 59) held, 40 ticks later
    assert int((n2.fade < 1).sum()) == 15
    assert b.telemetry_lost_n.tolist() == [3]
    assert b.telemetry_age_ms[10] == pytest.approx(0.4)  # tick at t+400 µs, attitude received at t
    assert b.telemetry_age_ms[31] == pytest.approx(0.4 + 8.0)  # during the loss: the k = 29 sample, 2 ticks older
    s = b.summary()
    assert s["neighbours"]["2"]["lost"] == 5 and s["neighbours"]["2"]["stale_ticks"] == 15
    assert s["setpoints_sent"] == 100 and s["ticks_in_offboard_without_setpoint"] == 0
    assert plot(str(p), "--only", "timing") == 0 and drawn(tmp_path / "bridge_timing.png") > 0.004


def test_bad_inputs(tmp_path, capsys):
    assert plot(str(tmp_path / "missing")) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert plot(str(tmp_path / "empty")) == 2
    assert "not a run folder" in capsys.readouterr().err
    m = rdv.MAVLink(None, srcSystem=1, srcComponent=1)
    p = tmp_path / "hb.tlog"
    p.write_bytes(b"".join(pack_record(T0 + k, bytes(m.heartbeat_encode(2, 12, 0, 0, 0).pack(m))) for k in range(3)))
    assert plot(str(p)) == 1  # nothing to draw: no positions, too few frames for timing
    err = capsys.readouterr().err
    assert "no Figure 3" in err and "no timing plot" in err
