"""The controller core: classes CC (consensus), TDC (thrust direction) and RC (composition).

Pure functions of a :class:`LocalInput`; see docs/derivations.md for every formula.
"""

from rdv_mav.control.consensus import NestedSaturationConsensus
from rdv_mav.control.errors import ClassConditionError
from rdv_mav.control.graph import check_gain_condition, check_weights, edges_to_weights
from rdv_mav.control.inputs import LocalInput, NeighbourInput, RateCommand, RCOutput
from rdv_mav.control.rendezvous import RendezvousController
from rdv_mav.control.saturation import AlgebraicSaturation, TanhSaturation
from rdv_mav.control.thrust_direction import PaperTDC, SaturatedDampingTDC, rate_law

__all__ = [
    "AlgebraicSaturation",
    "ClassConditionError",
    "LocalInput",
    "NeighbourInput",
    "NestedSaturationConsensus",
    "PaperTDC",
    "RCOutput",
    "RateCommand",
    "RendezvousController",
    "SaturatedDampingTDC",
    "TanhSaturation",
    "check_gain_condition",
    "check_weights",
    "edges_to_weights",
    "rate_law",
]
