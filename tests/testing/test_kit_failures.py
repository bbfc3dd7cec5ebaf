"""The assertion helpers fail when they should, with messages that say what, where and when."""

from __future__ import annotations

import pytest

from rdv_mav.testing import (
    EventKind,
    SimTimeout,
    assert_event,
    assert_latency,
    assert_max_gap,
    assert_mode,
    assert_no_event,
    assert_rate,
    assert_stays_within,
)
from tests.testing.offboard import OffboardClient


@pytest.fixture
def flown(rdv_sim):
    """A PX4 vehicle flown for 1 s, then 0.5 s with setpoints stopped, downlink delayed 20 ms."""
    sim = rdv_sim(personality="px4", seed=5)
    c = OffboardClient(sim)
    c.take_off_px4()
    sim.link(1).set(delay_ms=20, direction="down")
    sim.advance(1.0)
    c.sending = False
    sim.advance(0.5)
    return sim


def test_rate_and_gap_messages(flown):
    sim = flown
    up = sim.capture.to_vehicle
    with pytest.raises(AssertionError) as e:
        assert_rate(up, "SET_ATTITUDE_TARGET", 100.0, tol=0.05)
    msg = str(e.value)
    assert "SET_ATTITUDE_TARGET rate (every vehicle, sent by the client): 50.000 Hz, expected 100 Hz ± 5% (95.000 .. 105.000 Hz)" in msg
    last = up.times("SET_ATTITUDE_TARGET")[-1]
    assert f"longest gap {sim.t - last:.3f} s (t = {last:.3f} .. {sim.t:.3f} s)" in msg
    with pytest.raises(AssertionError) as e:
        assert_max_gap(up, "SET_ATTITUDE_TARGET", 0.1)  # the stop shows as a gap up to now
    assert f"{sim.t - last:.3f} s from t = {last:.3f} to {sim.t:.3f} s, expected <= 0.1 s" in str(e.value)
    with pytest.raises(AssertionError, match="COMMAND_LONG .*no message at all"):
        assert_max_gap(up.between(sim.t - 0.2, None), "COMMAND_LONG", 1.0)
    assert_max_gap(up.between(None, sim.t - 0.5), "SET_ATTITUDE_TARGET", 0.021)  # and passes when it should


def test_latency_event_mode_and_truth_messages(flown):
    sim = flown
    att = sim.capture.from_vehicle.between(sim.t - 1.0, None)
    assert abs(att.latency("ATTITUDE").p95_s - 0.020) < 1e-9
    with pytest.raises(AssertionError, match=r"ATTITUDE latency \(every vehicle, received by the client\): p95 20.0 ms, expected <= 10.0 ms"):
        assert_latency(att, "ATTITUDE", p95_s=0.010)
    assert_latency(att, "ATTITUDE", max_s=0.020)
    with pytest.raises(AssertionError, match="(?s)expected a mode AUTO.LAND event of vehicle 1, none happened .*mode HOLD -> OFFBOARD"):
        assert_event(sim, EventKind.MODE, vehicle=1, value="AUTO.LAND")
    with pytest.raises(AssertionError, match="expected no armed event of any vehicle, got 1: t = 1.00. s vehicle 1: armed"):
        assert_no_event(sim, "armed")
    with pytest.raises(AssertionError, match="vehicle 1 is in OFFBOARD, expected POSCTL"):
        assert_mode(sim, "POSCTL")
    with pytest.raises(AssertionError, match=r"vehicle 1 left a 0.001 m sphere .* away at t = "):
        assert_stays_within(sim, 0.001, since_s=1.0)


def test_run_until_timeout_message(flown):
    sim = flown
    with pytest.raises(SimTimeout) as e:
        sim.run_until(lambda: sim.mode(1) == "AUTO.LAND", 0.2, what="landing")
    msg = str(e.value)
    assert msg.startswith("landing: still false after 0.2 s of simulated time")
    assert "vehicle 1: mode " in msg and "armed" in msg and "last events:" in msg
    assert isinstance(e.value, AssertionError)
