"""Copy me: your pymavlink GUIDED client against the ArduCopter personality, in lockstep.

Needs only ``pip install rdv-mav``. ArduCopter flies body rates + thrust in GUIDED once
GUID_OPTIONS bit 3 is set (thrust is thrust, not a climb rate) and ATC_ANGLE_BOOST is off; your
client sets both and checks the PARAM_VALUE that confirms them. Simulated time: the same result
every run. Walkthrough: docs/testing-your-code.md.
"""

from pymavlink import mavutil

from rdv_mav.testing import EventKind, assert_max_gap, assert_no_event, assert_rate, assert_stays_within

HOVER_GUESS = 0.49  # about the thrust that holds the built-in vehicle; the loop below does the rest
GUIDED = 4
LOCAL_POSITION_NED = 32


class MyGuidedClient:
    """Stand-in for your code: reads what arrives, holds its altitude with level body-rate + thrust
    setpoints while ``active`` (a PD loop on LOCAL_POSITION_NED, which ArduCopter sends only when asked)."""

    def __init__(self, conn, sysid):
        self.conn, self.sysid, self.active, self.params, self.heard = conn, sysid, True, {}, False
        self.z = self.vz = self.z_ref = None

    def step(self, t):
        while (m := self.conn.recv_match(blocking=False)) is not None:
            self.heard = True  # a udpin connection can send once it has heard the vehicle
            if m.get_type() == "PARAM_VALUE":
                self.params[m.param_id] = m.param_value
            elif m.get_type() == "LOCAL_POSITION_NED":
                self.z, self.vz = m.z, m.vz
                self.z_ref = m.z if self.z_ref is None else self.z_ref
        if self.active:
            thrust = HOVER_GUESS
            if self.z is not None:  # NED: below the reference (z larger) or sinking -> more thrust
                thrust = min(max(HOVER_GUESS + 0.08 * (self.z - self.z_ref) + 0.15 * self.vz, 0.2), 0.8)
            self.conn.mav.set_attitude_target_send(int(t * 1000), self.sysid, 1, 128, [1, 0, 0, 0], 0, 0, 0, thrust)

    def set_param(self, name, value):
        self.conn.mav.param_set_send(self.sysid, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)


def start(sim):
    me = MyGuidedClient(sim.connect(1), sim.endpoint(1).sysid)
    me.active = False
    sim.every(0.02, me.step)
    sim.run_until(lambda: me.heard, 2.0, what="the vehicle heard")
    me.conn.mav.command_long_send(me.sysid, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  LOCAL_POSITION_NED, 20_000, 0, 0, 0, 0, 0)  # 50 Hz  # fmt: skip
    me.set_param("GUID_OPTIONS", 8)
    me.set_param("ATC_ANGLE_BOOST", 0)
    sim.run_until(lambda: me.params.get("GUID_OPTIONS") == 8 and me.params.get("ATC_ANGLE_BOOST") == 0, 1.0,
                  what="both parameters confirmed")  # fmt: skip
    me.conn.mav.command_long_send(me.sysid, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
    me.conn.mav.command_long_send(me.sysid, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    me.active = True
    sim.run_until(lambda: sim.truth(1).released, 2.0, what="flying the client's setpoints")
    return me


def test_guided_body_rates_hold_the_vehicle(rdv_sim):
    sim = rdv_sim(personality="ardupilot", seed=1)
    start(sim)
    t0 = sim.t
    sim.advance(10.0)
    assert_rate(sim.capture.to_vehicle.between(t0, sim.t), "SET_ATTITUDE_TARGET", 50.0, tol=0.02)
    assert_stays_within(sim, 0.5, vehicle=1, since_s=t0)  # your altitude loop holds it
    assert_no_event(sim, EventKind.MODE, vehicle=1, after_s=t0)


def test_guid_timeout_levels_and_stays_guided(rdv_sim):
    sim = rdv_sim(personality="ardupilot", seed=1)
    me = start(sim)
    me.active = False  # your code stops sending
    t_stop = sim.t
    sim.advance(5.0)  # past GUID_TIMEOUT (3 s)
    assert_max_gap(sim.capture.from_vehicle, "HEARTBEAT", 1.01)  # the vehicle is still talking
    assert_no_event(sim, EventKind.MODE, vehicle=1, after_s=t_stop)  # ArduCopter: no mode change
    assert_no_event(sim, EventKind.FAILSAFE, vehicle=1, after_s=t_stop)
    assert sim.armed(1) and sim.mode(1) == "GUIDED"
    assert abs(sim.truth(1).velocity_ned_mps[2]) < 0.1  # ArduCopter levelled it and holds the altitude


def test_guided_through_a_two_second_partition(rdv_sim):
    sim = rdv_sim(personality="ardupilot", seed=1)
    start(sim)
    t0 = sim.t
    sim.link(1).partition(2.0)  # shorter than GUID_TIMEOUT: the last setpoint is flown on
    sim.advance(6.0)
    assert_no_event(sim, EventKind.MODE, vehicle=1, after_s=t0)
    assert_stays_within(sim, 1.0, vehicle=1, since_s=t0)
