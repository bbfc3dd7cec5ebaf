"""Output folders (issue 13, item 7): ``--out`` checked before the run, summaries written
atomically, partial summaries while a process runs, and the swarm's summary when a child is killed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rdv_mav.config import outdir as output
from rdv_mav.config.outdir import (
    OutDirError,
    PartialSummary,
    check_out_dir,
    default_out_dir,
    foreign_files,
    write_json_atomic,
)
from rdv_mav.swarm.launcher import _last_time
from tests.bridge_harness import set_args, swarm_ports
from tests.conftest import PAPER, ROOT


def run(*args, timeout=300, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "rdv_mav", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


# --- write_json_atomic -----------------------------------------------------------------------


def test_atomic_write_replaces_through_a_temp_file_in_the_same_folder(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    target.write_text('{"old": 1}\n')
    seen = {}
    real_replace = os.replace

    def spy(src, dst):
        # at the moment of the rename the old file is still whole and the new one complete
        seen["src"], seen["dst"] = Path(src), Path(dst)
        seen["old_then"] = json.loads(Path(dst).read_text())
        seen["new_then"] = json.loads(Path(src).read_text())
        real_replace(src, dst)

    monkeypatch.setattr(output.os, "replace", spy)
    write_json_atomic(target, {"new": 2})
    assert seen["src"].parent == tmp_path and seen["src"] != target  # same folder: a rename, never a copy
    assert seen["old_then"] == {"old": 1} and seen["new_then"] == {"new": 2}
    assert json.loads(target.read_text()) == {"new": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]  # no temp file left


def test_atomic_write_failure_keeps_the_old_file_and_no_temp(tmp_path):
    target = tmp_path / "summary.json"
    target.write_text('{"old": 1}\n')
    with pytest.raises(TypeError):
        write_json_atomic(target, {"bad": object()})
    assert json.loads(target.read_text()) == {"old": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


# --- PartialSummary --------------------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_partial_summary_writes_at_most_every_n_seconds_marked_partial(tmp_path):
    clock = FakeClock()
    calls = []

    def build():
        calls.append(clock.t)
        return {"ticks": len(calls)}

    ps = PartialSummary(tmp_path / "summary.json", every_s=5.0, clock=clock)
    assert ps.update(build)  # the first call writes: a process killed early still leaves one
    assert json.loads((tmp_path / "summary.json").read_text()) == {"ticks": 1, "partial": True}
    for dt in (1.0, 2.0, 4.9):
        clock.t = 100.0 + dt
        assert not ps.update(build)
    assert calls == [100.0]  # build() is not called when no write is due
    clock.t = 105.0
    assert ps.update(build)
    clock.t = 106.0
    assert ps.update(build, force=True)
    assert json.loads((tmp_path / "summary.json").read_text()) == {"ticks": 3, "partial": True}
    ps.final({"ticks": 99, "partial": True})
    assert json.loads((tmp_path / "summary.json").read_text()) == {"ticks": 99}  # the final one carries no mark
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_partial_summary_rejects_a_non_positive_interval(tmp_path):
    with pytest.raises(ValueError, match="every_s"):
        PartialSummary(tmp_path / "s.json", every_s=0)


# --- --out checks ----------------------------------------------------------------------------


def test_foreign_files_definition(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / "notes.txt").write_text("mine")  # not a run file: ignored
    assert foreign_files(d, "simulate") == []
    (d / "summary.json").write_text(json.dumps({"component": "simulate"}))
    (d / "trajectory.npz").write_bytes(b"")
    assert foreign_files(d, "simulate") == []  # a rerun replaces its own files
    assert foreign_files(d, "swarm") == ["summary.json (of simulate)", "trajectory.npz"]
    (d / "sitl").mkdir()
    assert foreign_files(d, "simulate") == ["sitl"]
    (d / "summary.json").write_text("{not json")
    assert "summary.json (of an unknown run)" in foreign_files(d, "simulate")


def test_check_out_dir_cases(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutDirError, match="is a file"):
        check_out_dir(f, "simulate")
    with pytest.raises(OutDirError, match="is a file, so the folder cannot be created"):
        check_out_dir(f / "sub", "simulate")
    assert check_out_dir(tmp_path / "new" / "deep", "simulate") == tmp_path / "new" / "deep"
    assert not (tmp_path / "new").exists()  # checks only, creates nothing
    with pytest.raises(OutDirError, match="outside runs/"):
        default_out_dir("../x", "simulate")


def test_out_naming_a_file_is_refused_before_the_run(tmp_path):
    f = tmp_path / "results.txt"
    f.write_text("keep me")
    p = run("simulate", str(PAPER), "--out", str(f))  # the full 400 s paper run if not refused at once
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == [f"rdv-mav simulate: --out {f}: is a file, not a folder; "
                                             "name a folder (it is created if missing)"]  # fmt: skip
    assert f.read_text() == "keep me"
    for cmd in (["swarm", str(PAPER)], ["montecarlo", str(ROOT / "configs" / "montecarlo_paper.toml"), "--trials", "1"],
                ["replay", str(f)], ["plot", str(tmp_path)]):  # fmt: skip
        p = run(*cmd, "--out", str(f))
        assert p.returncode == 2 and "is a file" in p.stderr and "Traceback" not in p.stderr, (cmd, p.stderr)


def test_out_holding_another_runs_files_needs_force(tmp_path):
    out = tmp_path / "swarm_run"
    (out / "sitl").mkdir(parents=True)
    (out / "sitl" / "ground_truth.csv").write_text("t\n")
    (out / "summary.json").write_text(json.dumps({"component": "swarm"}))
    p = run("simulate", str(PAPER), "--duration", "0.2", "--out", str(out))
    assert p.returncode == 2
    assert "holds another run's files (sitl, summary.json (of swarm))" in p.stderr and "--force" in p.stderr
    assert json.loads((out / "summary.json").read_text()) == {"component": "swarm"}  # untouched
    p = run("simulate", str(PAPER), "--duration", "0.2", "--out", str(out), "--force", "--quiet")
    assert p.returncode == 0, p.stderr
    assert json.loads((out / "summary.json").read_text())["component"] == "simulate"
    # now a simulate folder (plus the swarm's leftovers); a rerun of simulate still needs --force for sitl/
    fresh = tmp_path / "sim_run"
    for _ in range(2):  # rerunning the same command into its own folder is allowed
        p = run("simulate", str(PAPER), "--duration", "0.2", "--out", str(fresh), "--quiet")
        assert p.returncode == 0, p.stderr
    p = run("montecarlo", str(ROOT / "configs" / "montecarlo_paper.toml"), "--trials", "1", "--out", str(fresh))
    assert p.returncode == 2 and "holds another run's files (figure.png, figure_centroid.png" in p.stderr, p.stderr


# --- swarm: a killed child --------------------------------------------------------------------


def _children(pid: int) -> dict[str, int]:
    """The swarm launcher's children by role (``sitl``, ``bridge3``), from /proc."""
    found = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) != pid:
            continue
        args = [a.decode() for a in argv if a]
        if "sitl" in args:
            found["sitl"] = int(d.name)
        elif "bridge" in args and "--vehicle" in args:
            found[f"bridge{args[args.index('--vehicle') + 1]}"] = int(d.name)
    return found


def test_swarm_reports_a_killed_bridge_and_writes_a_partial_summary(tmp_path):
    out = tmp_path / "swarm"
    proc = subprocess.Popen([sys.executable, "-m", "rdv_mav", "swarm", str(PAPER), "--duration", "600", "--out", str(out),
                             "--quiet", "--no-plots", *set_args(swarm_ports())], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        kids: dict[str, int] = {}
        while time.monotonic() < deadline and proc.poll() is None:
            kids = _children(proc.pid)
            t_sim = _last_time(out / "sitl" / "ground_truth.csv")
            if len(kids) == 6 and t_sim is not None and t_sim > 1.0:  # released and flying: every bridge ticking
                break
            time.sleep(0.2)
        assert len(kids) == 6, f"children not found: {kids}"
        os.kill(kids["bridge3"], signal.SIGKILL)  # a crash, not --kill-bridge fault injection
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    assert "rdv-mav swarm: stopped early: bridge3 was killed by SIGKILL" in stderr
    assert "summary.json is marked partial: bridge3: no summary (was killed by SIGKILL)" in stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and s["missing_summaries"] == ["bridge3"] and s["partial_summaries"] == []
    assert s["ended"]["bridge3"] == "was killed by SIGKILL"
    assert sorted(s["bridges"]) == ["1", "2", "4", "5"]
    assert "Traceback" not in stderr


# --- figures and the replay rate column (issue 13, item 5) ---------------------------------------


def test_spread_series_is_max_pairwise_and_distance_to_centroid():
    import numpy as np

    from rdv_mav.plotting.figure3 import spread_series

    x = np.array([[[0.0, 0, 0], [4, 0, 0], [0, 3, 0]], [[1e6, 0, 0], [1e6 + 1, 0, 0], [1e6 + 2, 0, 0]]])
    pmax, dc = spread_series(x)
    assert pmax.tolist() == [5.0, 2.0]  # metres of spread, however far the group has drifted
    c0 = np.array([4 / 3, 1.0, 0.0])
    assert dc[0] == pytest.approx([np.linalg.norm(p - c0) for p in x[0]])
    assert dc[1] == pytest.approx([1.0, 0.0, 1.0])


def test_simulate_draws_the_moving_frame_variant(tmp_path):
    out = tmp_path / "run"
    p = run("simulate", str(PAPER), "--duration", "2", "--out", str(out), "--quiet")
    assert p.returncode == 0, p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["figure"] == "figure.png" and s["figure_centroid"] == "figure_centroid.png"
    for name in ("figure.png", "figure_centroid.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "figure.png").read_bytes() != (out / "figure_centroid.png").read_bytes()


def test_replay_rate_of_a_burst_is_not_a_rate(tmp_path):
    from pymavlink.dialects.v20 import common  # MAVLINK20=1 is set by tests.sitl_harness, imported above

    from rdv_mav.replay.reader import pack_record
    from rdv_mav.replay.summary import MIN_RATE_COUNT, summarise

    m = common.MAVLink(None, srcSystem=1, srcComponent=1)
    t0 = 1_700_000_000_000_000
    recs = []
    for k in range(101):  # a steady 10 Hz heartbeat over 10 s
        recs.append((t0 + 100_000 * k, bytes(m.heartbeat_encode(2, 12, 0, 0, 4).pack(m))))
        m.seq = (m.seq + 1) % 256
    for k in range(3):  # three STATUSTEXT in one 2 ms burst
        recs.append((t0 + 5_000_000 + 1000 * k, bytes(m.statustext_encode(6, b"hello").pack(m))))
        m.seq = (m.seq + 1) % 256
    recs.sort()
    log = tmp_path / "burst.tlog"
    log.write_bytes(b"".join(pack_record(t, f) for t, f in recs))
    d = summarise(log).as_dict()
    st, hb = d["by_type"]["STATUSTEXT"], d["by_type"]["HEARTBEAT"]
    assert st["count"] == 3 < MIN_RATE_COUNT and st["rate_hz"] is None  # not "1000 Hz"
    assert st["log_rate_hz"] == pytest.approx(3 / 10.0)
    assert hb["rate_hz"] == pytest.approx(10.0) and hb["log_rate_hz"] == pytest.approx(101 / 10.0)
    p = run("replay", str(log), "--quiet")
    row = next(ln for ln in p.stdout.splitlines() if ln.strip().startswith("STATUSTEXT"))
    assert row.split()[3:5] == ["-", "0.3"], row


def test_the_sitl_can_use_the_run_folder_helpers_without_the_controller():
    # the SITL must not import the controller or the simulator (tests/test_layering.py)
    code = ("import sys, json; from rdv_mav.config.outdir import PartialSummary, write_json_atomic, check_out_dir; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('rdv_mav.simulation', 'rdv_mav.bridge', "
            "'rdv_mav.control.rendezvous')))))")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout) == []


def test_swarm_score_marks_partial_and_reads_only_this_launchs_children(tmp_path):
    from rdv_mav.swarm.launcher import score
    from tests.conftest import paper

    sc = paper()
    out = tmp_path / "swarm"
    bridge = {"component": "bridge", "phase": "run", "counters": {"ticks": 10, "setpoints_sent": 10}}
    for name, extra in [("bridge1", {}), ("bridge2", {"partial": True}), ("bridge4", {}), ("bridge5", {}),
                        ("bridge3-restart1", {}), ("bridge9-restart1", {})]:  # fmt: skip
        (out / name).mkdir(parents=True)
        (out / name / "summary.json").write_text(json.dumps({**bridge, **extra}))
    launch = {"children": {"sitl": -9, "bridge1": 0, "bridge2": -9, "bridge3": -9, "bridge3-restart1": 0, "bridge4": 0,
                           "bridge5": 0},
              "ended": {}, "faults": [{"killed": "bridge3"}, {"restarted": "bridge3-restart1"}]}  # fmt: skip
    s = score(sc, out, launch)
    # the SITL was killed (no summary); bridge2 left only its partial one; bridge3 was killed on purpose
    assert s["partial"] is True and s["missing_summaries"] == ["sitl"] and s["partial_summaries"] == ["bridge2"]
    assert sorted(s["bridges"]) == ["1", "2", "3-restart1", "4", "5"]  # not the stale bridge9-restart1
    assert s["bridges"]["2"]["partial"] is True
    assert json.loads((out / "summary.json").read_text())["partial"] is True


def test_atomic_summaries_get_a_normal_files_mode(tmp_path):
    """mkstemp's temporary files are 0600; a summary must be readable like any file the user writes."""
    import os

    from rdv_mav.config.outdir import write_json_atomic

    old = os.umask(0o022)
    try:
        p = write_json_atomic(tmp_path / "summary.json", {"a": 1})
    finally:
        os.umask(old)
    assert os.stat(p).st_mode & 0o777 == 0o644


def test_swarm_score_carries_the_sitls_timing_degraded_flag_and_the_last_line_says_so(tmp_path):
    """A realtime SITL that fell behind the wall clock (sim/pacing.py) marks the swarm run (D123)."""
    from rdv_mav.swarm.cli import _degraded
    from rdv_mav.swarm.launcher import score
    from tests.conftest import paper

    pacing = {"window_s": 1.0, "threshold": 0.98, "min": 0.41, "p5": 0.6, "median": 0.99,
              "seconds_below_threshold": 4.5, "warnings": 2, "windows": 300}  # fmt: skip
    for degraded in (True, False):
        out = tmp_path / f"swarm-{degraded}"
        (out / "sitl").mkdir(parents=True)
        (out / "sitl" / "summary.json").write_text(json.dumps({"component": "sitl", "clock": "realtime",
                                                               "timing_degraded": degraded, "realtime_pacing": pacing}))  # fmt: skip
        s = score(paper(), out, {"children": {"sitl": 0}, "ended": {}, "faults": []})
        assert s["timing_degraded"] is degraded and s["realtime_pacing"] == pacing
        note = _degraded(s)
        assert ("TIMING DEGRADED" in note and "4.5 s" in note and "min 0.41" in note) if degraded else note == ""
