"""The ``[sensing]`` scenario table (rdv_mav/config/sensing.py, docs/config.md): defaults, values and
one-line errors."""

from __future__ import annotations

import pytest

from rdv_mav.config import ConfigError
from rdv_mav.sensing import SensingSpec
from tests.conftest import paper


def test_defaults_are_the_shared_frame():
    s = paper().sensing
    assert s == SensingSpec(seed=1, estimator=s.estimator) and not s.relative
    assert s.estimator.mass_kg == 2.0 and s.ideal.rate_hz is None and s.ideal.latency_s == 0.0


def test_camera_values_and_the_gyro_noise_default_are_read():
    s = paper("sensing.model='camera'", "sensing.camera.rate_hz=15", "sensing.camera.max_range_m=40",
              "sensing.camera.cameras=[{rpy_deg=[0, 90, 0], hfov_deg=120, vfov_deg=90}, {rpy_deg=[0, 0, 180]}]").sensing  # fmt: skip
    c = s.camera
    assert s.model == "camera" and c.rate_hz == 15.0 and c.max_range_m == 40.0 and len(c.cameras) == 2
    assert c.cameras[0].rpy_deg == (0.0, 90.0, 0.0) and c.cameras[0].hfov_deg == 120.0
    assert c.cameras[1].hfov_deg == 90.0 and c.cameras[1].vfov_deg == 70.0  # the mount defaults
    assert c.latency_min_s == 0.03 and c.latency_max_s == 0.08 and c.detection_probability == 0.95
    # the paper's gyro noise: uniform in a 0.5 rad/s ball (per-axis variance r²/5), held 4 ms
    assert s.estimator.gyro_noise_psd_rad2ps == pytest.approx(0.25 / 5 * 0.004, rel=1e-12)
    assert paper("disturbances.enabled=false").sensing.estimator.gyro_noise_psd_rad2ps == 0.0


def test_values_are_read():
    s = paper("sensing.mode='relative'", "sensing.seed=9", "sensing.ideal.rate_hz=30", "sensing.ideal.latency_s=0.05",
              "sensing.ideal.position_std_m=0.1", "sensing.estimator.acceleration='constant_velocity'",
              "sensing.estimator.gate_probability=0.999").sensing  # fmt: skip
    assert s.relative and s.seed == 9 and s.ideal.rate_hz == 30.0 and s.ideal.latency_s == 0.05
    assert s.ideal.position_std_m == 0.1 and s.estimator.acceleration == "constant_velocity"
    assert s.estimator.gate_probability == 0.999


@pytest.mark.parametrize("sets, message", [
    (["sensing.mode='gps'"], "sensing.mode = 'gps' (from --set): must be one of 'shared_frame', 'relative'"),
    (["sensing.model='lidar'"], "sensing.model = 'lidar' (from --set): must be one of 'ideal', 'camera'"),
    (["sensing.camera.rate_hz=500"], "sensing.camera.rate_hz = 500.0 (from --set): must be <= controller.control_rate_hz"),
    (["sensing.camera.latency_min_s=0.1", "sensing.camera.latency_max_s=0.05"],
     "sensing.camera.latency_max_s = 0.05 (from --set): must be >= sensing.camera.latency_min_s = 0.1"),
    (["sensing.model='camera'", "sensing.camera.latency_max_s=0.6", "sensing.estimator.buffer_s=1"],
     "sensing.camera.latency_max_s = 0.6: every estimate would be at least that old"),
    (["sensing.camera.detection_probability=1.5"], "must be <= 1"),
    (["sensing.camera.cameras=[{hfov_deg=400}]"], "sensing.camera.cameras.1.hfov_deg = 400.0: must be <= 360"),
    (["sensing.camera.cameras=[{vfov_deg=90, fov=3}]"], "sensing.camera.cameras.1.fov: unknown key"),
    (["sensing.camera.cameras=[]"], "expected a non-empty array of tables"),
    (["sensing.estimator.gyro_noise_psd_rad2ps=-1"], "must be >= 0"),
    (["sensing.ideal.rate_hz=1000"], "must be <= controller.control_rate_hz = 250"),
    (["sensing.ideal.position_std_m=-1"], "sensing.ideal.position_std_m = -1.0 (from --set): must be >= 0"),
    (["sensing.ideal.latency_s=0.5"], "sensing.ideal.latency_s = 0.5: every estimate would be at least that old"),
    (["sensing.estimator.gate_probability=1"], "must be < 1"),
    (["sensing.estimator.fade_end_s=0.05"], "must be > sensing.estimator.fade_start_s = 0.1"),
    (["sensing.estimator.buffer_s=0.2"], "must be >= sensing.estimator.fade_end_s = 0.5"),
    (["sensing.ideal.range_m=5"], "sensing.ideal.range_m (from --set): unknown key"),
    (["sensing.mode='relative'", "controller.drift_removal.enabled=true"], "controller.drift_removal needs a shared frame"),
    (["sensing.mode='relative'", "controller.anchor.enabled=true"], "controller.anchor needs a shared frame"),
])  # fmt: skip
def test_errors_name_the_key(sets, message):
    with pytest.raises(ConfigError, match=None) as e:
        paper(*sets)
    assert message in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_the_camera_pipeline_port_is_for_relative_mode_only():
    from rdv_mav.bridge.config import parse_bridge

    assert parse_bridge(paper("sensing.mode='relative'", "bridge.sensing_port_base=16540")).sensing_port_base == 16540
    assert parse_bridge(paper()).sensing_port_base == 0
    with pytest.raises(ConfigError, match="bridge.sensing_port_base = 16540: a camera pipeline's port is only read in "
                                          "relative mode"):  # fmt: skip
        parse_bridge(paper("bridge.sensing_port_base=16540"))
    with pytest.raises(ConfigError, match="vehicle 5 would listen on port 65538"):
        parse_bridge(paper("sensing.mode='relative'", "bridge.sensing_port_base=65534"))
