"""A realtime SITL says when it falls behind the wall clock (issue 21, item 4; D123).

The meter is fed synthetic (wall, simulated) times, so its rules are checked without any clock;
the process test stops a real realtime SITL with SIGSTOP/SIGCONT bursts (CPU starvation) and reads
the warning and the summary. No assertion depends on how fast this machine is.
"""

from __future__ import annotations

import os
import signal
import time

from sim.pacing import PacingMeter
from tests.sitl_harness import sitl


def feed(m: PacingMeter, wall0: float, wall1: float, factor: float, sim0: float, step: float = 0.01) -> float:
    """Samples from ``wall0`` to ``wall1`` with simulated time advancing ``factor`` x wall; the last sim time."""
    t, s = wall0, sim0
    while t < wall1 - 1e-12:
        m.sample(t, s)
        t += step
        s += factor * step
    return s


def test_a_run_that_keeps_up_has_no_warning_and_reports_its_factor():
    warnings: list[str] = []
    m = PacingMeter(1.0, warnings.append)
    feed(m, 0.0, 10.0, 1.0, 0.0)
    r = m.report()
    assert warnings == [] and not m.degraded
    assert r is not None and abs(r["median"] - 1.0) < 1e-6 and abs(r["min"] - 1.0) < 1e-6
    assert r["seconds_below_threshold"] == 0.0 and r["warnings"] == 0 and r["windows"] > 80


def test_the_factor_is_relative_to_the_configured_speed():
    m = PacingMeter(2.0, lambda s: None)
    feed(m, 0.0, 5.0, 2.0, 0.0)  # 2 simulated s per wall s at --speed 2: on time
    assert not m.degraded and abs(m.report()["median"] - 1.0) < 1e-6  # type: ignore[index]


def test_falling_behind_for_longer_than_the_window_warns_once_per_episode():
    warnings: list[str] = []
    m = PacingMeter(1.0, warnings.append)
    s = feed(m, 0.0, 3.0, 1.0, 0.0)
    s = feed(m, 3.0, 6.0, 0.5, s)  # 3 s at half speed: one warning, not one per sample
    assert len(warnings) == 1 and "behind the wall clock: realtime factor 0." in warnings[0]
    s = feed(m, 6.0, 9.0, 1.0, s)  # recovers
    s = feed(m, 9.0, 12.0, 0.4, s)  # a second episode
    assert len(warnings) == 2 and m.degraded
    r = m.report()
    assert r is not None and r["warnings"] == 2 and r["min"] < 0.45 and r["p5"] < 0.98 and r["median"] > 0.4
    assert 4.0 < r["seconds_below_threshold"] < 7.0  # about 3 s per episode, the window's lag either side


def test_slow_but_above_the_threshold_does_not_warn():
    warnings: list[str] = []
    m = PacingMeter(1.0, warnings.append)
    s = feed(m, 0.0, 3.0, 1.0, 0.0)
    feed(m, 3.0, 8.0, 0.985, s)
    assert warnings == [] and not m.degraded and m.report()["seconds_below_threshold"] == 0.0  # type: ignore[index]


def test_below_for_less_than_the_window_does_not_warn():
    warnings: list[str] = []
    m = PacingMeter(1.0, warnings.append, window_s=1.0)
    s = feed(m, 0.0, 3.0, 1.0, 0.0)
    s = feed(m, 3.0, 3.04, 0.0, s)  # 40 ms without progress: the window is below 0.98 while it holds them
    feed(m, 3.04, 8.0, 1.0, s)
    assert warnings == [] and not m.degraded and 0 < m.report()["seconds_below_threshold"] <= 1.1  # type: ignore[index]


def test_a_stopped_process_is_seen_when_it_runs_again():
    """No sample while stopped: the first one after the stop covers it (the window holds the gap)."""
    warnings: list[str] = []
    m = PacingMeter(1.0, warnings.append)
    s = feed(m, 0.0, 3.0, 1.0, 0.0)
    feed(m, 5.0, 6.0, 1.0, s)  # 2 s of wall time with no step at all, then on time again
    assert m.degraded and m.report()["seconds_below_threshold"] >= 2.0  # type: ignore[index]


def test_a_starved_realtime_sitl_warns_and_marks_its_summary(tmp_path):
    """SIGSTOP/SIGCONT bursts (1.5 s stopped, 1 s running, three times) on a realtime SITL with its
    vehicles frozen (nothing released: the factor is measured from the first step anyway)."""
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        time.sleep(1.5)
        for _ in range(3):
            os.kill(sp.proc.pid, signal.SIGSTOP)
            time.sleep(1.5)
            os.kill(sp.proc.pid, signal.SIGCONT)
            time.sleep(1.0)
        assert sp.stop() == 0
    s = sp.summary()
    log = "".join(sp.stderr_lines)
    assert s["release_time_s"] is None  # never released: measured all the same
    assert s["timing_degraded"] is True, s["realtime_pacing"]
    p = s["realtime_pacing"]
    assert p["warnings"] >= 1 and p["min"] < 0.98 and p["seconds_below_threshold"] >= 3.0
    assert "warning: behind the wall clock" in log


def test_vehicles_on_the_ground_have_a_realtime_factor(tmp_path):
    """``realtime_factor_since_release`` was null when the vehicles start on the ground (released at boot)."""
    with sitl(tmp_path, "disturbances.enabled=false", "sitl.start_on_ground=true", "sitl.ground.enabled=true") as sp:
        time.sleep(2.0)
    s = sp.summary()
    assert s["release_time_s"] == 0.0 and s["realtime_factor_since_release"] is not None
    assert s["realtime_factor_since_release"] > 0 and s["realtime_pacing"]["windows"] >= 5
