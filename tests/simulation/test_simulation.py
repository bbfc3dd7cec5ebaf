"""The in-process simulator: rendezvous, recovery, boundedness, accuracy, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rdv_mav.dynamics import RigidBody, RigidBodyParams, make_state
from rdv_mav.simulation import FixedStepSimulator
from rdv_mav.simulation.continuous import ContinuousReference
from tests.conftest import paper, scenario_from, small_raw


def test_paper_scenario_rendezvous_without_disturbances():
    """The noise-free paper scenario (shortened to 150 s; the README shows the full 400 s run:
    rendezvous below 0.1 m at 96.94 s, group speed 6.565 m/s; both are reached by 150 s)."""
    res = FixedStepSimulator(paper(), disturbances=False).run(150.0)
    s = res.summary
    assert not s["nan_detected"]
    assert s["max_pairwise_distance_m"] < 1e-3  # 5.2e-4 m at 150 s, still shrinking (4e-11 m at 400 s)
    assert s["max_pairwise_speed_mps"] < 1e-3
    # the README's figure, exactly: a trajectory sample time (50 Hz), so a shift by one sample
    # (0.02 s, e.g. an off-by-one in time_to_rendezvous) must fail
    assert s["time_to_rendezvous_s"] == pytest.approx(96.94, abs=1e-6), s["time_to_rendezvous_s"]
    assert s["max_orthonormality_error"] < 1e-12
    # vehicle 3 starts upside down (thrust axis up) and flips
    q3 = res.q[:, 2, :]
    b3z = 1.0 - 2.0 * (q3[:, 1] ** 2 + q3[:, 2] ** 2)
    assert b3z[0] == pytest.approx(-1.0) and b3z[-1] > 0.999
    # the group keeps the common velocity the transient left (relative-only control): the README's 6.565 m/s
    assert s["group_speed_mps"] == pytest.approx(6.565, abs=0.001), s["group_speed_mps"]


def test_recovery_from_upside_down_start():
    vehicles = [
        {"position_m": [0.0, 0.0, 0.0], "quaternion_wxyz": [0.0, 1.0, 0.0, 0.0]},  # upside down
        {"position_m": [3.0, 1.0, 0.0], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]},
    ]
    sc = scenario_from(small_raw(vehicles, [[1, 2]]))
    res = FixedStepSimulator(sc).run(100.0)  # it falls ~140 m below its neighbour while it flips
    q = res.q[:, 0, :]
    b3z = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # e3·R e3
    assert b3z[0] == pytest.approx(-1.0)
    flipped = np.nonzero(b3z > 0.99)[0]
    assert len(flipped) and res.t[flipped[0]] < 10.0
    assert res.summary["max_pairwise_distance_m"] < 0.01


def test_rate_mode_rendezvous():
    """The rate-level law through an idealised inner rate loop also reaches rendezvous."""
    vehicles = [
        {"position_m": [0.0, 0.0, 0.0], "quaternion_wxyz": [0.9238795325112867, 0.3826834323650898, 0.0, 0.0]},
        {"position_m": [4.0, 0.0, -1.0], "velocity_mps": [0.0, 1.0, 0.0], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]},
        {"position_m": [0.0, 4.0, 1.0], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]},
    ]
    sc = scenario_from(small_raw(vehicles, [[1, 2], [2, 3]], output_mode="rate"))
    s = FixedStepSimulator(sc).run(80.0).summary
    assert not s["nan_detected"] and s["max_pairwise_distance_m"] < 0.05


def test_fixed_step_converges_to_continuous_reference():
    """ZOH at the control rate is first order in Δ: 4x the rate gives ~4x less error."""
    sc = paper("disturbances.enabled=false", "simulation.neighbour_data='simultaneous'")
    ref = ContinuousReference(sc)
    T = 2.0  # includes vehicle 3's flip from near q~ = -e3, the most sensitive stretch
    sol = ref.integrate(ref.initial_state(), 0.0, T, rtol=1e-11, atol=1e-11)
    x_ref = sol.y[:, -1].reshape(sc.n, 13)[:, 0:3]
    errs = []
    for rate in (250.0, 1000.0):
        s2 = paper("disturbances.enabled=false", "simulation.neighbour_data='simultaneous'",
                   f"controller.control_rate_hz={rate}")  # fmt: skip
        res = FixedStepSimulator(s2).run(T)
        errs.append(float(np.abs(res.x[-1] - x_ref).max()))
    assert errs[1] < 0.03
    assert 3.5 < errs[0] / errs[1] < 4.5, errs  # measured 3.97


def test_rk4_is_fourth_order_and_keeps_rotation_orthonormal():
    body = RigidBody(RigidBodyParams(2.0, (1.0, 0.1, 0.0, 0.1, 1.5, 0.0, 0.0, 0.0, 2.0)))
    s0 = make_state((0, 0, 0), (1, 0, 0), (0.9, 0.3, -0.2, 0.1), (1.0, -2.0, 3.0))
    u, tau = 15.0, (0.3, -0.1, 0.2)

    def rhs(t, y):
        return body.derivative(y, u, tau, (0, 0, 0), (0, 0, 0))

    T = 1.0
    exact = solve_ivp(rhs, (0, T), s0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    exact[6:10] /= np.linalg.norm(exact[6:10])
    errs = []
    for n in (50, 100):
        s = s0
        for _ in range(n):
            s = body.step(s, u, tau, T / n)
        errs.append(np.abs(np.array(s) - exact).max())
        assert abs(np.linalg.norm(s[6:10]) - 1.0) < 1e-15
    assert 12.0 < errs[0] / errs[1] < 20.0, errs


def test_runs_are_reproducible_and_seeded():
    sc = paper()
    a = FixedStepSimulator(sc, seed=5).run(4.0)
    b = FixedStepSimulator(sc, seed=5).run(4.0)
    c = FixedStepSimulator(sc, seed=6).run(4.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau)
    assert not np.array_equal(a.x, c.x)


def test_disturbance_streams_are_per_vehicle():
    """Adding a vehicle does not change the noise another vehicle sees."""
    from rdv_mav.dynamics import DisturbanceModel, DisturbanceParams

    p = DisturbanceParams()
    m5, m6 = DisturbanceModel(p, 5, 9), DisturbanceModel(p, 6, 9)
    for k in (0, 1, 700, 2000):
        assert m5.sample(2, k) == m6.sample(2, k)
    s = m5.sample(0, 3000)
    assert np.linalg.norm(s.force_N) <= p.force_max_N and np.linalg.norm(s.torque_Nm) <= p.torque_max_Nm


def test_unrolled_rk4_matches_textbook_rk4():
    rng = np.random.default_rng(4)
    body = RigidBody(RigidBodyParams(2.0, (1.0, 0.1, 0.0, 0.1, 1.5, 0.0, 0.0, 0.0, 2.0)))
    for _ in range(200):
        s = make_state(rng.normal(0, 5, 3), rng.normal(0, 2, 3), rng.normal(size=4), rng.normal(0, 3, 3))
        args = (float(rng.uniform(0, 40)), tuple(rng.normal(0, 2, 3)), float(rng.uniform(1e-4, 1e-2)),
                tuple(rng.normal(0, 0.5, 3)), tuple(rng.normal(0, 0.5, 3)))  # fmt: skip
        a, b = np.array(body.step(s, *args)), np.array(body.step_generic(s, *args))
        assert np.abs(a - b).max() <= 1e-12 * (1 + np.abs(b).max())
