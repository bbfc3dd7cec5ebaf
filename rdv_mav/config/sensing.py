"""The ``[sensing]`` scenario table: read and checked into a :class:`rdv_mav.sensing.SensingSpec`
(keys in docs/config.md, meaning in docs/sensing.md). Every error names the key and the fix."""

from __future__ import annotations

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.reader import Table
from rdv_mav.dynamics.disturbances import DisturbanceParams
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

_IDEAL_KEYS = ("rate_hz", "latency_s", "twist", "position_std_m", "attitude_std_rad", "velocity_std_mps",
               "rate_std_radps")  # fmt: skip


def gyro_noise_psd(dist: DisturbanceParams) -> float:
    """The white part of the scenario's own gyro noise as a spectral density, rad²/s per axis: the
    disturbance model's rate noise is uniform in a ball of radius ``r`` (per-axis variance ``r²/5``)
    held for ``sample_period_s``; 0 with disturbances off (D221)."""
    if not dist.enabled:
        return 0.0
    return dist.rate_max_radps ** 2 / 5.0 * dist.sample_period_s


def parse_sensing(t: Table, *, seed: int, mass_kg: float, control_rate_hz: float, absolute_features: list[str],
                  origin: str, gyro_noise_psd: float = 0.0) -> SensingSpec:  # fmt: skip
    """``[sensing]`` (absent: the shared-frame default). ``absolute_features`` names the enabled
    features that need a shared frame (drift removal, anchor, formation, separation guard): relative
    mode refuses them until they have a relative definition. ``gyro_noise_psd``: the default of
    ``sensing.estimator.gyro_noise_psd_rad2ps`` (the scenario's own gyro noise, D221)."""
    mode = t.string("mode", "shared_frame", choices=SENSING_MODES)
    model = t.string("model", "ideal", choices=SENSOR_MODELS)
    sensor_seed = t.integer("seed", seed, ge=0)
    sitl_sensor = t.boolean("sitl_sensor", True)

    it = t.table("ideal")
    rate = it.number("rate_hz", gt=0.0) if it.has("rate_hz") else None
    ideal = IdealSensorParams(
        rate_hz=rate,
        latency_s=it.number("latency_s", 0.0, ge=0.0),
        twist=it.boolean("twist", False),
        position_std_m=it.number("position_std_m", 0.0, ge=0.0),
        attitude_std_rad=it.number("attitude_std_rad", 0.0, ge=0.0),
        velocity_std_mps=it.number("velocity_std_mps", 0.0, ge=0.0),
        rate_std_radps=it.number("rate_std_radps", 0.0, ge=0.0),
    )
    it.done()
    if rate is not None and rate > control_rate_hz * (1.0 + 1e-9):
        raise it.fail("rate_hz", rate, f"must be <= controller.control_rate_hz = {control_rate_hz:g}: the "
                      "in-process simulator samples the sensor once per control tick")  # fmt: skip

    camera = _camera(t.table("camera"), control_rate_hz)
    et = t.table("estimator")
    d = EstimatorParams()
    est = EstimatorParams(
        acceleration=et.string("acceleration", d.acceleration, choices=ACCELERATION_MODELS),
        mass_kg=mass_kg,
        accel_psd_m2ps3=et.number("accel_psd_m2ps3", d.accel_psd_m2ps3, gt=0.0),
        rate_psd_rad2ps3=et.number("rate_psd_rad2ps3", d.rate_psd_rad2ps3, gt=0.0),
        gyro_noise_psd_rad2ps=et.number("gyro_noise_psd_rad2ps", gyro_noise_psd, ge=0.0),
        init_velocity_std_mps=et.number("init_velocity_std_mps", d.init_velocity_std_mps, gt=0.0),
        init_rate_std_radps=et.number("init_rate_std_radps", d.init_rate_std_radps, gt=0.0),
        gate_probability=et.number("gate_probability", d.gate_probability, gt=0.0, lt=1.0),
        reinit_after=et.integer("reinit_after", d.reinit_after, ge=1),
        buffer_s=et.number("buffer_s", d.buffer_s, gt=0.0),
        fade_start_s=et.number("fade_start_s", d.fade_start_s, ge=0.0),
        fade_end_s=et.number("fade_end_s", d.fade_end_s, gt=0.0),
    )
    if not est.fade_end_s > est.fade_start_s:
        raise et.fail("fade_end_s", est.fade_end_s, f"must be > sensing.estimator.fade_start_s = {est.fade_start_s:g}")
    if est.buffer_s < est.fade_end_s:
        raise et.fail("buffer_s", est.buffer_s, f"must be >= sensing.estimator.fade_end_s = {est.fade_end_s:g}: the "
                      "gyro history must reach back as far as an estimate is still used")  # fmt: skip
    et.done()
    latency_key, latency = (("camera.latency_max_s", camera.latency_max_s) if model == "camera"
                            else ("ideal.latency_s", ideal.latency_s))  # fmt: skip
    if latency >= est.fade_end_s:
        raise ConfigError(f"{origin}: sensing.{latency_key} = {latency:g}: every estimate would be at least "
                          f"that old, past sensing.estimator.fade_end_s = {est.fade_end_s:g} (all neighbours faded "
                          "out); raise fade_end_s or lower the latency")  # fmt: skip
    t.done()
    if mode == "relative" and absolute_features:
        raise ConfigError(f"{origin}: sensing.mode = 'relative': {absolute_features[0]} needs a shared frame (an "
                          "absolute position, velocity or heading) and has no relative definition yet; turn it off "
                          "or use sensing.mode = 'shared_frame'")  # fmt: skip
    return SensingSpec(mode, model, sensor_seed, ideal, camera, sitl_sensor, est)


def _camera(ct: Table, control_rate_hz: float) -> CameraSensorParams:
    """``[sensing.camera]`` and its ``[[sensing.camera.cameras]]``."""
    d = CameraSensorParams()
    mounts = d.cameras
    if ct.has("cameras"):
        mounts = tuple(_mount(m) for m in ct.tables("cameras"))
    rate = ct.number("rate_hz", d.rate_hz, gt=0.0)
    if rate > control_rate_hz * (1.0 + 1e-9):
        raise ct.fail("rate_hz", rate, f"must be <= controller.control_rate_hz = {control_rate_hz:g}: the "
                      "in-process simulator samples the sensor once per control tick")  # fmt: skip
    lo = ct.number("latency_min_s", d.latency_min_s, ge=0.0)
    hi = ct.number("latency_max_s", d.latency_max_s, ge=0.0)
    if hi < lo:
        raise ct.fail("latency_max_s", hi, f"must be >= sensing.camera.latency_min_s = {lo:g}")
    cam = CameraSensorParams(
        cameras=mounts, rate_hz=rate, latency_min_s=lo, latency_max_s=hi,
        max_range_m=ct.number("max_range_m", d.max_range_m, gt=0.0),
        detection_probability=ct.number("detection_probability", d.detection_probability, ge=0.0, le=1.0),
        occlusion_radius_m=ct.number("occlusion_radius_m", d.occlusion_radius_m, ge=0.0),
        position_std_m=ct.number("position_std_m", d.position_std_m, ge=0.0),
        position_std_per_m2=ct.number("position_std_per_m2", d.position_std_per_m2, ge=0.0),
        attitude_std_rad=ct.number("attitude_std_rad", d.attitude_std_rad, ge=0.0),
        attitude_std_per_m=ct.number("attitude_std_per_m", d.attitude_std_per_m, ge=0.0),
    )  # fmt: skip
    ct.done()
    return cam


def _mount(m: Table) -> CameraMount:
    d = CameraMount()
    r, p, y = m.vector("rpy_deg", 3, d.rpy_deg)
    cam = CameraMount((r, p, y), m.number("hfov_deg", d.hfov_deg, gt=0.0, le=360.0),
                      m.number("vfov_deg", d.vfov_deg, gt=0.0, le=180.0))  # fmt: skip
    m.done()
    return cam
