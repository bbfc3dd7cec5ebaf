"""The ``[sitl]`` section of a scenario file (docs/sitl.md lists every key).

The SITL reads the shared scenario (vehicles, initial states, vehicle model, disturbances,
control rate) through :mod:`rdv_mav.config` and its own section here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rdv_mav.config import ConfigError, Scenario
from rdv_mav.config.faults import SITL_KINDS, FaultSpec, only, parse_faults
from rdv_mav.config.reader import Table
from rdv_mav.link.impairment import ImpairmentSpec, derive_seed
from rdv_mav.link.spec import parse_link_policy
from sim.autopilot import Fault
from sim.personality.ardupilot import ArduOptions
from sim.personality.px4 import Px4Options

CLOCKS = ("realtime", "lockstep")
AUTOPILOTS = ("px4", "ardupilot")
SYSIDS = ("configured", "autopilot_default")
STREAMS = {
    # message name: MAVLink id (every stream the SITL can send; rates per personality below)
    "HEARTBEAT": 0,
    "SYS_STATUS": 1,
    "SYSTEM_TIME": 2,
    "GPS_RAW_INT": 24,
    "GPS_STATUS": 25,
    "ATTITUDE": 30,
    "ATTITUDE_QUATERNION": 31,
    "LOCAL_POSITION_NED": 32,
    "GLOBAL_POSITION_INT": 33,
    "SERVO_OUTPUT_RAW": 36,
    "NAV_CONTROLLER_OUTPUT": 62,
    "VFR_HUD": 74,
    "POSITION_TARGET_LOCAL_NED": 85,
    "ATTITUDE_TARGET": 83,
    "HIGHRES_IMU": 105,
    "TIMESYNC": 111,
    "BATTERY_STATUS": 147,
    "ALTITUDE": 141,
    "ESTIMATOR_STATUS": 230,
    "WIND_COV": 231,
    "VIBRATION": 241,
    "HOME_POSITION": 242,
    "EXTENDED_SYS_STATE": 245,
    "ODOMETRY": 331,
    "UTM_GLOBAL_POSITION": 340,
}
# PX4's "onboard" MAVLink mode on the offboard link (autopilot-facts §2.8, §2.9), Hz
PX4_STREAM_RATES = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "SYSTEM_TIME": 1.0, "GPS_RAW_INT": 10.0, "GPS_STATUS": 1.0,
    "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 30.0, "GLOBAL_POSITION_INT": 50.0,
    "SERVO_OUTPUT_RAW": 10.0, "NAV_CONTROLLER_OUTPUT": 10.0, "VFR_HUD": 10.0, "POSITION_TARGET_LOCAL_NED": 10.0,
    "ATTITUDE_TARGET": 10.0, "HIGHRES_IMU": 50.0, "TIMESYNC": 10.0, "BATTERY_STATUS": 0.5, "ALTITUDE": 10.0,
    "ESTIMATOR_STATUS": 1.0, "WIND_COV": 10.0, "VIBRATION": 0.5, "HOME_POSITION": 0.5, "EXTENDED_SYS_STATE": 5.0,
    "ODOMETRY": 30.0, "UTM_GLOBAL_POSITION": 1.0,
}  # fmt: skip
# PX4's "normal" MAVLink mode on the ground-station link (PX4 mavlink_main.cpp MAVLINK_MODE_NORMAL), Hz
PX4_GCS_STREAM_RATES = {name: 0.0 for name in STREAMS} | {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "SYSTEM_TIME": 1.0, "GPS_RAW_INT": 1.0, "ATTITUDE": 15.0,
    "LOCAL_POSITION_NED": 1.0, "GLOBAL_POSITION_INT": 5.0, "SERVO_OUTPUT_RAW": 1.0, "NAV_CONTROLLER_OUTPUT": 1.0,
    "VFR_HUD": 4.0, "POSITION_TARGET_LOCAL_NED": 1.5, "ATTITUDE_TARGET": 2.0, "BATTERY_STATUS": 0.5, "ALTITUDE": 1.0,
    "ESTIMATOR_STATUS": 0.5, "WIND_COV": 0.5, "VIBRATION": 0.1, "HOME_POSITION": 0.5, "EXTENDED_SYS_STATE": 1.0,
    "UTM_GLOBAL_POSITION": 0.5,
}  # fmt: skip
# ArduCopter streams almost nothing unasked (autopilot-facts §3.13)
ARDUPILOT_STREAM_RATES = {name: 0.0 for name in STREAMS} | {"HEARTBEAT": 1.0}
DEFAULT_STREAM_RATES = {"px4": PX4_STREAM_RATES, "ardupilot": ARDUPILOT_STREAM_RATES}
DEFAULT_GCS_STREAM_RATES = {"px4": PX4_GCS_STREAM_RATES, "ardupilot": ARDUPILOT_STREAM_RATES}
PX4_DEFAULT_BIND_BASE = 14580  # the PX4 SITL layout (autopilot-facts §2.11)
PX4_GCS_BIND_BASE = 18570
ARDUPILOT_TCP_BASE = 5760  # ArduPilot SITL serial0, instance i at 5760 + 10 i (autopilot-facts §3.14)
TCP_STRIDE = 10


@dataclass(frozen=True)
class ThrustModel:
    """``[sitl.thrust]``: how the normalised thrust setpoint ``x`` (0..1) becomes force, and the
    vehicle's linear drag (docs/sitl.md, "Thrust model"; docs/decisions.md D44). All defaults: the
    exact-linear vehicle, ``T = x max_thrust_N``, no drag.

    ``T(x) = T_max (c x^2 + (1 - c) x)``, with ``T_max`` chosen so that ``T(hover_true) = m g``:
    ``hover_true`` is the fraction that really hovers, whatever the autopilot advertises
    (``sitl.hover_thrust_param``, PX4 MPC_THR_HOVER / ArduPilot MOT_THST_HOVER)."""

    hover_true: float | tuple[float, ...] | None = None  # fraction (or one per vehicle); None: m g / vehicle.max_thrust_N

    def hover_of(self, index: int) -> float | None:
        """Vehicle ``index``'s (0-based) true hover fraction, or None."""
        h = self.hover_true
        return h[index] if isinstance(h, tuple) else h
    curve: float = 0.0  # c, -1 < c < 1: the residual curvature left when THR_MDL_FAC / MOT_THST_EXPO is wrong
    drag_N_per_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)  # linear drag k per NED axis: F = -k v, N/(m/s)

    @property
    def exact_linear(self) -> bool:
        return self.hover_true is None and self.curve == 0.0

    @property
    def has_drag(self) -> bool:
        return any(k != 0.0 for k in self.drag_N_per_mps)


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
    stream_rates_hz: dict[str, float]  # offboard link
    gcs_stream_rates_hz: dict[str, float]  # ground-station link (and other peers)
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    autopilot: str  # "px4" | "ardupilot": the personality (sim/personality/)
    sysid: str  # "configured" (vehicles.N.system_id) | "autopilot_default" (PX4 1 + i, ArduPilot 1)
    px4: Px4Options
    ardupilot: ArduOptions
    local_position_max_hz: float  # 0 = uncapped
    gcs_bind_port_base: int  # vehicle i's ground-station socket binds this + i (0: an OS-chosen port)
    tcp_port_base: int  # -1: no TCP listener; 0: OS-chosen; else vehicle i listens on this + 10 i
    start_on_ground: tuple[bool, ...]  # per vehicle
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
    thrust: ThrustModel
    radio_latency_ticks: int
    radio_relay_msgids: tuple[int, ...]
    # link impairments (rdv_mav.link, docs/link.md): spec per directed graph edge, 0-based (src, dst)
    radio_links: dict[tuple[int, int], ImpairmentSpec] = field(default_factory=dict)
    faults: dict[int, tuple[Fault, ...]] = field(default_factory=dict)  # 0-based vehicle -> arming faults
    fault_entries: tuple[FaultSpec, ...] = ()  # the scenario's [[faults]] (all kinds; sim/failures.py)
    # MAVLink 2 signing like an autopilot with a key set (docs/SECURITY.md): "" = off; relative to the config
    signing_key_dir: str = ""
    # per-vehicle GNSS position bias, m, NED, added to every position the SITL reports (not ground truth)
    gnss_bias_ned_m: tuple[tuple[float, float, float], ...] = ()
    # SET_MESSAGE_INTERVAL for these message ids is answered DENIED (an autopilot that refuses a stream request)
    refused_interval_msgids: tuple[int, ...] = ()
    # per vehicle: where its offboard link sends (the companion's address); () = ``host`` for every vehicle
    offboard_hosts: tuple[str, ...] = ()
    # end the run (before duration) once every vehicle has flown and is disarmed again, after this many s; <0: off
    end_when_landed_s: float = -1.0

    def offboard_host(self, i: int) -> str:
        """Where vehicle ``i`` (0-based) sends its offboard link: ``offboard_hosts[i]``, else ``host``."""
        return self.offboard_hosts[i] if self.offboard_hosts else self.host

    @property
    def offboard_loss_timeout_s(self) -> float:
        return self.px4.offboard_loss_timeout_s

    def fault_entries_of(self, index: int) -> tuple[FaultSpec, ...]:
        """The SITL's own ``[[faults]]`` entries for vehicle ``index`` (0-based)."""
        return tuple(f for f in only(self.fault_entries, SITL_KINDS) if f.vehicle == index + 1)

    def stream_interval_s(self, name: str, link: str = "offboard") -> float:
        r = (self.stream_rates_hz if link == "offboard" else self.gcs_stream_rates_hz)[name]
        return 0.0 if r <= 0 else 1.0 / r


def _bridge_key_dir(scenario: Scenario) -> str:
    """Default: the bridges' key folder, so one key (bridge.signing_key_dir) signs both sides."""
    b = scenario.raw.get("bridge", {})
    v = b.get("signing_key_dir", "") if isinstance(b, dict) else ""
    return v if isinstance(v, str) else ""


def parse_sitl(scenario: Scenario) -> SitlConfig:
    raw = scenario.raw.get("sitl", {})
    t = Table(raw, "sitl", scenario.source, set(scenario.overridden))
    autopilot = t.string("autopilot", "px4", choices=AUTOPILOTS)
    rates, gcs_rates = _stream_rates(t, autopilot)
    gr = t.table("ground")
    ra = t.table("radio")
    bind_base = t.integer("bind_port_base", PX4_DEFAULT_BIND_BASE, ge=1, lt=65536)
    px4_layout = bind_base == PX4_DEFAULT_BIND_BASE
    ground_start = _ground_start(t, scenario.n)
    px4, ardu = _personality_options(t, autopilot)
    cfg = SitlConfig(
        host=t.string("host", "127.0.0.1"),
        bind_port_base=bind_base,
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
        gcs_stream_rates_hz=gcs_rates,
        home_lat_deg=t.number("home_lat_deg", 43.6629, ge=-90.0, lt=90.0001),
        home_lon_deg=t.number("home_lon_deg", -79.3957, ge=-180.0, lt=180.0001),
        home_alt_m=t.number("home_alt_m", 150.0),
        autopilot=autopilot,
        sysid=t.string("sysid", "configured", choices=SYSIDS),
        px4=px4,
        ardupilot=ardu,
        local_position_max_hz=t.number("local_position_max_hz", 125.0 if autopilot == "px4" else 0.0, ge=0.0),
        gcs_bind_port_base=t.integer("gcs_bind_port_base", PX4_GCS_BIND_BASE if px4_layout else 0, ge=0, lt=65536),
        tcp_port_base=t.integer("tcp_port_base", (ARDUPILOT_TCP_BASE if px4_layout else 0) if autopilot == "ardupilot"
                                else -1, ge=-1, lt=65536),
        start_on_ground=ground_start,
        rate_time_constant_s=t.number("rate_time_constant_s", 0.03, gt=0.0),
        motor_time_constant_s=t.number("motor_time_constant_s", 0.02, ge=0.0),
        max_torque_Nm=t.number("max_torque_Nm", 100.0, gt=0.0),
        max_rate_radps=t.number("max_rate_radps", 20.0, gt=0.0),
        accel_noise_max_mps2=t.number("accel_noise_max_mps2", 0.0, ge=0.0),
        hold_kp_per_s2=t.number("hold_kp_per_s2", 1.0, gt=0.0),
        hold_kd_per_s=t.number("hold_kd_per_s", 1.8, gt=0.0),
        hold_attitude_gain_per_s=t.number("hold_attitude_gain_per_s", 6.0, gt=0.0),
        ground_enabled=gr.boolean("enabled", any(ground_start)),
        ground_z_m=gr.number("z_m", 0.0),
        crash_speed_mps=gr.number("crash_speed_mps", 3.0, gt=0.0),
        ground_truth_rate_hz=t.number("ground_truth_rate_hz", 50.0, gt=0.0),
        thrust=_thrust_model(t.table("thrust"), scenario.n),
        radio_latency_ticks=ra.integer("latency_ticks", 1, ge=1),
        radio_relay_msgids=tuple(int(m) for m in _int_list(ra, "relay_msgids")),
        radio_links=_radio_links(ra, scenario),
        faults=_faults(t, scenario.n),
        fault_entries=parse_faults(scenario.raw, scenario.n, scenario.source, scenario.overridden, streams=STREAMS),
        signing_key_dir=t.string("signing_key_dir", _bridge_key_dir(scenario)),
        gnss_bias_ned_m=_gnss_bias(t, scenario),
        refused_interval_msgids=tuple(_int_list(t, "refused_interval_msgids")),
        offboard_hosts=_offboard_hosts(t, scenario.n),
        end_when_landed_s=t.number("end_when_landed_s", -1.0),
    )
    gr.done()
    ra.done()
    t.done()
    _check_layout(cfg, scenario)
    return cfg


def _stream_rates(t: Table, autopilot: str) -> tuple[dict[str, float], dict[str, float]]:
    """``[sitl.streams_hz]``: the offboard link's rates and the other link's."""
    st = t.table("streams_hz")
    rates: dict[str, float] = {}
    for name, default in DEFAULT_STREAM_RATES[autopilot].items():
        rates[name] = st.number(name, default, ge=0.0)
    st.done()
    # [sitl.streams_hz] keys set both links; the rest are the personality's per-link defaults
    gcs_rates = {name: (rates[name] if st.has(name) else r) for name, r in DEFAULT_GCS_STREAM_RATES[autopilot].items()}
    if rates["HEARTBEAT"] < 1.0:
        raise st.fail("HEARTBEAT", rates["HEARTBEAT"], "clients drop a vehicle after ~3 s of silence: keep >= 1 Hz")
    return rates, gcs_rates


def _personality_options(t: Table, autopilot: str) -> tuple[Px4Options, ArduOptions]:
    px4 = Px4Options(
        offboard_loss_timeout_s=t.number("COM_OF_LOSS_T_s", 1.0, gt=0.0),
        failsafe_delay_s=t.number("px4_failsafe_delay_s", 0.4, ge=0.0),
        failsafe_clear_s=t.number("px4_failsafe_clear_s", 0.5, ge=0.0),
        failsafe_descend_mps=t.number("px4_failsafe_descend_mps", 0.85, gt=0.0),
        failsafe_land_after_s=t.number("failsafe_land_after_s", 0.0, ge=0.0),
        hover_thrust=t.number("hover_thrust_param", 0.5 if autopilot == "px4" else 0.39, gt=0.0, lt=1.0),
        land_speed_mps=t.number("land_speed_mps", 0.7, gt=0.0),
        takeoff_speed_mps=t.number("takeoff_speed_mps", 1.5, gt=0.0),
        takeoff_alt_m=t.number("takeoff_alt_m", 2.5, gt=0.0),
        disarm_land_s=t.number("disarm_land_s", 2.0),
        disarm_preflight_s=t.number("disarm_preflight_s", 10.0),
    )
    ardu = ArduOptions(
        position_ready_s=t.number("ekf_position_ready_s", 20.0, ge=0.0),
        hover_thrust=px4.hover_thrust,
        hover_learn=t.integer("hover_learn", 2, ge=0, lt=3),
        guid_timeout_s=t.number("guid_timeout_s", 3.0, gt=0.0),
        disarm_delay_s=t.integer("disarm_delay_s", 10, ge=0),
    )
    return px4, ardu


def _check_layout(cfg: SitlConfig, scenario: Scenario) -> None:
    """What no single key can be checked for: the ground plane a ground start needs, the physics
    rate against the control tick, and the port ranges."""
    ground_start = cfg.start_on_ground
    if any(ground_start) and not cfg.ground_enabled:
        raise ConfigError(f"{scenario.source}: sitl.start_on_ground needs the ground plane: remove sitl.ground.enabled = false")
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
    if cfg.gcs_bind_port_base:
        ports += [cfg.gcs_bind_port_base + i for i in range(scenario.n)]
    if len(set(ports)) != len(ports) or cfg.gcs_port in ports:
        raise ConfigError(
            f"{scenario.source}: sitl port ranges overlap: bind {cfg.bind_port_base}+i, offboard "
            f"{cfg.offboard_port_base}+i, gcs bind {cfg.gcs_bind_port_base or 'any'}+i, gcs {cfg.gcs_port} "
            f"for {scenario.n} vehicles"
        )
    if cfg.tcp_port_base > 0 and cfg.tcp_port_base + TCP_STRIDE * (scenario.n - 1) > 65535:
        raise ConfigError(f"{scenario.source}: sitl.tcp_port_base = {cfg.tcp_port_base}: ports exceed 65535 for {scenario.n} vehicles")
    if max(ports) > 65535:
        raise ConfigError(f"{scenario.source}: sitl ports exceed 65535 for {scenario.n} vehicles")


def _thrust_model(th: Table, n: int) -> ThrustModel:
    hover: float | tuple[float, ...] | None = None
    if isinstance(th.data.get("hover_true"), list):  # one per vehicle (the envelope study's ±7 %, D56)
        v = th.raw("hover_true")
        if not (len(v) == n and all(isinstance(c, (int, float)) and not isinstance(c, bool) and 0 < c < 1 for c in v)):
            raise th.fail("hover_true", v, f"expected a fraction 0 < h < 1, or {n} of them (one per vehicle)")
        hover = tuple(float(c) for c in v)
    elif th.has("hover_true"):
        hover = th.number("hover_true", gt=0.0, lt=1.0)
    curve = th.number("curve", 0.0, gt=-1.0, lt=1.0)  # |c| < 1: T(x) rises over the whole 0..1
    v = th.raw("drag_N_per_mps", 0.0)
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0:
        drag = (float(v),) * 3
    elif isinstance(v, list) and len(v) == 3:
        dn, de, dd = th.vector("drag_N_per_mps", 3, nonneg=True)
        drag = (dn, de, dd)
    else:
        raise th.fail("drag_N_per_mps", v, "expected a number >= 0 (every axis) or [north, east, down] >= 0, N/(m/s)")
    th.done()
    return ThrustModel(hover, curve, drag)


def _radio_links(ra: Table, scenario: Scenario) -> dict[tuple[int, int], ImpairmentSpec]:
    """``[sitl.radio]`` spec keys (every link) and ``[[sitl.radio.links]]`` rules, resolved for
    every directed graph edge (so an inconsistent combination is an error before anything runs)."""
    policy = parse_link_policy(ra, scenario.n)
    if policy.ideal:
        return {}
    specs = {(i, j): policy.spec_for(i + 1, j + 1) for i in range(scenario.n) for j in scenario.link_neighbours(i)}
    return {k: v for k, v in specs.items() if not v.ideal}


def _gnss_bias(t: Table, scenario: Scenario) -> tuple[tuple[float, float, float], ...]:
    """``gnss_bias_m``: each vehicle's reported position is off by a constant vector of this length
    (m, default 0) in a direction drawn uniformly on the sphere, seeded by ``gnss_bias_seed``
    (default ``scenario.seed``) and the vehicle id. With the separation guard on, the guard keeps the
    REPORTED positions ``D`` apart, so the true distance is at least ``D - 2 b``: the config must have
    ``separation.min_distance_m >= 2 gnss_bias_m + separation.margin_m`` (docs/separation.md)."""
    b = t.number("gnss_bias_m", 0.0, ge=0.0)
    seed = t.integer("gnss_bias_seed", scenario.seed, ge=0)
    sep = scenario.separation
    if sep is not None and not sep.min_distance_m >= 2.0 * b + sep.margin_m:
        raise t.fail("gnss_bias_m", b, f"separation.min_distance_m = {sep.min_distance_m:g} must be at least "
                     f"2 x gnss_bias_m + separation.margin_m = {2.0 * b + sep.margin_m:g}: the guard keeps the "
                     "reported positions apart, each off by up to the bias")  # fmt: skip
    if b == 0.0:
        return ()
    import numpy as np

    out = []
    for i in range(scenario.n):
        d = np.random.default_rng(derive_seed(seed, "sitl.gnss_bias", i + 1)).normal(size=3)
        d = d / np.linalg.norm(d)
        out.append((float(b * d[0]), float(b * d[1]), float(b * d[2])))
    return tuple(out)


def _ground_start(t: Table, n: int) -> tuple[bool, ...]:
    """``start_on_ground``: false (the paper's frozen mid-air start), true (every vehicle), or an
    array of 1-based vehicle ids."""
    v = t.raw("start_on_ground", False)
    if isinstance(v, bool):
        return (v,) * n
    if isinstance(v, list) and all(isinstance(c, int) and not isinstance(c, bool) and 1 <= c <= n for c in v):
        return tuple(i + 1 in v for i in range(n))
    raise t.fail("start_on_ground", v, f"expected true, false or an array of vehicle ids 1..{n}")


def _faults(t: Table, n: int) -> dict[int, tuple[Fault, ...]]:
    """``[[sitl.faults]]``: ``vehicle`` (1-based id, array of ids, or "*"), ``text`` (the reason
    the autopilot gives), ``from_s`` (simulated s since boot, default 0), ``until_s`` (default:
    until the end of the run)."""
    if not t.has("faults"):
        return {}
    out: dict[int, list[Fault]] = {}
    for ft in t.tables("faults"):
        who = ft.raw("vehicle")
        if who == "*":
            ids = list(range(1, n + 1))
        elif isinstance(who, int) and not isinstance(who, bool):
            ids = [who]
        elif isinstance(who, list):
            ids = who
        else:
            ids = None
        if ids is None or not all(isinstance(c, int) and not isinstance(c, bool) and 1 <= c <= n for c in ids):
            raise ft.fail("vehicle", who, f"expected a vehicle id 1..{n}, an array of them, or \"*\"")
        text = ft.string("text")
        if not 0 < len(text) <= 35:
            raise ft.fail("text", text, "expected 1..35 characters (it goes into a 50-character STATUSTEXT)")
        start = ft.number("from_s", 0.0, ge=0.0)
        until = ft.number("until_s", math.inf, gt=start) if ft.has("until_s") else math.inf
        ft.done()
        for i in ids:
            out.setdefault(i - 1, []).append(Fault(text, start, until))
    return {k: tuple(v) for k, v in out.items()}


def _offboard_hosts(t: Table, n: int) -> tuple[str, ...]:
    """``sitl.offboard_hosts``: one address per vehicle, where its offboard link sends (a companion on
    another host or network namespace; docs/faults.md "Across hosts"); absent = ``sitl.host`` for all."""
    v = t.raw("offboard_hosts", None)
    if v is None:
        return ()
    if not (isinstance(v, list) and len(v) == n and all(isinstance(h, str) and h for h in v)):
        raise t.fail("offboard_hosts", v, f"expected {n} addresses, one per vehicle (where its companion listens)")
    return tuple(v)


def _int_list(t: Table, name: str) -> list[int]:
    v = t.raw(name, [])
    if not isinstance(v, list) or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c < 2**24 for c in v):
        raise t.fail(name, v, "expected an array of MAVLink message ids")
    return v
