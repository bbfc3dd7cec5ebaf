"""rdv-mav: distributed rendezvous control for thrust-propelled rigid bodies over MAVLink.

Layers (see docs/architecture.md):

* :mod:`rdv_mav.control`      pure controller core (classes CC, TDC, RC of the paper)
* :mod:`rdv_mav.measurement`  builds the controller's locally distributed input
* :mod:`rdv_mav.dynamics`     rigid-body model (eqs. 1-2) and the disturbance model
* :mod:`rdv_mav.simulation`   the in-process simulator (``rdv-mav simulate``)
* :mod:`rdv_mav.config`       scenario files (TOML) shared by every component

Conventions: NED world, FRD body, SI units, quaternions ``(w, x, y, z)`` body->NED.
"""

__version__ = "0.1.0"
