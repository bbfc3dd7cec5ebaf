"""The fast float kernel agrees with the numpy reference implementation on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from rdv_mav.config.controller import build_controller
from rdv_mav.control import LocalInput, NeighbourInput
from rdv_mav.control.reference import reference_compute
from rdv_mav.geometry import quat_normalize, quat_to_rot
from tests.conftest import paper

FIELDS = ["T_d", "T_d_dot", "T_d_ddot", "q_tilde", "q_ref_dot", "q_ref_ddot", "omega_ref", "omega_ref_dot",
          "omega_tilde", "tau"]  # fmt: skip


def random_input(rng, neighbour_ids, scale=3.0, with_velocity=False):
    def v3(s):
        return tuple(float(c) for c in rng.normal(0, s, 3))

    def rot():
        return quat_to_rot(quat_normalize(tuple(float(c) for c in rng.normal(size=4))))

    R = np.array(rot()).reshape(3, 3)
    up = tuple(-R.T @ np.array([0.0, 0.0, 1.0]))
    nbs = tuple(
        NeighbourInput(j, v3(scale * rng.choice([0.01, 1.0])), v3(rng.choice([0.01, 1.0])), rot(), v3(1.0),
                       float(rng.uniform(15, 25)), float(rng.normal(0, 3)), float(rng.uniform(0.2, 1.0)))
        for j in neighbour_ids
    )  # fmt: skip
    return LocalInput(up, v3(1.0), nbs, v3(2.0) if with_velocity else None)


@pytest.mark.parametrize(
    "sets",
    [(), ("controller.saturation='algebraic'",), ("controller.thrust_direction='saturated_damping'",),
     ("controller.drift_removal.enabled=true",)],
)  # fmt: skip
def test_fast_kernel_matches_reference(sets):
    sc = paper(*sets)
    rng = np.random.default_rng(7)
    for i in (0, 2):  # an end vehicle (1 neighbour) and a middle one (2)
        ctrl = build_controller(sc, i)
        ids = [j + 1 for j in sc.neighbours(i)]
        for _ in range(200):
            inp = random_input(rng, ids, with_velocity=sc.controller.drift_removal)
            fast = ctrl.compute(inp)
            ref = reference_compute(ctrl, inp)
            assert fast.u == pytest.approx(ref["u"], rel=1e-12)
            assert fast.u_dot == pytest.approx(ref["u_dot"], rel=1e-9, abs=1e-9)
            for f in FIELDS:
                a, b = np.array(getattr(fast, f)), ref[f]
                assert np.linalg.norm(a - b) <= 1e-9 * (1 + np.linalg.norm(b)), f


def test_unknown_neighbour_id_contributes_nothing():
    sc = paper()
    ctrl = build_controller(sc, 0)
    rng = np.random.default_rng(1)
    inp = random_input(rng, [2])
    stray = random_input(rng, [4]).neighbours  # vehicle 4 is not a neighbour of vehicle 1
    with_stray = LocalInput(inp.up_body, inp.omega_body, inp.neighbours + stray)
    assert ctrl.compute(with_stray) == ctrl.compute(inp)
