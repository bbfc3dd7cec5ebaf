"""The personalities as pure logic on simulated time (no sockets): the branches the SITL tests do
not reach (docs/autopilot-facts.md §2, §3)."""

from __future__ import annotations

import math

import pytest

from sim.autopilot import (
    ACCEPTED,
    DENIED,
    FAILED,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    TEMPORARILY_REJECTED,
    Fault,
    Mode,
)  # fmt: skip
from sim.personality import ArduCopterAutopilot, ArduOptions, Px4Autopilot, Px4Options
from sim.personality.ardupilot import CopterMode


def _px4_offboard(**kw):
    ap = Px4Autopilot(1, Px4Options(**kw), armed=True, took_off=True)
    ap.setpoint_received(0.0)
    assert ap.set_mode(0.0, 1, 6, 0) == ACCEPTED
    return ap


def _run(ap, t0, t1, setpoints=False, h=0.004):
    k = 0
    while t0 + k * h < t1:
        t = t0 + k * h
        if setpoints:
            ap.setpoint_received(t)
        ap.update(t)
        k += 1


def test_px4_disarm_action_and_hold_then_land():
    ap = _px4_offboard()
    ap.set_param("COM_OBL_RC_ACT", 7)
    _run(ap, 0.0, 2.0)
    assert not ap.armed and ap.arming_events[-1][2] == "failsafe"
    ap = _px4_offboard(failsafe_land_after_s=3.0)
    ap.set_param("COM_OBL_RC_ACT", 5)
    _run(ap, 0.0, 2.0)
    assert ap.mode == Mode.HOLD and ap.in_failsafe
    _run(ap, 2.0, 4.5, setpoints=True)
    assert ap.mode == Mode.LAND  # Hold stays a failsafe (no return), then lands after SIM_FS_LAND_T
    assert [m[1] for m in ap.mode_changes] == ["OFFBOARD", "HOLD", "LAND"]


def test_px4_position_failsafe_needs_a_steady_stream_to_return():
    ap = _px4_offboard()
    _run(ap, 0.0, 2.0)
    assert ap.mode == Mode.POSCTL
    ap.setpoint_received(2.0)  # one setpoint, then silence again: no return
    _run(ap, 2.0, 4.0)
    assert ap.mode == Mode.POSCTL
    _run(ap, 4.0, 4.6, setpoints=True)
    assert ap.mode == Mode.OFFBOARD and not ap.in_failsafe


def test_px4_takeoff_altitudes_and_landed_states():
    ap = Px4Autopilot(1, Px4Options(), in_air=False)
    ap.home_z_m, ap.home_alt_m = 0.0, 150.0
    assert ap.landed_state(True) == LANDED_ON_GROUND
    assert ap.arm(0.0, True, False) == ACCEPTED
    assert ap.takeoff(0.0, math.nan) == ACCEPTED and ap.takeoff_z_m == pytest.approx(-2.5)  # MIS_TAKEOFF_ALT
    assert ap.landed_state(True) == LANDED_TAKEOFF
    assert ap.takeoff(0.0, 160.0) == ACCEPTED and ap.takeoff_z_m == pytest.approx(-10.0)  # AMSL
    ap.on_liftoff()
    ap.z_m = -9.95
    ap.update(1.0)
    assert ap.mode == Mode.HOLD and ap.landed_state(False) == LANDED_IN_AIR and ap.flight_task().z_m == pytest.approx(-10.0)
    assert ap.set_mode(1.0, 1, 4, 6) == ACCEPTED and ap.landed_state(False) == LANDED_LANDING
    assert ap.arm(1.0, False, False) == DENIED  # in flight
    assert ap.set_mode(1.0, 1, 6, 0) == TEMPORARILY_REJECTED  # armed, no stream


def test_px4_fault_window():
    ap = Px4Autopilot(1, Px4Options(), (Fault("No valid data from Baro 0", 1.0, 2.0),))
    assert ap.arm(0.5, True, False) == ACCEPTED
    ap.arm(0.6, False, True)
    assert ap.arm(1.5, True, False) == TEMPORARILY_REJECTED
    assert ap.statustext[-1][1] == "Arming denied: No valid data from Baro 0"
    assert ap.arm(2.0, True, False) == ACCEPTED


def test_ardupilot_takeoff_rules_setpoint_masks_and_angle_boost():
    ap = ArduCopterAutopilot(1, ArduOptions(position_ready_s=0.0), in_air=False)
    assert ap.takeoff(0.0, 3.0) == FAILED  # not GUIDED
    assert ap.set_mode(0.0, CopterMode.GUIDED) == ACCEPTED
    assert ap.takeoff(0.0, 3.0) == FAILED  # disarmed
    assert ap.arm(0.0, True, False) == ACCEPTED
    assert ap.takeoff(0.0, -1.0) == FAILED and ap.takeoff(0.0, 3.0) == ACCEPTED
    assert ap.flight_task().kind == "climb" and ap.flight_task().z_m == pytest.approx(-3.0)
    _run(ap, 0.0, 12.0)
    assert ap.armed  # a take-off under way is not auto-disarmed
    assert ap.setpoint_problem(128) is not None  # GUID_OPTIONS bit 3 clear
    ap.set_param("GUID_OPTIONS", 8)
    assert ap.setpoint_problem(128) is None and ap.setpoint_problem(128 | 4) is not None  # all three rates
    assert ap.thrust_scale(0.8) == pytest.approx(1.25) and ap.thrust_scale(0.1) == pytest.approx(2.0)
    ap.set_param("ATC_ANGLE_BOOST", 0)
    assert ap.thrust_scale(0.8) == 1.0
    assert ap.set_mode(0.0, 3) != ACCEPTED  # AUTO is not flown here (UNSUPPORTED)
    assert ap.actuator_target_problem() is not None  # no torque setpoints on ArduCopter
    assert Px4Autopilot(1, Px4Options()).actuator_target_problem() is None  # the paper's torque law (bundled extension)
