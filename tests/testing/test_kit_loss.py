"""Burst loss on the uplink, through the kit's link: the user's code still sends at 50 Hz, the
vehicle gets about 80 % of it in bursts, stays in OFFBOARD, and the run repeats exactly."""

from __future__ import annotations

from rdv_mav.testing import EventKind, assert_max_gap, assert_no_event, assert_rate
from tests.testing.offboard import OffboardClient


def _fly(rdv_sim, seed: int):
    sim = rdv_sim(personality="px4", seed=seed)
    c = OffboardClient(sim)
    c.take_off_px4()
    t0 = sim.t
    sim.link(1).set(burst_loss=0.2, burst_length=4, direction="up")
    sim.advance(10.0)
    return sim, c, t0


def test_offboard_survives_20_percent_burst_loss(rdv_sim):
    sim, c, t0 = _fly(rdv_sim, 7)
    sent = sim.capture.to_vehicle.between(t0, sim.t)
    got = sim.capture_at_vehicle.to_vehicle.between(t0, sim.t)
    assert_rate(sent, "SET_ATTITUDE_TARGET", 50.0, tol=0.02)  # the user's code kept its rate
    r = assert_rate(got, "SET_ATTITUDE_TARGET", 40.0, tol=0.15)  # 20 % lost on the way
    assert r < 45.0
    gap = got.max_gap("SET_ATTITUDE_TARGET")
    assert 0.06 < gap.length_s < 1.0  # bursts of several packets, never as long as COM_OF_LOSS_T
    assert_no_event(sim, EventKind.MODE, vehicle=1, after_s=t0)
    assert_no_event(sim, EventKind.FAILSAFE, vehicle=1)
    k = sim.link(1).counters("up")
    assert k.lost_burst > 50 and k.lost_random == 0
    assert sim.link(1).counters("down").lost() == 0
    # telemetry was not impaired: the client read PX4's ATTITUDE at 100 Hz all along
    assert_rate(sim.capture.from_vehicle.between(t0, sim.t), "ATTITUDE", 100.0, tol=0.02)
    assert_max_gap(sim.capture.from_vehicle.between(t0, sim.t), "HEARTBEAT", 1.01)
    assert c.seen["ATTITUDE"] > 1000


def test_loss_is_deterministic_with_a_seed(rdv_sim):
    a = _fly(rdv_sim, 7)[0].capture_at_vehicle.to_vehicle.times("SET_ATTITUDE_TARGET")
    b = _fly(rdv_sim, 7)[0].capture_at_vehicle.to_vehicle.times("SET_ATTITUDE_TARGET")
    c = _fly(rdv_sim, 8)[0].capture_at_vehicle.to_vehicle.times("SET_ATTITUDE_TARGET")
    assert a == b
    assert a != c
