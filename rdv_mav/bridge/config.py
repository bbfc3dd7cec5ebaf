"""The ``[bridge]`` section (docs/bridge.md lists every key)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from rdv_mav.bridge.autopilot.companion_loss import CompanionLossConfig, parse_companion_loss
from rdv_mav.bridge.geofence import GeofenceConfig, parse_geofence
from rdv_mav.bridge.realtime import RealtimeOptions, parse_realtime
from rdv_mav.bridge.supervisor.agreement import MAX_VEHICLES
from rdv_mav.bridge.supervisor.flight import PhaseConfig, parse_phases
from rdv_mav.bridge.supervisor.lost import LostMemberConfig, complete, parse_lost_member
from rdv_mav.config import ConfigError, Scenario
from rdv_mav.config.reader import Table
from rdv_mav.mavlink.tlog import MIN_SEGMENT_BYTES

AUTOPILOTS = ("px4", "ardupilot")
# ArduPilot Copter GUIDED: thrust is normalised collective thrust only with GUID_OPTIONS bit 3, and
# the autopilot must not divide it by cos(tilt) on top of the controller's own law (PROTOCOL.md).
DEFAULT_PARAMS = {"px4": {}, "ardupilot": {"GUID_OPTIONS": 8, "ATC_ANGLE_BOOST": 0}}


@dataclass(frozen=True)
class BridgeConfig:
    autopilot: str
    autopilot_host: str
    autopilot_port_base: int  # vehicle i's bridge listens here (+i) for its autopilot (PX4: 14540+i)
    neighbour_host: str  # the address this bridge binds its neighbour socket to
    neighbour_port_base: int  # vehicle i's bridge listens for neighbours on this (+i)
    peer_hosts: tuple[str, ...]  # where vehicle j's bridge listens (unicast; any host)
    telemetry_rate_hz: float
    fade_start_s: float
    fade_end_s: float
    max_extrapolation_s: float
    max_rate_radps: float
    thrust_min: float
    thrust_max: float
    max_torque_Nm: float
    offboard_stream_s: float
    retry_s: float
    heartbeat_timeout_s: float
    datum_lat_deg: float
    datum_lon_deg: float
    datum_alt_m: float
    # neighbour validation (docs/SECURITY.md, docs/decisions.md D31): defaults are what parse_bridge sets
    neighbour_future_tolerance_s: float = 0.05  # stamps further ahead of the receiver's clock are dropped
    neighbour_max_position_m: float = 1e5  # |p| in the shared NED datum
    neighbour_max_speed_mps: float = 50.0  # |v| and position jumps
    neighbour_max_accel_mps2: float = 60.0  # velocity jumps (parse_bridge: 2 (max_thrust/m + g))
    neighbour_max_thrust_N: float = float("inf")  # u_max (parse_bridge: max(max_thrust_N, 2 alpha_w_N))
    neighbour_max_thrust_rate_Nps: float = 1000.0  # |u_dot|
    neighbour_max_rate_radps: float = 35.0  # |omega|: a 2000 deg/s gyro's full scale
    neighbour_quaternion_tolerance: float = 0.01  # | |q| - 1 |
    neighbour_jump_slack_s: float = 0.05  # added to the stamp difference in the jump checks
    neighbour_quarantine_samples: int = 10  # consecutive consistent samples that end a quarantine
    # MAVLink 2 signing (docs/SECURITY.md): the folder of the key files (rdv-mav keygen), relative to
    # the config file's folder; "" = no signing. Never a key itself.
    signing_key_dir: str = ""
    reenter_after_failsafe: bool = True  # re-enter OFFBOARD after the autopilot's own failsafe (never after a pilot)
    max_reentries: int = 5
    link_loss_s: float = 0.5  # nothing from the autopilot for this long: the link is reported lost
    # an own position (LOCAL_POSITION_NED) older than this: no setpoint, no neighbour state (D242; 0 = off, the default)
    own_position_timeout_s: float = 0.0
    max_arm_attempts: int = 10  # ARM requests (refused or unanswered) before the bridge gives up (phase "failed")
    resume_wait_s: float = 2.0  # PX4 failsafe: ask for OFFBOARD if not back by itself this long after the link is good
    # parameters the bridge sets (and confirms) on its autopilot before streaming (PROTOCOL.md)
    autopilot_params: tuple[tuple[str, float], ...] = ()
    frame_origin: str = "auto"  # auto | autopilot | config: where the vehicle's offset in the shared frame comes from
    realtime: RealtimeOptions = RealtimeOptions()  # [bridge.realtime]: SCHED_FIFO, mlockall, GC (docs/realtime.md)
    socket_rcvbuf_bytes: int = 4 << 20  # receive buffers sized for bursts: a 2.5 s stall at 250 Hz fits
    max_datagrams_per_poll: int = 64  # per socket and loop pass; the rest waits for the next pass (counted)
    max_bytes_per_poll: int = 256 << 10
    relock_after_s: float = 5.0  # the autopilot's address may change only after this long silent
    hover_estimate: bool = False  # normalise thrust by the online hover estimate (rdv_mav/bridge/hover.py, D45)
    tlog_max_bytes: int = 0  # > 0: bridge.tlog is cut into segments of at most this size (rdv_mav/mavlink/tlog.py)
    # the autopilot link as connection URLs, one per vehicle, placeholders filled (rdv_mav/bridge/connection.py,
    # D65-D69); () = udpin://{autopilot_host}:{autopilot_port_base + i}, today's link exactly
    autopilot_url: tuple[str, ...] = ()
    stream_max_bytes_per_poll: int = 8192  # byte streams (TCP, serial): bytes read per loop pass; the rest waits
    hover_from_autopilot: bool = False  # read MPC_THR_HOVER / MOT_THST_HOVER: seeds the normalisation and the estimate (D55)
    geofence: GeofenceConfig | None = None  # [bridge.geofence] + [bridge.offboard_loss]: rdv_mav/bridge/geofence.py GeofenceConfig, or None
    companion_loss: CompanionLossConfig | None = None  # [bridge.companion_loss]: rdv_mav/bridge/autopilot/companion_loss.py
    # relative sensing from a camera pipeline of one's own (docs/sensing.md): vehicle i's bridge listens for
    # RDV_RELATIVE_POSE on sensing_host:sensing_port_base + i; 0 = no such socket (the autopilot link only)
    sensing_host: str = "127.0.0.1"
    sensing_port_base: int = 0
    phases: PhaseConfig = PhaseConfig()  # [bridge.phases]: ground to landing (rdv_mav/bridge/supervisor/flight.py, docs/phases.md)
    lost_member: LostMemberConfig | None = None  # [bridge.lost_member]: rdv_mav/bridge/supervisor/lost.py (docs/faults.md)


def _params(t: Table, ap: str) -> tuple[tuple[str, float], ...]:
    v = t.raw("autopilot_params", None)
    if v is None:
        return tuple(DEFAULT_PARAMS.get(ap, {}).items())
    ok = isinstance(v, dict) and all(isinstance(k, str) and 0 < len(k) <= 16 and isinstance(x, (int, float))
                                     and not isinstance(x, bool) for k, x in v.items())  # fmt: skip
    if not ok:
        raise t.fail("autopilot_params", v, "expected an inline table of parameter names (<= 16 characters) and "
                     'numbers, e.g. {GUID_OPTIONS = 8, ATC_ANGLE_BOOST = 0}; {} sets nothing')  # fmt: skip
    return tuple((k, float(x)) for k, x in v.items())


def _hosts(t: Table, n: int) -> tuple[str, ...]:
    v = t.raw("peer_hosts", None)
    if v is None:
        return (t.data.get("neighbour_host", "127.0.0.1"),) * n
    if not (isinstance(v, list) and len(v) == n and all(isinstance(h, str) and h for h in v)):
        raise t.fail("peer_hosts", v, f"expected {n} host names or addresses, one per vehicle (where its bridge listens)")
    return tuple(v)


def _segment_bytes(t: Table) -> int:
    v = t.integer("tlog_max_bytes", 0, ge=0)
    if 0 < v < MIN_SEGMENT_BYTES:
        raise t.fail("tlog_max_bytes", v, f"expected 0 (one file) or at least {MIN_SEGMENT_BYTES} bytes, e.g. 64000000 "
                     "for 64 MB segments")  # fmt: skip
    return v


def _urls(t: Table, sc: Scenario, sitl: dict) -> tuple[str, ...]:
    """``bridge.autopilot_url``: one URL for every vehicle (with placeholders) or a list of one per vehicle.
    Placeholders: {i} (0-based index), {id} (1-based), {port} (autopilot_port_base + i), {tcp_port}
    (sitl.tcp_port_base, else 5760, + 10 i: ArduPilot SITL's serial0 layout)."""
    from rdv_mav.bridge.link.url import parse_url  # the link layer; config stays importable alone

    v = t.raw("autopilot_url", None)
    if v is None:
        return ()
    if isinstance(v, str):
        templates = [v] * sc.n
    elif isinstance(v, list) and len(v) == sc.n and all(isinstance(x, str) for x in v):
        templates = list(v)
    else:
        raise t.fail("autopilot_url", v, f"expected a connection URL or a list of {sc.n} (one per vehicle), "
                     'e.g. "udpin://0.0.0.0:{port}" or "tcpout://127.0.0.1:{tcp_port}"')  # fmt: skip
    base = t.data.get("autopilot_port_base", int(sitl.get("offboard_port_base", 14540)))
    tcp = sitl.get("tcp_port_base", 5760)
    tcp = tcp if isinstance(tcp, int) and tcp > 0 else 5760
    out = []
    for i, tpl in enumerate(templates):
        try:
            url = tpl.format(i=i, id=i + 1, port=base + i if isinstance(base, int) else 0, tcp_port=tcp + 10 * i)
            parse_url(url)
        except (KeyError, IndexError, ValueError) as e:
            what = f"unknown placeholder {e}: use {{i}}, {{id}}, {{port}} or {{tcp_port}}" if isinstance(e, (KeyError, IndexError)) else str(e)
            raise t.fail("autopilot_url", v, f"vehicle {i + 1}: {what}") from None
        out.append(url)
    return tuple(out)


def _sitl_autopilot(sitl: dict) -> str:
    ap = sitl.get("autopilot", "px4")
    return ap if ap in AUTOPILOTS else "px4"  # a bad sitl.autopilot is the SITL's error to report


def parse_bridge(sc: Scenario) -> BridgeConfig:
    t = Table(sc.raw.get("bridge", {}), "bridge", sc.source, set(sc.overridden))
    sitl = sc.raw.get("sitl", {}) if isinstance(sc.raw.get("sitl", {}), dict) else {}
    vmax_accel = sc.vehicle.max_thrust_N / sc.vehicle.mass_kg + sc.gravity_mps2  # thrust and gravity aligned
    cfg = BridgeConfig(
        # the bundled SITL's personality by default: one key (sitl.autopilot) switches both sides
        autopilot=t.string("autopilot", _sitl_autopilot(sitl), choices=AUTOPILOTS),
        autopilot_host=t.string("autopilot_host", "127.0.0.1"),
        autopilot_port_base=t.integer("autopilot_port_base", int(sitl.get("offboard_port_base", 14540)), ge=1, lt=65536),
        neighbour_host=t.string("neighbour_host", "127.0.0.1"),
        neighbour_port_base=t.integer("neighbour_port_base", 15540, ge=1, lt=65536),
        peer_hosts=_hosts(t, sc.n),
        telemetry_rate_hz=t.number("telemetry_rate_hz", sc.controller.control_rate_hz, gt=0.0),
        fade_start_s=t.number("fade_start_s", 0.1, gt=0.0),
        fade_end_s=t.number("fade_end_s", 0.5, gt=0.0),
        max_extrapolation_s=t.number("max_extrapolation_s", 0.2, ge=0.0),
        max_rate_radps=t.number("max_rate_radps", 8.0, gt=0.0),
        thrust_min=t.number("thrust_min", 0.0, ge=0.0),
        thrust_max=t.number("thrust_max", 1.0, gt=0.0),
        max_torque_Nm=t.number("max_torque_Nm", float(sitl.get("max_torque_Nm", 100.0)), gt=0.0),
        offboard_stream_s=t.number("offboard_stream_s", 1.2, gt=0.0),
        retry_s=t.number("retry_s", 1.0, gt=0.0),
        heartbeat_timeout_s=t.number("heartbeat_timeout_s", 10.0, gt=0.0),
        datum_lat_deg=t.number("datum_lat_deg", float(sitl.get("home_lat_deg", 43.6629))),
        datum_lon_deg=t.number("datum_lon_deg", float(sitl.get("home_lon_deg", -79.3957))),
        datum_alt_m=t.number("datum_alt_m", float(sitl.get("home_alt_m", 150.0))),
        neighbour_future_tolerance_s=t.number("neighbour_future_tolerance_s", 0.05, ge=0.0, lt=1.0),
        neighbour_max_position_m=t.number("neighbour_max_position_m", 1e5, gt=0.0),
        neighbour_max_speed_mps=t.number("neighbour_max_speed_mps", 50.0, gt=0.0),
        neighbour_max_accel_mps2=t.number("neighbour_max_accel_mps2", 2.0 * (vmax_accel), gt=0.0),
        neighbour_max_thrust_N=t.number("neighbour_max_thrust_N", max(sc.vehicle.max_thrust_N, 2.0 * sc.controller.alpha_w_N), gt=0.0),
        neighbour_max_thrust_rate_Nps=t.number("neighbour_max_thrust_rate_Nps", 1000.0, gt=0.0),
        neighbour_max_rate_radps=t.number("neighbour_max_rate_radps", 35.0, gt=0.0),
        neighbour_quaternion_tolerance=t.number("neighbour_quaternion_tolerance", 0.01, gt=0.0, lt=1.0),
        neighbour_jump_slack_s=t.number("neighbour_jump_slack_s", 0.05, ge=0.0),
        neighbour_quarantine_samples=t.integer("neighbour_quarantine_samples", 10, ge=1),
        signing_key_dir=t.string("signing_key_dir", ""),
        reenter_after_failsafe=t.boolean("reenter_after_failsafe", True),
        max_reentries=t.integer("max_reentries", 5, ge=0),
        link_loss_s=t.number("link_loss_s", 0.5, gt=0.0),
        own_position_timeout_s=t.number("own_position_timeout_s", 0.0, ge=0.0),
        max_arm_attempts=t.integer("max_arm_attempts", 10, ge=1),
        resume_wait_s=t.number("resume_wait_s", 2.0, gt=0.0),
        autopilot_params=_params(t, t.data.get("autopilot", _sitl_autopilot(sitl))),
        frame_origin=t.string("frame_origin", "auto", choices=("auto", "autopilot", "config")),
        realtime=parse_realtime(t.table("realtime")),
        socket_rcvbuf_bytes=t.integer("socket_rcvbuf_bytes", 4 << 20, ge=0, lt=1 << 31),
        max_datagrams_per_poll=t.integer("max_datagrams_per_poll", 64, ge=1),
        max_bytes_per_poll=t.integer("max_bytes_per_poll", 256 << 10, ge=1 << 10),
        relock_after_s=t.number("relock_after_s", 5.0, gt=0.0),
        hover_estimate=t.boolean("hover_estimate", False),
        tlog_max_bytes=_segment_bytes(t),
        autopilot_url=_urls(t, sc, sitl),
        stream_max_bytes_per_poll=t.integer("stream_max_bytes_per_poll", 8192, ge=512, lt=1 << 24),
        hover_from_autopilot=t.boolean("hover_from_autopilot", False),
        geofence=parse_geofence(t, sc, t.data.get("autopilot", _sitl_autopilot(sitl))),
        sensing_host=t.string("sensing_host", "127.0.0.1"),
        sensing_port_base=t.integer("sensing_port_base", 0, ge=0, lt=65536),
        phases=parse_phases(t.table("phases")),
    )
    ol_action = cfg.geofence.offboard_loss_action if cfg.geofence is not None else ""
    try:
        cfg = replace(cfg, companion_loss=parse_companion_loss(t.table("companion_loss"), cfg.autopilot, ol_action))
    except ConfigError as e:
        raise ConfigError(f"{sc.source}: {e}") from None
    lost = complete(parse_lost_member(t.table("lost_member")), source=sc.source, autopilot=cfg.autopilot,
                    companion_loss=cfg.companion_loss, phases=cfg.phases.enabled, fade_end_s=cfg.fade_end_s,
                    offboard_loss_timeout_s=cfg.geofence.offboard_loss_timeout_s if cfg.geofence is not None else 0.0,
                    turn_accel_mps2=sc.separation.turn_accel_mps2 if sc.separation is not None else None)  # fmt: skip
    cfg = replace(cfg, lost_member=lost)
    t.done()
    _check(sc, cfg)
    return cfg


def _check(sc: Scenario, cfg: BridgeConfig) -> None:
    """The checks across keys (and against the scenario) that no single key's bounds can make."""
    if not cfg.fade_start_s < cfg.fade_end_s:
        raise ConfigError(f"{sc.source}: bridge.fade_start_s = {cfg.fade_start_s:g}: must be < bridge.fade_end_s = {cfg.fade_end_s:g}")
    if not cfg.thrust_min < cfg.thrust_max <= 1.0:
        raise ConfigError(f"{sc.source}: bridge.thrust_max = {cfg.thrust_max:g}: need thrust_min < thrust_max <= 1")
    hover = sc.hover_throttle
    if not cfg.thrust_min < hover < cfg.thrust_max:
        raise ConfigError(f"{sc.source}: bridge thrust limits [{cfg.thrust_min:g}, {cfg.thrust_max:g}] must contain the hover throttle {hover:.3f}")
    if cfg.sensing_port_base and not sc.sensing.relative:
        raise ConfigError(f"{sc.source}: bridge.sensing_port_base = {cfg.sensing_port_base}: a camera pipeline's port is "
                          "only read in relative mode; set sensing.mode = 'relative' or bridge.sensing_port_base = 0")  # fmt: skip
    for key, base in (("autopilot_port_base", cfg.autopilot_port_base), ("neighbour_port_base", cfg.neighbour_port_base),
                      ("sensing_port_base", cfg.sensing_port_base)):  # fmt: skip
        if base + sc.n - 1 > 65535:
            raise ConfigError(f"{sc.source}: bridge.{key} = {base}: vehicle {sc.n} would listen on port {base + sc.n - 1} "
                              f"> 65535; use bridge.{key} <= {65536 - sc.n}")  # fmt: skip
    lockout = (cfg.neighbour_quarantine_samples + 1) / sc.controller.control_rate_hz + cfg.neighbour_future_tolerance_s
    if not lockout < 1.0:
        raise ConfigError(f"{sc.source}: bridge.neighbour_quarantine_samples = {cfg.neighbour_quarantine_samples}: at "
                          f"{sc.controller.control_rate_hz:g} Hz plus bridge.neighbour_future_tolerance_s = "
                          f"{cfg.neighbour_future_tolerance_s:g} one hostile packet could keep a neighbour out for "
                          f"{lockout:.2f} s; the sum must stay < 1 s")  # fmt: skip
    if cfg.phases.enabled and sc.n > MAX_VEHICLES:
        raise ConfigError(f"{sc.source}: bridge.phases.enabled: at most {MAX_VEHICLES} vehicles (RDV_PHASE's masks), "
                          f"the scenario has {sc.n}")  # fmt: skip
