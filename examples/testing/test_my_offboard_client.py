"""Copy me: integration tests of YOUR pymavlink offboard client against the bundled SITL.

Needs only ``pip install rdv-mav`` (the ``rdv_sim`` fixture comes with it). Everything runs on
simulated time in lockstep: a 10 s flight takes about a second of wall time and gives the same
result every run. Walkthrough: docs/testing-your-code.md.
"""

from pymavlink import mavutil

from rdv_mav.testing import EventKind, assert_event, assert_max_gap, assert_no_event, assert_rate

HOVER = 0.4845  # normalised thrust that holds the built-in 1 kg vehicle


class MyClient:
    """Stand-in for your code: streams body-rate + thrust setpoints while ``active``."""

    def __init__(self, conn, sysid):
        self.conn, self.sysid, self.active = conn, sysid, True

    def step(self, t):
        while self.conn.recv_match(blocking=False) is not None:
            pass  # your code would read telemetry here
        if self.active:
            self.conn.mav.set_attitude_target_send(int(t * 1000), self.sysid, 1, 128, [1, 0, 0, 0], 0, 0, 0, HOVER)


def start(sim):
    """Your client on vehicle 1, streaming at 50 Hz, armed in OFFBOARD."""
    me = MyClient(sim.connect(1), sim.endpoint(1).sysid)
    sim.every(0.02, me.step)  # your loop, called on simulated time
    sim.advance(1.0)  # PX4 wants setpoints before OFFBOARD
    me.conn.mav.command_long_send(me.sysid, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    me.conn.mav.command_long_send(me.sysid, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    sim.run_until(lambda: sim.mode(1) == "OFFBOARD", timeout_s=2.0)
    return me


def test_keeps_offboard_through_20_percent_burst_loss(rdv_sim):
    sim = rdv_sim(personality="px4", seed=1)
    start(sim)
    t0 = sim.t
    sim.link(1).set(burst_loss=0.2, burst_length=4)  # both directions
    sim.advance(10.0)
    assert_rate(sim.capture.to_vehicle.between(t0, sim.t), "SET_ATTITUDE_TARGET", 50.0, tol=0.02)
    assert_no_event(sim, EventKind.MODE, vehicle=1, after_s=t0)  # still OFFBOARD


def test_failsafe_when_setpoints_stop(rdv_sim):
    sim = rdv_sim(personality="px4", seed=1)
    me = start(sim)
    me.active = False
    t_stop = sim.t
    sim.advance(2.0)
    fs = assert_event(sim, EventKind.MODE, vehicle=1, value="POSCTL", after_s=t_stop)
    assert 1.0 < fs.t_s - t_stop < 1.5  # COM_OF_LOSS_T 1 s + PX4's failsafe delay


def test_heartbeat_survives_a_partition(rdv_sim):
    sim = rdv_sim(personality="px4", seed=1)
    start(sim)
    sim.link(1).partition(2.0)
    sim.advance(5.0)
    assert_max_gap(sim.capture.from_vehicle, "HEARTBEAT", 3.0)  # a ground station would keep the vehicle
    assert_event(sim, EventKind.MODE, vehicle=1, value="OFFBOARD", after_s=sim.t - 3.5)  # PX4 came back by itself
