"""Progress on long commands (issue 13, item 6): rdv_mav/progress.py and the lines each command
prints, checked on the real CLI in a subprocess (stderr is a pipe there: plain lines, no ``\\r``)."""

from __future__ import annotations

import io
import subprocess
import sys

import pytest

from rdv_mav.montecarlo.runner import StudyProgress
from rdv_mav.progress import Progress, hms
from tests.conftest import PAPER, ROOT
from tests.sitl_harness import free_port_block

MC = ROOT / "configs" / "montecarlo_paper.toml"


def run(*args, timeout=300, cwd=ROOT):
    # bytes, decoded here: text=True would turn a "\r" into "\n" and hide it
    p = subprocess.run([sys.executable, "-m", "rdv_mav", *args], cwd=cwd, capture_output=True, timeout=timeout)
    return subprocess.CompletedProcess(p.args, p.returncode, p.stdout.decode(), p.stderr.decode())


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


# --- the module --------------------------------------------------------------------------------


def test_plain_lines_at_most_every_n_seconds_when_not_a_terminal():
    clock, out = FakeClock(), io.StringIO()
    p = Progress("x", stream=out, every_s=5.0, clock=clock)
    assert p.update("a")  # the first one is shown
    clock.t = 4.9
    assert not p.update("b")
    assert p.update("c", force=True)
    clock.t = 9.8
    assert not p.update("d")  # 4.9 s after the forced one
    clock.t = 10.0
    assert p.update("e")
    p.phase("done")
    assert out.getvalue() == "[x] a\n[x] c\n[x] e\n[x] done\n"


def test_terminal_lines_are_rewritten_in_place_and_ended_before_a_phase():
    out = Tty()
    p = Progress("x", stream=out, clock=FakeClock())
    p.update("long line")
    p.update("short")
    p.phase("next")
    assert out.getvalue() == "\r[x] long line\r[x] short    \n[x] next\n"


def test_quiet_prints_nothing():
    out = io.StringIO()
    p = Progress("x", stream=out, enabled=False)
    p.phase("a")
    assert not p.update("b", force=True)
    p.close()
    assert out.getvalue() == ""


def test_eta_and_hms():
    clock = FakeClock()
    p = Progress("x", stream=io.StringIO(), clock=clock)
    clock.t = 30.0
    assert p.eta(0.25) == "1m30s" and p.eta(0.0) == "?" and p.eta(1.0) == "0s"
    assert hms(3725) == "1h02m" and hms(42) == "42s" and hms(float("inf")) == "?"


def test_study_progress_counts_trials_only_when_they_are_done():
    out = io.StringIO()
    clock = FakeClock()
    # batched: the chunk's 4 trials are integrated together, none is done before the chunk ends
    sp = StudyProgress(Progress("montecarlo", stream=out, every_s=1e9, clock=clock), 4, 0, 4, sequential=False)
    clock.t = 10.0
    sp.chunk(0, 0.5, 4)
    sp.finished(0, 4, 1)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("[montecarlo] 0/4 trials done (0.0 %), 4 running (50 % simulated)") and "ETA 10s" in lines[0]
    assert lines[1].startswith("[montecarlo] 4/4 trials done (100.0 %), 1 not converged")
    # per-vehicle: trials run one after another; each one finished forces a line
    out2 = io.StringIO()
    sp = StudyProgress(Progress("montecarlo", stream=out2, every_s=1e9, clock=clock), 3, 0, 3, sequential=True)
    sp.chunk(0, 0.1, 3)  # first line (always shown)
    sp.chunk(0, 0.2, 3)  # nothing new: not shown
    sp.chunk(0, 1 / 3, 3)  # trial 0 done
    sp.chunk(0, 2 / 3, 3)  # trial 1 done
    sp.finished(0, 3, 0)
    done = [ln.split(" trials")[0] for ln in out2.getvalue().splitlines()]
    assert done == ["[montecarlo] 0/3", "[montecarlo] 1/3", "[montecarlo] 2/3", "[montecarlo] 3/3"]


def test_a_chunk_report_arriving_after_its_results_is_not_counted_again():
    """With pool workers a chunk's last progress report and its results come back on different
    queues: the report can arrive second. Seen in a suite run as '6/4 trials done (150.0 %)'."""
    out = io.StringIO()
    sp = StudyProgress(Progress("montecarlo", stream=out, every_s=1e9, clock=FakeClock()), 4, 0, 4, sequential=True)
    sp.chunk(0, 0.5, 2)
    sp.chunk(2, 0.5, 2)
    sp.finished(0, 2, 0)
    sp.chunk(0, 1.0, 2)  # late: chunk 0 is already counted
    sp.finished(2, 2, 0)
    sp.chunk(2, 1.0, 2)
    counts = [int(ln.split("] ")[1].split("/")[0]) for ln in out.getvalue().splitlines()]
    assert max(counts) == 4 and counts[-1] == 4, out.getvalue()


# --- the commands ------------------------------------------------------------------------------


def progress_lines(stderr: str, label: str) -> list[str]:
    assert "\r" not in stderr  # not a terminal: plain lines only
    return [ln for ln in stderr.splitlines() if ln.startswith(f"[{label}]")]


def test_simulate_progress_and_quiet(tmp_path):
    p = run("simulate", str(PAPER), "--duration", "1", "--out", str(tmp_path / "a"))
    assert p.returncode == 0, p.stderr
    lines = progress_lines(p.stderr, "simulate")
    assert lines[0] == "[simulate] 5 vehicles, 1 s simulated at 250 Hz (per-vehicle engine)"
    assert lines[-1].startswith("[simulate] simulated in ") and lines[-1].endswith(f"writing {tmp_path / 'a'}/")
    q = run("simulate", str(PAPER), "--duration", "1", "--out", str(tmp_path / "b"), "--quiet")
    assert q.returncode == 0 and q.stderr == ""


def test_montecarlo_progress_per_trial_with_eta_and_quiet(tmp_path):
    # per-vehicle engine in this process: the trials of the one chunk run in turn, each reported
    args = ["montecarlo", str(MC), "--trials", "3", "--duration", "2", "--set", "montecarlo.min_hold_s=1", "--workers", "1",
            "--engine", "per-vehicle", "--chunk-size", "3", "--no-plots"]  # fmt: skip
    p = run(*args, "--out", str(tmp_path / "a"))
    assert p.returncode == 0, p.stderr
    lines = progress_lines(p.stderr, "montecarlo")
    assert lines[0].startswith("[montecarlo] running 3 trial(s) of 3 in 1 chunk(s) of up to 3 on 1 worker(s)")
    for k in (1, 2, 3):
        assert any(ln.startswith(f"[montecarlo] {k}/3 trials done") and "ETA" in ln for ln in lines), lines
    q = run(*args, "--out", str(tmp_path / "b"), "--quiet")
    assert q.returncode == 0 and "[montecarlo]" not in q.stderr, q.stderr


@pytest.fixture(scope="module")
def swarm_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("progress") / "swarm"
    b, o, g = free_port_block(10)
    sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}", f"bridge.neighbour_port_base={o + 5}"]
    p = run("swarm", str(PAPER), "--duration", "1", "--quiet", "--no-plots", "--out", str(out), *[a for s in sets for a in ("--set", s)])
    assert p.returncode == 0, p.stderr
    assert "[swarm] t =" not in p.stderr  # --quiet: no progress lines (events still shown)
    return out


def test_replay_check_progress_per_phase_and_quiet(swarm_run):
    tlog = swarm_run / "bridge2" / "bridge.tlog"
    p = run("replay", str(tlog), "--check")
    assert p.returncode == 0, p.stderr
    lines = progress_lines(p.stderr, "replay")
    assert lines[0].startswith(f"[replay] reading {tlog} (")
    assert lines[1].startswith("[replay] read ") and " records in " in lines[1]
    assert lines[2] == "[replay] re-executing the bridge from its log and comparing its setpoints"
    assert lines[3].startswith("[replay] re-executed in ")
    q = run("replay", str(tlog), "--check", "--quiet")
    assert q.returncode == 0 and "[replay]" not in q.stderr


def test_plot_progress_per_phase_and_quiet(swarm_run, tmp_path):
    p = run("plot", str(swarm_run), "--out", str(tmp_path / "a"))
    assert p.returncode == 0, p.stderr
    lines = progress_lines(p.stderr, "plot")
    assert lines[0].startswith(f"[plot] reading {swarm_run / 'sitl' / 'ground_truth.csv'} (")
    assert lines[1].startswith("[plot] drawing figure3.png (")
    assert [ln.split(":")[0] for ln in lines[2:7]] == [f"[plot] reading bridge log {k}/5" for k in range(1, 6)]
    assert lines[7] == "[plot] drawing timing.png"
    q = run("plot", str(swarm_run), "--out", str(tmp_path / "b"), "--quiet")
    assert q.returncode == 0 and "[plot]" not in q.stderr


def test_montecarlo_progress_from_pool_workers(tmp_path):
    # two worker processes: progress comes back through the pool's queue; finished trials always shown
    p = run("montecarlo", str(MC), "--trials", "4", "--duration", "2", "--set", "montecarlo.min_hold_s=1", "--workers", "2",
            "--engine", "per-vehicle", "--chunk-size", "2", "--no-plots", "--out", str(tmp_path / "a"))  # fmt: skip
    assert p.returncode == 0, p.stderr
    lines = progress_lines(p.stderr, "montecarlo")
    assert lines[0].startswith("[montecarlo] running 4 trial(s) of 4 in 2 chunk(s) of up to 2 on 2 worker(s)")
    assert lines[-1].startswith("[montecarlo] 4/4 trials done (100.0 %)") and "ETA 0s" in lines[-1]


def test_montecarlo_progress_on_a_terminal_is_rewritten_in_place(tmp_path):
    import os
    import pty

    master, slave = pty.openpty()
    args = [sys.executable, "-m", "rdv_mav", "montecarlo", str(MC), "--trials", "2", "--duration", "2", "--set",
            "montecarlo.min_hold_s=1", "--workers", "1", "--engine", "per-vehicle", "--no-plots", "--out", str(tmp_path / "a")]  # fmt: skip
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    got = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        got += chunk
    os.close(master)
    assert proc.wait(timeout=120) == 0
    text = got.decode()
    assert "\r[montecarlo] 1/2 trials done" in text and "\r[montecarlo] 2/2 trials done" in text, text


def test_quiet_progress_still_says_an_eta_over_an_hour_once():
    """--quiet never hides an ETA over an hour (issue 21): one note, after the rate has settled."""
    out = io.StringIO()
    clock = FakeClock()
    p = Progress("swarm", stream=out, enabled=False, clock=clock)
    clock.t = 2.0
    assert p.eta(0.0001) != "?" and out.getvalue() == ""  # too early to trust the rate
    clock.t = 10.0
    p.update(f"t = 1 s, ETA {p.eta(0.001)}")  # 8 s for 0.09 % since the first progress: 2h28m left
    p.eta(0.001)
    lines = out.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("[swarm] note: about 2h28m left") and "--quiet" in lines[0]
    quiet_short = Progress("swarm", stream=(o2 := io.StringIO()), enabled=False, clock=clock)
    clock.t = 20.0
    quiet_short.eta(0.5)  # 10 s more: nothing to say
    assert o2.getvalue() == ""


def test_a_slow_start_with_no_progress_is_not_a_long_eta():
    """A swarm mission from the ground makes no simulated progress until the release (take-off,
    start agreement): 16 s for 0.24 % would be "1h48m left"; the rate since progress began is not."""
    out = io.StringIO()
    clock = FakeClock()
    p = Progress("swarm", stream=out, enabled=False, clock=clock)
    clock.t = 16.0
    p.eta(0.0024)
    for k in range(1, 30):
        clock.t = 16.0 + k
        p.eta(0.0024 + 0.02 * k)  # 2 % a second from now on: under a minute left
    assert out.getvalue() == ""
    assert p.eta(0.0024 + 0.02 * 29) == "21s"
