"""rdv_swarm with rdv-mav bridges in lockstep (D182): a real bridge process per vehicle, the test
driving simulated time. Before the release the kit ticks on the wall clock while the bridges arm
and switch to OFFBOARD; then every tick waits for each bridge's answer, so what crosses the links
after the release repeats from run to run (the bridges' frames byte for byte), and a link's loss is the link's seeded
choice, not the machine's."""

from __future__ import annotations

import hashlib

import pytest

from rdv_mav.testing import EventKind, assert_event


def _flight(rdv_swarm, seconds: float) -> tuple[object, float, str]:
    sim = rdv_swarm(vehicles=2, bridges=True, clock="lockstep", seed=1)
    sim.run_until(lambda: all(sim.truth(k).released for k in (1, 2)), 60.0, what="both bridges flying")  # wall-paced
    t0 = sim.t
    sim.link(2).set(loss=0.3, direction="up")  # bridge 2's answers cross a lossy link
    sim.advance(seconds)
    # the bridges' frames whole; the vehicles' without sequence number and checksum (the SITL's sequence
    # counts what it sent before the release too, which the wall-paced warm-up decides)
    frames = [r.frame if r.direction == "to_vehicle" else r.frame[7:-2] for r in sim.capture.between(t0, sim.t).timeline()]
    return sim, t0, hashlib.sha256(b"|".join(frames)).hexdigest()


def test_bridges_in_lockstep_answer_every_tick_and_repeat(rdv_swarm):
    sim, t0, digest = _flight(rdv_swarm, 1.0)
    assert t0 == pytest.approx(sim.sitl.cfg.lockstep_release_s + sim.tick_s)  # released at sitl.lockstep_release_s
    ticks = [round(t0 + k * sim.tick_s, 6) for k in range(round((sim.t - t0) / sim.tick_s))]
    for k in (1, 2):
        assert_event(sim, EventKind.RELEASED, vehicle=k)
        sent = sim.capture.of_vehicle(k).to_vehicle.between(t0, sim.t)
        stamps = [m.time_boot_ms for _, m in sent.messages("SET_ATTITUDE_TARGET")]
        assert [round(r.t_s, 6) for r in sent.timeline(["SET_ATTITUDE_TARGET"])] == ticks  # one answer per tick, at it
        assert stamps == [round(t * 1000) for t in ticks]  # stamped with the tick it answers
    got = sim.capture_at_vehicle.of_vehicle(2).to_vehicle.between(t0, sim.t).count("SET_ATTITUDE_TARGET")
    assert 0.6 * len(ticks) < got < 0.8 * len(ticks)  # the link lost ~30 % of bridge 2's answers ...
    assert sim._lockstep.lost == [0, 0]  # ... which the bridge did send: no tick waited in vain
    assert sim.capture.of_vehicle(1).from_vehicle.between(t0, sim.t).count("MSGID_44100") > 0  # 2's state, by radio
    sim.close()
    _, _, again = _flight(rdv_swarm, 1.0)
    assert again == digest  # everything that crossed both links after the release, byte for byte
