"""The optional C kernels are bit-identical to the Python reference they replace."""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest

import sim.vehicle as sim_vehicle
from rdv_mav.dynamics import DisturbanceModel, RigidBody, RigidBodyParams, make_state
from rdv_mav.dynamics.rigid_body import fast_kernels
from rdv_mav.scenarios.load import load_scenario
from sim.autopilot import Mode
from sim.config import parse_sitl
from sim.personality import Px4Autopilot, Px4Options
from sim.vehicle import Setpoint, SimVehicle
from tests.conftest import PAPER

needs_c = pytest.mark.skipif(fast_kernels is None, reason="C kernels not built")


def test_c_kernels_are_built_on_this_machine():
    """pip install builds them with the machine's gcc; without them the SITL is ~2x slower."""
    if os.environ.get("RDV_MAV_PURE_PYTHON"):
        pytest.skip("RDV_MAV_PURE_PYTHON set")
    assert fast_kernels is not None, "rdv_mav.dynamics._rk4 missing: reinstall with a C compiler (pip install -e .)"


@needs_c
def test_rk4_step_bit_identical():
    body = RigidBody(RigidBodyParams(2.0, (1.0, 0.1, 0.0, 0.1, 1.5, 0.0, 0.0, 0.0, 2.0)))
    rng = np.random.default_rng(8)
    for _ in range(500):
        s = make_state(rng.normal(0, 5, 3), rng.normal(0, 2, 3), rng.normal(size=4), rng.normal(0, 3, 3))
        args = (float(rng.uniform(0, 40)), tuple(rng.normal(0, 2, 3)), float(rng.uniform(1e-4, 1e-2)),
                tuple(rng.normal(0, 0.5, 3)), tuple(rng.normal(0, 0.5, 3)))  # fmt: skip
        assert body.step(s, *args) == RigidBody.step(body, s, *args)


@needs_c
@pytest.mark.parametrize("kind", ["rate", "torque"])
@pytest.mark.parametrize("lag", ["0", "0.02"])
@pytest.mark.parametrize("steps", [4, 10, 3])  # a 250 Hz tick = one 4 ms disturbance sample; 100 Hz spans 3
def test_held_setpoint_substeps_bit_identical(kind, lag, steps, monkeypatch):
    sc = load_scenario(PAPER, [f"sitl.motor_time_constant_s={lag}"])
    cfg = parse_sitl(sc)
    v = SimVehicle(1, sc.vehicles[1], sc, cfg, DisturbanceModel(sc.disturbances, sc.n, 2))
    v.frozen = False
    ap = Px4Autopilot(2, Px4Options(), armed=True, took_off=True)
    ap.mode = Mode.OFFBOARD
    v.setpoint = Setpoint(kind, rates=(0.3, -0.2, 0.1), torque=(0.4, -0.3, 0.2), thrust=0.6)
    w = copy.deepcopy(v)
    for k in range(1000 // steps):  # 1 s of ticks of `steps` substeps at 1 kHz, disturbances on
        v.advance(ap, k * steps * 0.001, 0.001, steps)
    monkeypatch.setattr(sim_vehicle, "fast_kernels", None)
    for k in range(1000 // steps):
        w.advance(ap, k * steps * 0.001, 0.001, steps)
    assert v.state == w.state and v.u_act == w.u_act and v.tau_act == w.tau_act
