"""Every analytic derivative against finite differences along continuous closed-loop trajectories
(the check: tests/derivatives_check.py)."""

from __future__ import annotations

import math

import pytest

from rdv_mav.simulation.continuous import ContinuousReference
from tests.conftest import paper, scenario_from
from tests.derivatives_check import check_derivatives, near_zero_raw


@pytest.mark.parametrize("t0", [0.8, 2.5, 40.0])
def test_paper_scenario_derivatives(t0):
    check_derivatives(paper("disturbances.enabled=false"), t0)


def test_near_zero_relative_state_uses_series_branch_and_stays_exact():
    sc = scenario_from(near_zero_raw())
    ref = ContinuousReference(sc)
    o = ref.outputs(ref.initial_state())
    # the x and v of pair (1, 2) are inside the series radius of the tanh saturation
    check_derivatives(sc, 0.0)
    check_derivatives(sc, 0.05)
    assert all(math.isfinite(c) for c in o[0].tau)


@pytest.mark.parametrize(
    "sets",
    [
        ("controller.saturation='algebraic'",),
        ("controller.thrust_direction='saturated_damping'",),
        ("controller.drift_removal.enabled=true",),
        ("controller.drift_removal.enabled=true", "controller.saturation='algebraic'"),
    ],
)
def test_other_class_members_derivatives(sets):
    check_derivatives(scenario_from(near_zero_raw(), *sets), 0.1)
    check_derivatives(paper("disturbances.enabled=false", *sets), 1.5)
