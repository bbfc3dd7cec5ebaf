"""The SITL's vehicle model in-process: hover, rate-loop time constant, motor lag, free fall,
torque input, the HOLD controller, and lockstep determinism (in-process loopback client)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rdv_mav.dynamics import DisturbanceModel
from rdv_mav.scenarios.load import load_scenario
from sim.autopilot import Mode
from sim.config import parse_sitl
from sim.personality import Px4Autopilot
from sim.responder import HoverResponder
from sim.server import Sitl
from sim.transport import LoopbackTransport
from sim.vehicle import Setpoint, SimVehicle
from tests.conftest import PAPER

G = 9.80665


def make(*sets, index=0):
    sc = load_scenario(PAPER, ["disturbances.enabled=false", *sets])
    cfg = parse_sitl(sc)
    v = SimVehicle(index, sc.vehicles[index], sc, cfg, DisturbanceModel(sc.disturbances, sc.n, 0))
    ap = Px4Autopilot(index + 1, cfg.px4, armed=True, took_off=True)  # armed in flight (the frozen mid-air start)
    ap.mode = Mode.OFFBOARD
    ap.last_setpoint_t = math.inf  # no offboard loss in these in-process runs
    v.frozen = False
    return sc, cfg, v, ap


def run(v, ap, seconds, h=0.001, t0=0.0):
    for k in range(int(round(seconds / h))):
        v.step(ap, t0 + k * h, h)
        ap.update(t0 + (k + 1) * h)


def test_hover_at_hover_throttle_holds_altitude():
    sc, cfg, v, ap = make("sitl.motor_time_constant_s=0")
    hover = sc.vehicle.mass_kg * G / sc.vehicle.max_thrust_N
    v.setpoint = Setpoint("rate", thrust=hover)
    z0 = v.state[2]
    run(v, ap, 5.0)
    assert abs(v.state[2] - z0) < 1e-9 and abs(v.state[5]) < 1e-9


def test_motor_lag_is_first_order():
    """Released with motors at rest: the thrust lags by T, so the vehicle keeps v_z = g T."""
    sc, cfg, v, ap = make("sitl.motor_time_constant_s=0.05")
    v.setpoint = Setpoint("rate", thrust=sc.vehicle.mass_kg * G / sc.vehicle.max_thrust_N)
    run(v, ap, 0.05)
    assert v.u_act == pytest.approx(sc.vehicle.mass_kg * G * (1 - math.exp(-1)), rel=1e-3)
    run(v, ap, 1.0)
    # exact lag sampled at the start of each 1 ms step: v_z = g (T - h/2)
    assert v.state[5] == pytest.approx(G * (0.05 - 0.0005), rel=1e-4)


def test_body_rate_step_tracked_with_configured_time_constant():
    tc = 0.04
    sc, cfg, v, ap = make("sitl.motor_time_constant_s=0", f"sitl.rate_time_constant_s={tc}")
    v.setpoint = Setpoint("rate", rates=(1.0, -0.5, 0.25), thrust=0.5)
    run(v, ap, tc)
    w = v.state[10:13]
    e = 1 - math.exp(-1)
    assert w[0] == pytest.approx(e, rel=0.01) and w[1] == pytest.approx(-0.5 * e, rel=0.01)
    assert w[2] == pytest.approx(0.25 * e, rel=0.01)
    run(v, ap, 10 * tc)
    assert v.state[10] == pytest.approx(1.0, rel=1e-4)


@pytest.mark.parametrize("armed", [True, False])
def test_free_fall_at_zero_thrust(armed):
    sc, cfg, v, ap = make("sitl.motor_time_constant_s=0", "vehicles.1.velocity_mps=[0,0,0]")
    ap.armed = armed
    v.setpoint = Setpoint("rate", thrust=0.0)
    x0 = v.state[0:3]
    run(v, ap, 2.0)
    assert v.state[2] - x0[2] == pytest.approx(0.5 * G * 4.0, rel=1e-9)
    assert v.state[5] == pytest.approx(2 * G, rel=1e-9)


def test_torque_setpoint_drives_the_body_directly():
    sc, cfg, v, ap = make("sitl.motor_time_constant_s=0")
    v.setpoint = Setpoint("torque", torque=(0.5, 0.0, 0.0), thrust=0.49)
    run(v, ap, 0.1)
    assert v.state[10] == pytest.approx(0.5 / 1.2416 * 0.1, rel=1e-6)


def test_hold_controller_rights_an_upside_down_vehicle_and_holds_position():
    sc, cfg, v, ap = make(index=2)  # vehicle 3 starts upside down
    ap.mode = Mode.HOLD
    x0 = v.state[0:3]
    run(v, ap, 20.0)
    s = v.state
    b3z = 1 - 2 * (s[7] ** 2 + s[8] ** 2)
    assert b3z > 0.99
    assert math.dist(s[0:3], x0) < 50.0  # it falls while it flips, then returns
    run(v, ap, 20.0)
    assert math.dist(v.state[0:3], x0) < 0.2 and np.linalg.norm(v.state[3:6]) < 0.05


def test_ground_plane_touchdown_and_crash():
    sc, cfg, v, ap = make("sitl.ground.enabled=true", "sitl.ground.z_m=2.0", "vehicles.1.velocity_mps=[0,0,0]")
    v.setpoint = Setpoint("rate", thrust=0.0)
    run(v, ap, 2.0)  # falls 2 m: ~6.3 m/s at impact > crash speed
    assert v.crashed and v.touchdowns[0]["crash"] and not ap.armed
    sc, cfg, v, ap = make("sitl.ground.enabled=true", "sitl.ground.z_m=2.0", "vehicles.1.velocity_mps=[0,0,0]")
    ap.mode = Mode.LAND
    run(v, ap, 4.0)
    assert v.landed and not v.crashed and v.touchdowns[0]["speed_mps"] < 1.5 and ap.armed  # 2 m at 0.7 m/s: ~3 s
    t_td = v.touchdowns[0]["t_s"]
    run(v, ap, t_td + 1.9 - 4.0, t0=4.0)
    assert ap.armed  # COM_DISARM_LAND = 2 s after touchdown (docs/autopilot-facts.md §2.22)
    run(v, ap, 0.3, t0=t_td + 1.9)
    assert not ap.armed


def _lockstep_run(tmp_path, seed, name):
    sc = load_scenario(PAPER, [])
    cfg = parse_sitl(sc)
    resp = HoverResponder([v.system_id for v in sc.vehicles], sc.vehicle.mass_kg * G / sc.vehicle.max_thrust_N, warmup=30)
    tr = LoopbackTransport(sc.n, resp, lambda i: (cfg.host, cfg.offboard_port_base + i))
    s = Sitl(sc, cfg, clock="lockstep", seed=seed, duration_s=2.0, out_dir=tmp_path / name, transport=tr, log=lambda m: None)
    summary = s.run()
    return summary, (tmp_path / name / "ground_truth.csv").read_bytes()


def test_lockstep_ground_truth_is_identical_across_runs(tmp_path):
    s1, a = _lockstep_run(tmp_path, 3, "a")
    s2, b = _lockstep_run(tmp_path, 3, "b")
    _, c = _lockstep_run(tmp_path, 4, "c")
    assert s1["release_time_s"] is not None and s1["exit_reason"] == "duration reached"
    assert all(v["counters"]["lockstep_lost_setpoints"] == 0 for v in s1["vehicles"])
    assert a.count(b"\n") == 1 + 5 * 101  # header + 50 Hz x 2 s (+ t = 0) x 5 vehicles
    assert a == b
    assert a != c  # the seed drives the disturbances


def test_imu_reports_specific_force_with_configured_noise():
    sc, cfg, v, ap = make("sitl.motor_time_constant_s=0", "sitl.accel_noise_max_mps2=0.3")
    hover = sc.vehicle.mass_kg * G / sc.vehicle.max_thrust_N
    v.setpoint = Setpoint("rate", thrust=hover)
    run(v, ap, 0.01)
    samples = np.array([v.sensors(0.004 * k).accel for k in range(200)])
    # hovering upright: specific force -g along body z, noise within its ball and not constant
    assert np.allclose(samples.mean(axis=0), [0.0, 0.0, -G], atol=0.06)
    dev = np.linalg.norm(samples - [0.0, 0.0, -G], axis=1)
    assert dev.max() <= 0.3 + 1e-9 and dev.std() > 0.01
