"""Vehicle dynamics (eqs. 1-2) and the paper's disturbance model, shared with the SITL."""

from rdv_mav.dynamics.disturbances import DisturbanceModel, DisturbanceParams, DisturbanceSample
from rdv_mav.dynamics.rigid_body import RigidBody, RigidBodyParams, State, make_state

__all__ = [
    "DisturbanceModel",
    "DisturbanceParams",
    "DisturbanceSample",
    "RigidBody",
    "RigidBodyParams",
    "State",
    "make_state",
]
