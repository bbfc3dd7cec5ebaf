"""Relative sensing without a shared frame (issue 20, docs/sensing.md): the onboard relative sensor
models (:mod:`~rdv_mav.sensing.models`: ``ideal``; :mod:`~rdv_mav.sensing.camera`: ``camera``), the per-neighbour estimator in the own body frame
(:mod:`~rdv_mav.sensing.estimator`), their settings (:mod:`~rdv_mav.sensing.spec`) and the SO(3)
maps they share (:mod:`~rdv_mav.sensing.so3`). Pure: no I/O, no clock, seeded randomness only.
"""

from rdv_mav.sensing.camera import CameraSensorArray, sensor_array
from rdv_mav.sensing.estimator import (
    NeighbourEstimate,
    NeighbourTrack,
    RelativeEstimator,
    StepSignal,
    TrackStats,
    fade_weight,
)
from rdv_mav.sensing.models import IdealSensorArray, Observation, TruthState, relative_truth
from rdv_mav.sensing.spec import (
    ACCELERATION_MODELS,
    SENSING_MODES,
    SENSOR_MODELS,
    CameraMount,
    CameraSensorParams,
    EstimatorParams,
    IdealSensorParams,
    SensingSpec,
)

__all__ = [
    "ACCELERATION_MODELS", "SENSING_MODES", "SENSOR_MODELS", "CameraMount", "CameraSensorArray", "CameraSensorParams",
    "EstimatorParams", "IdealSensorArray", "IdealSensorParams",
    "NeighbourEstimate", "NeighbourTrack", "Observation", "RelativeEstimator", "SensingSpec", "StepSignal",
    "TrackStats", "TruthState", "fade_weight", "relative_truth", "sensor_array",
]  # fmt: skip
