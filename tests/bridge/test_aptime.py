"""The realtime bridge's duration clock and its drift to the autopilot's clock (rdv_mav/bridge/link/aptime.py,
D191): pure, fed synthetic (monotonic, time_boot_ms) pairs."""

from __future__ import annotations

from rdv_mav.bridge.link.aptime import AutopilotTime


def test_follows_the_autopilot_not_the_wall_clock():
    a = AutopilotTime(extrapolate_s=0.1)
    a.now(100.0, 5000)
    for k in range(1, 201):  # 20 s of bridge time, 10 s of autopilot time (a SITL at half speed)
        a.now(100.0 + 0.1 * k, 5000 + 50 * k)
    assert abs(a.value - 10.0) < 0.11 and abs(a.behind_s - 10.0) < 1e-9
    assert a.degraded and a.report()["rate"] == 0.5


def test_in_step_with_the_wall_clock_it_is_not_degraded():
    a = AutopilotTime()
    for k in range(0, 301):
        a.now(10.0 + 0.01 * k, 1000 + 10 * k + (3 if k % 7 == 0 else 0))  # a few ms of arrival jitter
    assert abs(a.value - 3.0) < 0.02 and not a.degraded


def test_a_silent_autopilot_stops_it_after_the_extrapolation():
    a = AutopilotTime(extrapolate_s=0.1)
    a.now(0.0, 1000)
    a.now(1.0, 2000)
    assert a.now(5.0, 2000) == 1.1  # 4 s without a stamp: 0.1 s of it counted
    assert a.max_behind_s == 4.0 and a.degraded
    assert a.now(5.5, 6500) == 5.5  # the autopilot caught up: back on its clock
    assert a.degraded  # it fell behind once: the run says so


def test_before_any_stamp_it_is_the_bridge_clock_and_never_jumps():
    a = AutopilotTime()
    assert a.now(50.0, 0) == 0.0 and a.now(52.0, 0) == 2.0  # e.g. a health timeout counts without telemetry
    assert a.now(53.0, 987_654) == 3.0  # the first stamp: continuous, whatever its value
    assert a.now(53.5, 988_154) == 3.5
    v = a.now(53.6, 100)  # a stamp going back (an autopilot reboot): never backwards
    assert v >= 3.5
