"""The relative-sensing settings as validated values: the ``[sensing]`` scenario table's meaning
(the config layer, :mod:`rdv_mav.config.sensing`, reads and checks it; docs/config.md, docs/sensing.md).

Units are in the names; every default is stated here once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

SENSING_MODES = ("shared_frame", "relative")
SENSOR_MODELS = ("ideal", "camera")
ACCELERATION_MODELS = ("thrust", "constant_velocity")


@dataclass(frozen=True)
class IdealSensorParams:
    """``[sensing.ideal]``: the exact relative pose of every sensing-graph neighbour.

    Attributes:
        rate_hz: observations per second per neighbour; ``None``: every control tick.
        latency_s: exposure to delivery, s (constant).
        twist: also report the relative velocity ``R_iᵀ v_ij`` and the relative angular velocity
            ``ω_ij = R_ij ω_j - ω_i`` (body ``i``), the rest of the paper's Definition 3.
        position_std_m, attitude_std_rad, velocity_std_mps, rate_std_radps: zero-mean Gaussian
            noise, isotropic (position in ``i``'s body frame; attitude a right rotation vector in
            ``j``'s body frame). The observation reports these as its standard deviations.
    """

    rate_hz: float | None = None
    latency_s: float = 0.0
    twist: bool = False
    position_std_m: float = 0.0
    attitude_std_rad: float = 0.0
    velocity_std_mps: float = 0.0
    rate_std_radps: float = 0.0


@dataclass(frozen=True)
class CameraMount:
    """One body-mounted camera of ``[[sensing.camera.cameras]]``.

    Attributes:
        rpy_deg: the mounting rotation camera -> body as roll, pitch, yaw (deg, ZYX like the vehicle's
            attitude). The camera frame is FRD-like: ``x`` the optical axis, ``y`` right, ``z`` down in the
            image; ``(0, 0, 0)`` looks along the body's forward axis, ``(0, 90, 0)`` straight up (nose-up pitch),
            ``(0, -90, 0)`` down, ``(0, 0, 180)`` backwards.
        hfov_deg: horizontal field of view, (0, 360]: the line of sight's azimuth ``atan2(y, x)`` within
            ±hfov/2.
        vfov_deg: vertical field of view, (0, 180]: its elevation ``atan2(z, hypot(x, y))`` within ±vfov/2.
            ``360 x 180`` sees the whole sphere.
    """

    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hfov_deg: float = 90.0
    vfov_deg: float = 70.0


@dataclass(frozen=True)
class CameraSensorParams:
    """``[sensing.camera]``: a fiducial-marker (AprilTag-like) relative pose pipeline on each vehicle.

    Where the defaults come from is in docs/sensing.md ("The camera model"); the ones marked
    engineering choices there are not measured values.

    Attributes:
        cameras: the body-mounted cameras, exposed together at ``rate_hz``; a neighbour seen by several
            is reported once (one pipeline per vehicle).
        rate_hz: frames per second.
        latency_min_s, latency_max_s: exposure to delivery, uniform in this range per frame; frames
            are delivered in order (a pipeline is first in, first out).
        max_range_m: no detection beyond this distance (marker centre to camera).
        detection_probability: of a neighbour in view, in range and not occluded, per frame.
        occlusion_radius_m: every other vehicle is a sphere of this radius that blocks a line of sight
            passing through it; 0: no occlusion.
        position_std_m, position_std_per_m2: the position noise 1-σ at range ``d``:
            ``position_std_m + position_std_per_m2 d²`` (isotropic, body frame).
        attitude_std_rad, attitude_std_per_m: the attitude noise 1-σ ``attitude_std_rad +
            attitude_std_per_m d`` (a right rotation vector in the neighbour's body frame).
    """

    cameras: tuple[CameraMount, ...] = (CameraMount(),)
    rate_hz: float = 30.0
    latency_min_s: float = 0.03
    latency_max_s: float = 0.08
    max_range_m: float = 20.0
    detection_probability: float = 0.95
    occlusion_radius_m: float = 0.5
    position_std_m: float = 0.01
    position_std_per_m2: float = 0.001
    attitude_std_rad: float = 0.005
    attitude_std_per_m: float = 0.002


@dataclass(frozen=True)
class EstimatorParams:
    """``[sensing.estimator]``: the per-neighbour Kalman filter (rdv_mav/sensing/estimator.py).

    Attributes:
        acceleration: ``"thrust"``: the relative acceleration ``(u_i e3 - u_j R_ij e3)/m`` of eqs. 1-2
            (own thrust and the neighbour's communicated ``u_j``) is a known input and white noise the
            rest; ``"constant_velocity"``: all of it is white noise.
        mass_kg: ``m`` for the thrust input (the scenario's vehicle mass).
        accel_psd_m2ps3: spectral density of the unmodelled relative acceleration, (m/s²)²/Hz.
        rate_psd_rad2ps3: spectral density of the neighbour's angular acceleration, (rad/s²)²/Hz.
        gyro_noise_psd_rad2ps: spectral density of the own gyro's white noise, rad²/s (per axis): the
            propagation turns the frames with the measured rate, so its error rotates the estimate
            (D221).
        init_velocity_std_mps, init_rate_std_radps: prior standard deviations of a new track's
            velocity and the neighbour's body rate when the observation does not carry them.
        gate_probability: innovation gate: an observation whose normalised innovation squared
            exceeds the chi-square quantile of this probability is rejected.
        reinit_after: this many consecutive rejections restart the track from the next observation.
        buffer_s: gyro and thrust history kept for latency compensation, s.
        fade_start_s, fade_end_s: a neighbour's weight fades (smoothstep) from 1 at this estimate age
            (time since its last accepted observation) to 0, like a stale neighbour in the bridge.
    """

    acceleration: str = "thrust"
    mass_kg: float = 1.0
    accel_psd_m2ps3: float = 1.0
    rate_psd_rad2ps3: float = 1.0
    gyro_noise_psd_rad2ps: float = 0.0
    init_velocity_std_mps: float = 5.0
    init_rate_std_radps: float = 2.0
    gate_probability: float = 0.9999
    reinit_after: int = 5
    buffer_s: float = 1.0
    fade_start_s: float = 0.1
    fade_end_s: float = 0.5


@dataclass(frozen=True)
class SensingSpec:
    """``[sensing]``: which measurement the in-process simulator flies and the sensor and estimator.

    Attributes:
        mode: ``"shared_frame"`` (today's: absolute states differenced, the default) or ``"relative"``.
        model: the sensor model, ``"ideal"`` or ``"camera"``.
        seed: the sensor noise seed (default: ``scenario.seed``).
        sitl_sensor: the bundled SITL's sensor component sends RDV_RELATIVE_POSE (default); ``False``:
            it sends none, and the bridges take a camera pipeline's from ``bridge.sensing_port_base``.
    """

    mode: str = "shared_frame"
    model: str = "ideal"
    seed: int = 0
    ideal: IdealSensorParams = field(default_factory=IdealSensorParams)
    camera: CameraSensorParams = field(default_factory=CameraSensorParams)
    sitl_sensor: bool = True
    estimator: EstimatorParams = field(default_factory=EstimatorParams)

    @property
    def relative(self) -> bool:
        return self.mode == "relative"
