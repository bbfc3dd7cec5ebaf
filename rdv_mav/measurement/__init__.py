"""Measurement layer: builds the controller's locally distributed input.

:mod:`rdv_mav.measurement.absolute` builds it from absolute states (the in-process simulator);
the bridge builds the same :class:`~rdv_mav.control.LocalInput` from MAVLink telemetry.
"""

from rdv_mav.measurement.absolute import AbsoluteMeasurement, build_local_input

__all__ = ["AbsoluteMeasurement", "build_local_input"]
