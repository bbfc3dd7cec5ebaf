"""The ``[sitl]`` section of a scenario file (docs/sitl.md lists every key).

The SITL reads the shared scenario (vehicles, initial states, vehicle model, disturbances,
control rate) through :mod:`rdv_mav.config` and its own section here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rdv_mav.config import ConfigError, Scenario
from rdv_mav.config.reader import Table
from rdv_mav.link.impairment import ImpairmentSpec
from rdv_mav.link.spec import parse_link_policy

CLOCKS = ("realtime", "lockstep")
STREAMS = {
    # message name: (MAVLink id, default rate Hz)
    "HEARTBEAT": (0, 1.0),
    "SYS_STATUS": (1, 1.0),
    "SYSTEM_TIME": (2, 1.0),
    "ATTITUDE": (30, 10.0),
    "ATTITUDE_QUATERNION": (31, 50.0),
    "LOCAL_POSITION_NED": (32, 50.0),
    "GLOBAL_POSITION_INT": (33, 10.0),
    "HIGHRES_IMU": (105, 50.0),
    "EXTENDED_SYS_STATE": (245, 1.0),
}


@dataclass(frozen=True)
class SitlConfig:
    host: str
    bind_port_base: int
    offboard_port_base: int
    gcs_host: str
    gcs_port: int  # 0: no ground-station output
    physics_rate_hz: float
    speed: float
    lockstep_timeout_s: float
    lockstep_release_s: float
    lockstep_bundle: bool
    release_timeout_s: float
    stream_rates_hz: dict[str, float]
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    offboard_loss_timeout_s: float  # COM_OF_LOSS_T
    failsafe_land_after_s: float
    land_speed_mps: float
    rate_time_constant_s: float
    motor_time_constant_s: float
    max_torque_Nm: float
    max_rate_radps: float
    accel_noise_max_mps2: float
    hold_kp_per_s2: float
    hold_kd_per_s: float
    hold_attitude_gain_per_s: float
    ground_enabled: bool
    ground_z_m: float
    crash_speed_mps: float
    ground_truth_rate_hz: float
    radio_latency_ticks: int
    radio_relay_msgids: tuple[int, ...]
    # link impairments (rdv_mav.link, docs/link.md): spec per directed graph edge, 0-based (src, dst)
    radio_links: dict[tuple[int, int], ImpairmentSpec] = field(default_factory=dict)

    def stream_interval_s(self, name: str) -> float:
        r = self.stream_rates_hz[name]
        return 0.0 if r <= 0 else 1.0 / r


def parse_sitl(scenario: Scenario) -> SitlConfig:
    raw = scenario.raw.get("sitl", {})
    t = Table(raw, "sitl", scenario.source, set(scenario.overridden))
    st = t.table("streams_hz")
    rates = {}
    for name, (_, default) in STREAMS.items():
        rates[name] = st.number(name, default, ge=0.0)
    st.done()
    if rates["HEARTBEAT"] < 1.0:
        raise st.fail("HEARTBEAT", rates["HEARTBEAT"], "clients drop a vehicle after ~3 s of silence: keep >= 1 Hz")
    gr = t.table("ground")
    ra = t.table("radio")
    cfg = SitlConfig(
        host=t.string("host", "127.0.0.1"),
        bind_port_base=t.integer("bind_port_base", 14580, ge=1, lt=65536),
        offboard_port_base=t.integer("offboard_port_base", 14540, ge=1, lt=65536),
        gcs_host=t.string("gcs_host", "127.0.0.1"),
        gcs_port=t.integer("gcs_port", 14550, ge=0, lt=65536),
        physics_rate_hz=t.number("physics_rate_hz", 1000.0, gt=0.0),
        speed=t.number("speed", 1.0, gt=0.0),
        lockstep_timeout_s=t.number("lockstep_timeout_s", 0.5, gt=0.0),
        lockstep_release_s=t.number("lockstep_release_s", 10.0, ge=0.0),
        lockstep_bundle=t.boolean("lockstep_bundle", True),
        release_timeout_s=t.number("release_timeout_s", 0.0, ge=0.0),
        stream_rates_hz=rates,
        home_lat_deg=t.number("home_lat_deg", 43.6629, ge=-90.0, lt=90.0001),
        home_lon_deg=t.number("home_lon_deg", -79.3957, ge=-180.0, lt=180.0001),
        home_alt_m=t.number("home_alt_m", 150.0),
        offboard_loss_timeout_s=t.number("COM_OF_LOSS_T_s", 1.0, gt=0.0),
        failsafe_land_after_s=t.number("failsafe_land_after_s", 5.0, ge=0.0),
        land_speed_mps=t.number("land_speed_mps", 0.7, gt=0.0),
        rate_time_constant_s=t.number("rate_time_constant_s", 0.03, gt=0.0),
        motor_time_constant_s=t.number("motor_time_constant_s", 0.02, ge=0.0),
        max_torque_Nm=t.number("max_torque_Nm", 100.0, gt=0.0),
        max_rate_radps=t.number("max_rate_radps", 20.0, gt=0.0),
        accel_noise_max_mps2=t.number("accel_noise_max_mps2", 0.0, ge=0.0),
        hold_kp_per_s2=t.number("hold_kp_per_s2", 1.0, gt=0.0),
        hold_kd_per_s=t.number("hold_kd_per_s", 1.8, gt=0.0),
        hold_attitude_gain_per_s=t.number("hold_attitude_gain_per_s", 6.0, gt=0.0),
        ground_enabled=gr.boolean("enabled", False),
        ground_z_m=gr.number("z_m", 0.0),
        crash_speed_mps=gr.number("crash_speed_mps", 3.0, gt=0.0),
        ground_truth_rate_hz=t.number("ground_truth_rate_hz", 50.0, gt=0.0),
        radio_latency_ticks=ra.integer("latency_ticks", 1, ge=1),
        radio_relay_msgids=tuple(int(m) for m in _int_list(ra, "relay_msgids")),
        radio_links=_radio_links(ra, scenario),
    )
    gr.done()
    ra.done()
    t.done()
    ratio = cfg.physics_rate_hz / scenario.controller.control_rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(
            f"{scenario.source}: sitl.physics_rate_hz = {cfg.physics_rate_hz:g}: must be a whole multiple of "
            f"controller.control_rate_hz = {scenario.controller.control_rate_hz:g} (the lockstep tick)"
        )
    period_ms = 1000.0 / scenario.controller.control_rate_hz
    if abs(period_ms - round(period_ms)) > 1e-9:
        raise ConfigError(
            f"{scenario.source}: controller.control_rate_hz = {scenario.controller.control_rate_hz:g}: the lockstep "
            "tick is stamped in whole milliseconds (time_boot_ms); use a rate whose period is a whole number of ms "
            "(e.g. 100, 125, 200, 250, 500, 1000)"
        )
    ports = [cfg.bind_port_base + i for i in range(scenario.n)] + [cfg.offboard_port_base + i for i in range(scenario.n)]
    if len(set(ports)) != len(ports) or cfg.gcs_port in ports:
        raise ConfigError(
            f"{scenario.source}: sitl port ranges overlap: bind {cfg.bind_port_base}+i, offboard "
            f"{cfg.offboard_port_base}+i, gcs {cfg.gcs_port} for {scenario.n} vehicles"
        )
    if max(ports) > 65535:
        raise ConfigError(f"{scenario.source}: sitl ports exceed 65535 for {scenario.n} vehicles")
    return cfg


def _radio_links(ra: Table, scenario: Scenario) -> dict[tuple[int, int], ImpairmentSpec]:
    """``[sitl.radio]`` spec keys (every link) and ``[[sitl.radio.links]]`` rules, resolved for
    every directed graph edge (so an inconsistent combination is an error before anything runs)."""
    policy = parse_link_policy(ra, scenario.n)
    if policy.ideal:
        return {}
    specs = {(i, j): policy.spec_for(i + 1, j + 1) for i in range(scenario.n) for j in scenario.neighbours(i)}
    return {k: v for k, v in specs.items() if not v.ideal}


def _int_list(t: Table, name: str) -> list[int]:
    v = t.raw(name, [])
    if not isinstance(v, list) or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c < 2**24 for c in v):
        raise t.fail(name, v, "expected an array of MAVLink message ids")
    return v
