"""The controller core: classes CC (consensus), TDC (thrust direction) and RC (composition).

Pure functions of a :class:`LocalInput`; see docs/derivations.md for every formula. Names are
imported lazily (PEP 562) so that ``rdv_mav.control.errors``/``graph``, which the config layer
uses, can be imported without loading the control laws: the SITL never imports the controller
(tests/test_layering.py).
"""

from importlib import import_module

_WHERE = {
    "NestedSaturationConsensus": "consensus",
    "ClassConditionError": "errors",
    "check_gain_condition": "graph",
    "check_weights": "graph",
    "LocalInput": "inputs",
    "NeighbourInput": "inputs",
    "RateCommand": "inputs",
    "RCOutput": "inputs",
    "RendezvousController": "rendezvous",
    "AlgebraicSaturation": "saturation",
    "TanhSaturation": "saturation",
    "PaperTDC": "thrust_direction",
    "SaturatedDampingTDC": "thrust_direction",
    "rate_law": "thrust_direction",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(import_module(f"rdv_mav.control.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'rdv_mav.control' has no attribute {name!r}")
