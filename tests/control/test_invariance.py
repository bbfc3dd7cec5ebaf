"""Invariance through the measurement layer: a global rotation and translation of the whole
swarm (gravity rotated too) leaves every vehicle's (u, u̇, τ) unchanged, which shows the
controller sees relative, body-frame data only. A deliberately leaky measurement layer fails
the same check, so the check can fail."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rdv_mav.config.controller import build_controller
from rdv_mav.control.inputs import LocalInput, NeighbourInput
from rdv_mav.geometry import mat_mul, mat_t_mul, mat_vec, quat_normalize, quat_to_rot
from rdv_mav.measurement import AbsoluteMeasurement, build_local_input
from tests.conftest import paper

SC = paper("controller.thrust_direction='paper'")
CTRLS = [build_controller(SC, i) for i in range(SC.n)]
NBRS = [SC.neighbours(i) for i in range(SC.n)]

finite = st.floats(-50, 50, allow_nan=False)
unit = st.floats(-1, 1, allow_nan=False)


def quat_strategy():
    return st.tuples(unit, unit, unit, unit).filter(lambda q: sum(c * c for c in q) > 1e-3).map(quat_normalize)


def vehicle_strategy():
    return st.tuples(
        st.tuples(finite, finite, finite),
        st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5)),
        quat_strategy(),
        st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
        st.floats(10, 30),
        st.floats(-5, 5),
    )


def swarm_measurements(vehicles):
    return [AbsoluteMeasurement(x, v, quat_to_rot(q), w, u, ud) for x, v, q, w, u, ud in vehicles]


def transform(meas, Q, p):
    return [
        AbsoluteMeasurement(
            tuple(a + b for a, b in zip(mat_vec(Q, m.position_m), p)),
            mat_vec(Q, m.velocity_mps),
            mat_mul(Q, m.R),
            m.omega_body,
            m.u,
            m.u_dot,
        )
        for m in meas
    ]


def leaky_build_local_input(i, meas, neighbours, *, gravity_direction_world, **_):
    """BROKEN on purpose: relative positions in the world frame instead of i's body frame."""
    good = build_local_input(i, meas, neighbours, gravity_direction_world=gravity_direction_world)
    mi = meas[i]
    nbs = tuple(
        NeighbourInput(n.vehicle_id, tuple(a - b for a, b in zip(meas[j].position_m, mi.position_m)), n.v_rel_body,
                       n.R_rel, n.omega_body, n.u, n.u_dot)
        for n, j in zip(good.neighbours, neighbours)
    )  # fmt: skip
    return LocalInput(good.up_body, good.omega_body, nbs)


def invariance_error(builder, meas, Q, p) -> float:
    g0 = (0.0, 0.0, 1.0)
    meas2 = transform(meas, Q, p)
    g2 = mat_vec(Q, g0)
    worst = 0.0
    for i, c in enumerate(CTRLS):
        a = c.compute(builder(i, meas, NBRS[i], gravity_direction_world=g0))
        b = c.compute(builder(i, meas2, NBRS[i], gravity_direction_world=g2))
        scale = 1.0 + abs(a.u) + abs(a.u_dot) + max(abs(t) for t in a.tau)
        d = max(abs(a.u - b.u), abs(a.u_dot - b.u_dot), *(abs(x - y) for x, y in zip(a.tau, b.tau)))
        worst = max(worst, d / scale)
    return worst


@settings(max_examples=150, deadline=None)
@given(st.lists(vehicle_strategy(), min_size=5, max_size=5), quat_strategy(), st.tuples(finite, finite, finite))
def test_outputs_invariant_under_global_rigid_motion(vehicles, qQ, p):
    meas = swarm_measurements(vehicles)
    assert invariance_error(build_local_input, meas, quat_to_rot(qQ), p) < 1e-9


def test_leaky_measurement_layer_is_caught():
    rng = np.random.default_rng(3)
    caught = 0
    for _ in range(20):
        vehicles = [
            (tuple(rng.normal(0, 5, 3)), tuple(rng.normal(0, 1, 3)), quat_normalize(tuple(rng.normal(size=4))),
             tuple(rng.normal(0, 1, 3)), 20.0, 0.0)
            for _ in range(5)
        ]  # fmt: skip
        Q = quat_to_rot(quat_normalize(tuple(rng.normal(size=4))))
        meas = swarm_measurements(vehicles)
        assert invariance_error(build_local_input, meas, Q, (1.0, 2.0, 3.0)) < 1e-9
        if invariance_error(leaky_build_local_input, meas, Q, (1.0, 2.0, 3.0)) > 1e-3:
            caught += 1
    assert caught == 20


def test_relative_attitude_is_what_reaches_the_controller():
    """R_ij = R_i^T R_j is unchanged by a global rotation (sanity of the transform used above)."""
    Ri = quat_to_rot(quat_normalize((0.3, 0.1, -0.5, 0.8)))
    Rj = quat_to_rot(quat_normalize((0.9, -0.2, 0.1, 0.3)))
    Q = quat_to_rot(quat_normalize((0.2, 0.7, 0.1, -0.4)))
    a = mat_t_mul(Ri, Rj)
    b = mat_t_mul(mat_mul(Q, Ri), mat_mul(Q, Rj))
    assert max(abs(x - y) for x, y in zip(a, b)) < 1e-14
