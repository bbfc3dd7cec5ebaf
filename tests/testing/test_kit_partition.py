"""A 2 s partition of the whole link: PX4's offboard-loss failsafe engages inside it, and PX4
returns to OFFBOARD by itself once setpoints get through again (docs/sitl.md)."""

from __future__ import annotations

from rdv_mav.testing import EventKind, assert_event, assert_max_gap
from tests.testing.offboard import OffboardClient


def test_partition_triggers_failsafe_and_recovery(rdv_sim):
    sim = rdv_sim(personality="px4", seed=2)
    c = OffboardClient(sim)
    c.take_off_px4()
    sim.advance(0.5)
    t1 = sim.t
    sim.link(1).partition(2.0)
    sim.advance(4.0)
    fs = assert_event(sim, EventKind.MODE, vehicle=1, value="POSCTL", after_s=t1, before_s=t1 + 2.0)
    assert 1.3 < fs.t_s - t1 < 1.5
    back = assert_event(sim, EventKind.MODE, vehicle=1, value="OFFBOARD", after_s=t1 + 2.0)
    assert back.t_s - (t1 + 2.0) < 1.1
    assert sim.mode(1) == "OFFBOARD"
    # both directions were down: the client heard nothing for 2 s, then everything again
    down = sim.capture.from_vehicle
    g = down.max_gap("ATTITUDE")
    assert abs(g.length_s - 2.0) < 0.02 and abs(g.start_s - t1) < 0.02
    assert_max_gap(down.between(t1 + 2.1, sim.t), "ATTITUDE", 0.0125)  # 100 Hz on the 4 ms tick: 8 or 12 ms apart
    at_vehicle = sim.capture_at_vehicle.to_vehicle
    assert at_vehicle.between(t1 + 0.01, t1 + 2.0).count("SET_ATTITUDE_TARGET") == 0
    assert sim.capture.to_vehicle.between(t1, t1 + 2.0).count("SET_ATTITUDE_TARGET") >= 99  # the client kept sending
    assert sim.link(1).counters("up").lost_partition >= 99
    assert c.seen["COMMAND_ACK"] == 2
