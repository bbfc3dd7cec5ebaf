"""The bundled multi-quadrotor SITL that speaks MAVLink like a PX4 vehicle (``rdv-mav sitl``).

A separate package from the product: it reuses :mod:`rdv_mav.dynamics` (the rigid-body model
and disturbances) and :mod:`rdv_mav.config`, and never imports :mod:`rdv_mav.control`.
"""
