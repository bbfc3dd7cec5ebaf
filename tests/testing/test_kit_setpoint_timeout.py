"""The kit on simulated time: when a user's setpoints stop, the vehicle's failsafe/hold timing is
seen exactly, in milliseconds of wall time, and repeats run for run (fixture rdv_sim, real UDP)."""

from __future__ import annotations

import time

from rdv_mav.testing import (
    EventKind,
    assert_event,
    assert_max_gap,
    assert_mode,
    assert_no_event,
    assert_stays_within,
)
from tests.testing.offboard import ARDU_GUIDED, OffboardClient


def _px4_loss(rdv_sim) -> tuple[float, list]:
    sim = rdv_sim(personality="px4", seed=3)
    c = OffboardClient(sim)
    c.take_off_px4()
    sim.advance(1.0)
    c.sending = False
    t_stop = sim.t
    sim.run_until(lambda: sim.mode(1) != "OFFBOARD", 3.0, what="PX4 leaves OFFBOARD")
    e = assert_event(sim, EventKind.MODE, vehicle=1, value="POSCTL", after_s=t_stop)
    assert_event(sim, EventKind.FAILSAFE, vehicle=1, after_s=t_stop)
    return e.t_s - t_stop, [(ev.t_s, ev.kind, ev.value) for ev in sim.events]


def test_px4_offboard_loss_on_simulated_time(rdv_sim):
    w0 = time.perf_counter()
    delay, events = _px4_loss(rdv_sim)
    wall = time.perf_counter() - w0
    # COM_OF_LOSS_T 1.0 s + PX4's failsafe delay 0.4 s (docs/sitl.md), on the 4 ms tick
    assert 1.38 <= delay <= 1.42, delay
    delay2, events2 = _px4_loss(rdv_sim)
    assert (delay2, events2) == (delay, events)  # same seed, same run: deterministic whatever the load
    assert wall < 30.0  # generous: the point is simulated time, not speed (measured ~0.4 s)


def test_ardupilot_guided_holds_after_guid_timeout(rdv_sim):
    sim = rdv_sim(personality="ardupilot", seed=1)
    c = OffboardClient(sim)
    sim.advance(0.2)
    c.command(176, 1, ARDU_GUIDED)  # DO_SET_MODE GUIDED (position ready at once: sitl.ekf_position_ready_s = 0)
    sim.run_until(lambda: sim.mode(1) == "GUIDED", 1.0)
    c.m.mav.param_set_send(c.sysid, 1, b"GUID_OPTIONS", 8, 9)  # thrust is thrust (autopilot-facts: ArduCopter)
    c.m.mav.param_set_send(c.sysid, 1, b"ATC_ANGLE_BOOST", 0, 9)
    c.command(400, 1)
    sim.run_until(lambda: sim.armed(1) and sim.truth(1).released, 2.0, what="armed and flying GUIDED setpoints")
    sim.advance(1.0)
    c.sending = False
    t_stop = sim.t
    sim.advance(8.0)  # GUID_TIMEOUT 3 s, then level and hold the altitude, still in GUIDED
    assert_mode(sim, "GUIDED")
    assert_no_event(sim, EventKind.MODE, vehicle=1, after_s=t_stop)
    assert_no_event(sim, EventKind.DISARMED, vehicle=1)
    assert_stays_within(sim, 0.5, since_s=t_stop + 4.0)
    gap = sim.capture.to_vehicle
    assert_max_gap(gap.between(None, t_stop), "SET_ATTITUDE_TARGET", 0.021)
