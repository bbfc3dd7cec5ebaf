"""rdv_swarm: the user's own process per vehicle, on the realtime clock; every process and socket
is gone after close."""

from __future__ import annotations

import sys
from pathlib import Path

from rdv_mav.testing import EventKind, assert_event, assert_max_gap

SCRIPT = Path(__file__).with_name("user_process.py")


def test_a_process_per_vehicle(rdv_swarm):
    sim = rdv_swarm(vehicles=2, command=[sys.executable, str(SCRIPT), "{url}", "{sysid}"], speed=2.0)
    # wall-clock processes: a generous simulated timeout, the check is that each flies, not how fast
    sim.run_until(lambda: all(sim.mode(k) == "OFFBOARD" and sim.armed(k) for k in (1, 2)), 60.0, what="both in OFFBOARD")
    t0 = sim.t
    sim.advance(1.0)
    for k in (1, 2):
        assert_event(sim, EventKind.RELEASED, vehicle=k)
        assert sim.truth(k).released
        assert_max_gap(sim.capture.of_vehicle(k).from_vehicle, "HEARTBEAT", 1.01)
        assert sim.capture.of_vehicle(k).to_vehicle.between(t0, sim.t).count("SET_ATTITUDE_TARGET") > 0
    procs = list(sim._processes)
    assert len(procs) == 2 and all(p.alive() for p in procs)
    sim.close()
    assert not any(p.alive() for p in procs)
    assert all(lk.client_sock.fileno() == -1 for lk in sim._links)
