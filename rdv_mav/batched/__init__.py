"""The batched engine (issue 6): the RC law and the rigid-body dynamics for many vehicles, and
many independent swarms, evaluated with numpy over edge lists; no Python loop over vehicles or
edges per step. Tested against the per-vehicle reference (rdv_mav/control/, FixedStepSimulator);
layout and tolerances in docs/batched.md.

* :class:`BatchedSimulator`: drop-in for :class:`rdv_mav.simulation.FixedStepSimulator`.
* :func:`run_trials`: Monte Carlo trials stacked in one set of arrays, online metrics.
* :class:`BatchEngine`, :class:`BatchedController`, :class:`BatchedRigidBody`: the parts.
* :class:`SwarmSpec`: a swarm as arrays (graphs too large for a dense :class:`Scenario`).
"""

from rdv_mav.batched.controller import BatchedController
from rdv_mav.batched.dynamics import BatchedRigidBody
from rdv_mav.batched.layout import EdgeLayout
from rdv_mav.batched.params import BatchParams
from rdv_mav.batched.simulator import (
    BatchedSimulator,
    BatchEngine,
    TrialOutcome,
    check_compatible,
    run_specs,
    run_trials,
)
from rdv_mav.batched.spec import SwarmSpec

__all__ = [
    "BatchEngine",
    "BatchParams",
    "BatchedController",
    "BatchedRigidBody",
    "BatchedSimulator",
    "EdgeLayout",
    "SwarmSpec",
    "TrialOutcome",
    "check_compatible",
    "run_specs",
    "run_trials",
]
