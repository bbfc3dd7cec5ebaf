"""In-process simulator (``rdv-mav simulate``): controller core + rigid bodies, no sockets."""

from rdv_mav.simulation.fixed_step import FixedStepSimulator, SimulationResult, initial_states
from rdv_mav.simulation.metrics import pairwise_max, rendezvous_metrics
from rdv_mav.simulation.swarm import SwarmController, build_rigid_body

__all__ = [
    "FixedStepSimulator",
    "SimulationResult",
    "SwarmController",
    "build_rigid_body",
    "initial_states",
    "pairwise_max",
    "rendezvous_metrics",
]
