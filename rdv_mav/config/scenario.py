"""The scenario file (TOML): one file drives ``simulate`` and, later, the SITL and the bridges.

The schema is documented in docs/config.md; every key carries its unit in its name.
:func:`parse_scenario` validates an explicit scenario table before anything starts: a bad value
raises :class:`ConfigError` with one line naming the file, the key and the reason. Reading a file
(``--set`` overrides, generated scenarios expanded first) is
:func:`rdv_mav.scenarios.load.load_scenario`, a floor above: this package never imports the
generators (D80).
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rdv_mav.config.errors import ConfigError
from rdv_mav.config.limits import (
    MAVLINK_MAX_VEHICLES,
    MAX_VEHICLES,
    check_limits,
    parse_limits,
    vehicle_bounds,
)
from rdv_mav.config.reader import Table
from rdv_mav.config.sensing import gyro_noise_psd, parse_sensing
from rdv_mav.control.demand import DemandBounds, DemandLimits
from rdv_mav.control.errors import ClassConditionError, symmetric_pd
from rdv_mav.control.graph import check_weights
from rdv_mav.dynamics.disturbances import DisturbanceParams
from rdv_mav.geometry import quat_normalize
from rdv_mav.sensing.spec import SensingSpec

SATURATIONS = ("tanh", "algebraic")
THRUST_DIRECTION_LAWS = ("paper", "saturated_damping")
OUTPUT_MODES = ("torque", "rate")
NEIGHBOUR_DATA = ("previous_tick", "simultaneous")

MAX_CONFIG_BYTES = 64 * 1024 * 1024  # a scenario file larger than this is refused before parsing
# bounds on a run's size (issue 21, D121): a rate no MAVLink link carries, or a run no one waits for, is a typo
MAX_CONTROL_RATE_HZ = 1000.0
MAX_DURATION_S = 86400.0
_VEHICLE_TABLE = re.compile(rb"^[ \t]*\[\[[ \t]*vehicles[ \t]*\]\]", re.MULTILINE)
_NAME_FORBIDDEN = re.compile(r"[/\\\x00-\x1f\x7f]")


@dataclass(frozen=True)
class VehicleModel:
    mass_kg: float
    inertia_kgm2: tuple[float, ...]  # row-major 3x3
    max_thrust_N: float

    def hover_throttle(self, gravity_mps2: float) -> float:
        """The normalised thrust that holds the vehicle up, ``m g / max_thrust_N`` (gravity is the
        world's, ``Scenario.gravity_mps2``: see :attr:`Scenario.hover_throttle`)."""
        return self.mass_kg * gravity_mps2 / self.max_thrust_N


@dataclass(frozen=True)
class VehicleSpec:
    vehicle_id: int  # 1-based
    name: str
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]
    omega_radps: tuple[float, float, float]
    system_id: int  # MAVLink system id of the vehicle's autopilot
    local_origin_ned_m: tuple[float, float, float]  # its LOCAL_POSITION_NED origin in the shared datum
    formation_offset_m: tuple[float, float, float] | None = None  # d_i, shared NED (rdv_mav/control/formation.py)


@dataclass(frozen=True)
class ControllerSpec:
    saturation: str
    b: float
    alpha_w_N: float
    thrust_direction: str
    k_q_Nm: float
    K_omega_Nms: tuple[float, ...]
    omega_sat_radps: float
    output_mode: str
    rate_gain_per_s: float
    control_rate_hz: float
    drift_removal: bool
    drift_gain_N: float
    # [controller.anchor]: the ABSOLUTE group anchor (virtual leader at rest at target_ned_m; docs/envelope.md)
    anchor: bool = False
    anchor_gain_N: float = 1.0
    anchor_target_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def period_s(self) -> float:
        """The control period ``Δ = 1 / control_rate_hz`` (s)."""
        return 1.0 / self.control_rate_hz

    @property
    def tick_ms(self) -> int:
        """The control period in whole milliseconds, as the SITL and the bridge stamp a lockstep tick
        (``time_boot_ms``; ``sitl`` refuses a rate whose period is not a whole number of ms)."""
        return int(round(1000.0 * self.period_s))


@dataclass(frozen=True)
class SeparationSpec:
    """``[separation]`` (docs/separation.md, docs/config.md): the minimum-separation guard."""

    min_distance_m: float  # D, between reported positions
    margin_m: float  # true clearance the SITL check demands beyond 2 x its GNSS bias
    brake_accel_mps2: float  # a_b
    max_accel_mps2: float  # a_cap
    turn_accel_mps2: float  # a_t
    max_body_rate_radps: float
    latency_s: float
    gamma_per_s: float
    max_speed_mps: float  # v_max of a stale vehicle's ball
    stale_after_s: float  # older data: a ball around the last report, not a cooperating neighbour
    speed_margin_mps: float = 0.5  # the guard keeps the own speed this far below the fence's maximum (D145)

    @property
    def turn_time_s(self) -> float:
        """``τ = π / max body rate + latency``: the time to turn the thrust the other way."""
        return math.pi / self.max_body_rate_radps + self.latency_s


@dataclass(frozen=True)
class SimulationSpec:
    duration_s: float
    physics_substeps: int
    trajectory_rate_hz: float
    neighbour_data: str
    rate_loop_bandwidth_radps: float


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: str
    seed: int
    gravity_mps2: float
    vehicle: VehicleModel
    vehicles: tuple[VehicleSpec, ...]
    weights: tuple[tuple[float, ...], ...]
    controller: ControllerSpec
    disturbances: DisturbanceParams
    simulation: SimulationSpec
    rendezvous_tolerance_m: float
    raw: dict[str, Any] = field(repr=False, compare=False, default_factory=dict)
    overridden: frozenset[str] = frozenset()  # keys set with --set (error messages say so)
    separation: SeparationSpec | None = None  # None: off (the paper's law)
    # [limits] as parse_scenario validated it (None: absent) and each vehicle's a-priori demand
    # bounds (eq. 7, rdv_mav/control/demand.py), kept so that no caller parses the table again (D84)
    limits: DemandLimits | None = None
    demand_bounds: tuple[DemandBounds, ...] = ()
    sensing: SensingSpec = field(default_factory=SensingSpec)  # [sensing] (docs/sensing.md); default: shared frame

    @property
    def n(self) -> int:
        return len(self.vehicles)

    @property
    def hover_throttle(self) -> float:
        """``m g / max_thrust_N`` of the scenario's vehicle in its world's gravity."""
        return self.vehicle.hover_throttle(self.gravity_mps2)

    @property
    def formation(self) -> bool:
        """Formation offsets are configured (every vehicle has ``formation_offset_m``)."""
        return bool(self.vehicles) and self.vehicles[0].formation_offset_m is not None

    def link_neighbours(self, i: int) -> list[int]:
        """0-based vehicles ``i`` exchanges neighbour data with: its graph neighbours, or every other
        vehicle when the separation guard is on (safety data go all-to-all, docs/separation.md)."""
        if self.separation is not None:
            return [j for j in range(self.n) if j != i]
        return self.neighbours(i)

    def neighbours(self, i: int) -> list[int]:
        """0-based neighbours of 0-based vehicle ``i``."""
        return [j for j, a in enumerate(self.weights[i]) if a > 0.0]


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: treat as a string


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> tuple[dict[str, Any], set[str]]:
    """Apply ``--set dotted.key=value`` overrides (values parsed as TOML, else strings).

    Array-of-table entries are addressed 1-based: ``vehicles.3.position_m=[0,0,5]``.
    """
    out = copy.deepcopy(raw)
    keys: set[str] = set()
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected dotted.key=value, e.g. controller.b=1.5")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p for p in parts):
            raise ConfigError(f"--set {item!r}: empty key component")
        node: Any = out
        for depth, p in enumerate(parts[:-1]):
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not p.isdigit() or not 1 <= int(p) <= len(node):
                    raise ConfigError(f"--set {key}: '{where}' must be an index 1..{len(node)}")
                node = node[int(p) - 1]
            elif isinstance(node, dict):
                if p not in node:
                    node[p] = {}
                node = node[p]
            else:
                raise ConfigError(f"--set {key}: '{where}' is a value, not a table")
        last = parts[-1]
        if isinstance(node, list):
            if not last.isdigit() or not 1 <= int(last) <= len(node):
                raise ConfigError(f"--set {key}: index must be 1..{len(node)}")
            node[int(last) - 1] = _parse_value(text)
        elif isinstance(node, dict):
            node[last] = _parse_value(text)
        else:
            raise ConfigError(f"--set {key}: parent is a value, not a table")
        keys.add(key)
    return out, keys


def read_toml_file(path: str | Path, what: str = "scenario file") -> dict[str, Any]:
    """Read a TOML file, refusing what cannot be one before parsing it: unreadable, larger than
    :data:`MAX_CONFIG_BYTES`, not UTF-8 text (a binary file), or with more ``[[vehicles]]`` tables
    than :data:`MAX_VEHICLES` (counted on the raw bytes, before anything is allocated per vehicle).

    Raises:
        ConfigError: one line naming the file and the fix.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{p}: {size / 2**20:.0f} MB: too large for a {what} (at most "
                              f"{MAX_CONFIG_BYTES // 2**20} MB); generate large swarms with [initial_conditions]")  # fmt: skip
        data = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read {what}: {e.strerror}") from None
    tables = len(_VEHICLE_TABLE.findall(data))
    if tables > MAX_VEHICLES:
        raise ConfigError(f"{p}: {tables} [[vehicles]] tables: at most {MAX_VEHICLES} vehicles in one scenario")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a text file (byte 0x{data[e.start]:02x} at offset {e.start} is not UTF-8); "
                          f"give a TOML {what}, e.g. configs/paper_table1.toml") from None  # fmt: skip
    if "\x00" in text:
        raise ConfigError(f"{p}: not a text file (NUL byte at offset {text.index(chr(0))}); give a TOML {what}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None


def check_run_name(name: str, fail) -> str:
    """``name`` as used in default output folders (``runs/<name>-simulate``): refused, through
    ``fail(reason) -> ConfigError``, if it is empty, ``.``/``..``, or holds a path separator or a
    control character, so that no name can steer a run's files outside ``runs/``."""
    if not name.strip() or name in (".", "..") or _NAME_FORBIDDEN.search(name):
        raise fail("names the default output folder (runs/<name>-...): use a non-empty name without '/', "
                   "'\\' or control characters, and not '.' or '..'")  # fmt: skip
    return name


def check_vehicle_count(n: int, origin: str, *, mavlink: bool) -> None:
    """Refuse ``n`` vehicles before anything is built per vehicle: more than :data:`MAX_VEHICLES`,
    or, with ``mavlink`` (sitl, bridge, swarm), more than MAVLink's system ids can address."""
    if n > MAX_VEHICLES:
        raise ConfigError(f"{origin}: {n} vehicles: at most {MAX_VEHICLES} in one scenario "
                          "(the scenario's graph is a dense N x N table)")  # fmt: skip
    if mavlink and n > MAVLINK_MAX_VEHICLES:
        raise ConfigError(
            f"{origin}: {n} vehicles: over MAVLink (sitl, bridge, swarm) each vehicle needs a system id "
            f"1..{MAVLINK_MAX_VEHICLES}, so at most {MAVLINK_MAX_VEHICLES} vehicles; run larger swarms in-process "
            "(rdv-mav simulate --engine batched)"
        )


def parse_scenario(raw: dict[str, Any], origin: str = "<config>", overridden: set[str] | None = None, *,
                   mavlink: bool = True) -> Scenario:  # fmt: skip
    """Validate an explicit scenario table, which becomes ``Scenario.raw``. A generated one
    (``[initial_conditions]``, ``graph.generator``) is expanded first, by the caller:
    :func:`rdv_mav.scenarios.load.expand_and_parse` (D80). With ``mavlink`` (the default: sitl,
    bridge, swarm) the scenario must also fit MAVLink's system ids; in-process runs pass
    ``mavlink=False`` and may hold up to :data:`MAX_VEHICLES` vehicles (:func:`check_vehicle_count`)."""
    if needs_expansion(raw):
        raise ConfigError(f"{origin}: [initial_conditions] or graph.generator: a generated scenario reached the "
                          "explicit reader unexpanded (read it with rdv_mav.scenarios.load.load_scenario)")  # fmt: skip
    if isinstance(raw.get("vehicles"), list):
        check_vehicle_count(len(raw["vehicles"]), origin, mavlink=mavlink)
    top = Table(raw, "", origin, overridden)
    sc = top.table("scenario")
    name = sc.string("name", Path(origin).stem)
    if sc.has("name"):
        check_run_name(name, lambda reason: sc.fail("name", name, reason))
    description = sc.string("description", "")
    seed = sc.integer("seed", 0, ge=0)
    sc.done()

    world = top.table("world")
    g = world.number("gravity_mps2", 9.80665, gt=0.0)
    world.done()

    vt = top.table("vehicle", required=True)
    mass = vt.number("mass_kg", gt=0.0)
    J = _inertia(vt, "inertia_kgm2")
    max_thrust = vt.number("max_thrust_N", gt=0.0)
    vt.done()
    model = VehicleModel(mass, J, max_thrust)

    vehicles = []
    for k, t in enumerate(top.tables("vehicles")):
        q = t.vector("quaternion_wxyz", 4)
        if not math.sqrt(sum(c * c for c in q)) > 1e-9:
            raise t.fail("quaternion_wxyz", list(q), "must be a non-zero quaternion (w, x, y, z)")
        nq = math.sqrt(sum(c * c for c in q))
        if abs(nq - 1.0) > 1e-6:
            raise t.fail("quaternion_wxyz", list(q), f"has norm {nq:.6g}; give a unit quaternion (w, x, y, z)")
        vehicles.append(
            VehicleSpec(
                vehicle_id=k + 1,
                name=t.string("name", f"uav{k + 1}"),
                position_m=t.vector("position_m"),  # type: ignore[arg-type]
                velocity_mps=t.vector("velocity_mps", 3, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
                quaternion_wxyz=quat_normalize(q),  # type: ignore[arg-type]
                omega_radps=t.vector("omega_radps", 3, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
                system_id=t.integer("system_id", k + 1, ge=1),
                local_origin_ned_m=t.vector("local_origin_ned_m", 3, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
                formation_offset_m=t.vector("formation_offset_m") if t.has("formation_offset_m") else None,  # type: ignore[arg-type]
            )
        )
        if t.has("system_id") and vehicles[-1].system_id > MAVLINK_MAX_VEHICLES:
            raise t.fail("system_id", vehicles[-1].system_id, f"MAVLink system ids are 1..{MAVLINK_MAX_VEHICLES}")
        t.done()
    n = len(vehicles)
    first_id: dict[int, int] = {}
    first_name: dict[str, int] = {}
    for k, v in enumerate(vehicles):
        if first_id.setdefault(v.system_id, k) != k:
            raise ConfigError(f"{origin}: vehicles.{k + 1}.system_id = {v.system_id}: already used by "
                              f"vehicles.{first_id[v.system_id] + 1}")  # fmt: skip
        if first_name.setdefault(v.name, k) != k:
            raise ConfigError(f"{origin}: vehicles.{k + 1}.name = {v.name!r}: duplicate vehicle name")

    weights = _graph(top.table("graph", required=True), n, origin)

    ct = top.table("controller", required=True)
    saturation = ct.string("saturation", "tanh", choices=SATURATIONS)
    b = ct.number("b")
    if not b > 1.0:
        raise ct.fail("b", b, "class CC needs b > 1")
    alpha = ct.number("alpha_w_N", gt=0.0)
    tdl = ct.string("thrust_direction", "paper", choices=THRUST_DIRECTION_LAWS)
    k_q = ct.number("k_q_Nm", gt=0.0)
    K_omega = _inertia(ct, "K_omega_Nms")
    omega_sat = ct.number("omega_sat_radps", 2.0, gt=0.0)
    output_mode = ct.string("output_mode", "torque", choices=OUTPUT_MODES)
    rate_gain = ct.number("rate_gain_per_s", 4.0, gt=0.0)
    rate_hz = ct.number("control_rate_hz", gt=0.0, le=MAX_CONTROL_RATE_HZ,
                        le_why="the lockstep tick is stamped in whole milliseconds and a MAVLink link carries no faster loop")
    dr = ct.table("drift_removal")
    drift_on = dr.boolean("enabled", False)
    drift_gain = dr.number("gain_N", 1.0, gt=0.0)
    dr.done()
    an = ct.table("anchor")  # the ABSOLUTE group anchor (rdv_mav/control/envelope.py, docs/envelope.md)
    anchor_on = an.boolean("enabled", False)
    anchor_gain = an.number("gain_N", 1.0, gt=0.0)
    anchor_target = an.vector("target_ned_m", 3, (0.0, 0.0, 0.0))
    an.done()
    ct.done()
    controller = ControllerSpec(
        saturation, b, alpha, tdl, k_q, K_omega, omega_sat, output_mode, rate_gain, rate_hz, drift_on, drift_gain,
        anchor_on, anchor_gain, anchor_target,  # type: ignore[arg-type]
    )
    for i in range(n):
        s = sum(weights[i]) + (anchor_gain if anchor_on else 0.0)
        lhs = 2.0 * s + (drift_gain if drift_on else 0.0)
        if not lhs < alpha and anchor_on:
            raise ConfigError(
                f"{origin}: controller.alpha_w_N = {alpha:g}: vehicle {i + 1} violates the gain condition "
                f"2·(Σ_j a_{i + 1}j + anchor.gain_N){' + drift_removal.gain_N' if drift_on else ''} = {lhs:g} < ‖α w‖ "
                "(raise alpha_w_N, or lower the graph weights or controller.anchor.gain_N)"
            )
        if not lhs < alpha:
            raise ConfigError(
                f"{origin}: controller.alpha_w_N = {alpha:g}: vehicle {i + 1} violates the gain condition "
                f"2·Σ_j a_{i + 1}j{' + drift_removal.gain_N' if drift_on else ''} = {lhs:g} < ‖α w‖ "
                "(raise alpha_w_N or lower graph weights)"
            )
    if anchor_on:
        # the anchor is opt-in: with it, the law's own thrust bound must fit the vehicle (docs/envelope.md)
        worst = max(sum(r) for r in weights) + anchor_gain
        u_bound = alpha + worst * (1.0 + 1.0 / b) + (drift_gain / b if drift_on else 0.0)
        if not u_bound <= max_thrust:
            raise ConfigError(
                f"{origin}: controller.anchor.gain_N = {anchor_gain:g}: the law's thrust bound ‖α w‖ + (Σ_j a_ij + "
                f"a_L)(1 + 1/b){' + a_0/b' if drift_on else ''} = {u_bound:g} N exceeds vehicle.max_thrust_N = "
                f"{max_thrust:g}: lower the gains or the anchor gain"
            )
    if max_thrust <= alpha:
        raise ConfigError(
            f"{origin}: vehicle.max_thrust_N = {max_thrust:g}: must exceed controller.alpha_w_N = {alpha:g} "
            "or the vehicle cannot hover"
        )

    # [limits] (issue 11 item 4, D75): the gains' a-priori thrust/tilt bounds inside the vehicle's limits
    limits = parse_limits(top.table("limits"))
    bounds = tuple(vehicle_bounds(weights, alpha, b, max_thrust, drift_gain if drift_on else 0.0,
                                  anchor_gain if anchor_on else 0.0))  # fmt: skip
    check_limits(limits, list(bounds), origin)

    dt = top.table("disturbances")
    dist = DisturbanceParams(
        enabled=dt.boolean("enabled", False),
        force_max_N=dt.number("force_max_N", 0.5, ge=0.0),
        torque_max_Nm=dt.number("torque_max_Nm", 0.5, ge=0.0),
        attitude_max_rad=dt.number("attitude_noise_max_rad", 0.5, ge=0.0),
        rate_max_radps=dt.number("rate_noise_max_radps", 0.5, ge=0.0),
        gyro_bias_radps=dt.vector("gyro_bias_radps", 3, (0.1, 0.1, 0.1)),  # type: ignore[arg-type]
        sample_period_s=dt.number("sample_period_s", 0.004, gt=0.0),
    )
    dt.done()

    st = top.table("simulation")
    sim = SimulationSpec(
        duration_s=st.number("duration_s", 400.0, gt=0.0, le=MAX_DURATION_S,
                             le_why="one simulated day; split a longer study into runs"),
        physics_substeps=st.integer("physics_substeps", 1, ge=1),
        trajectory_rate_hz=st.number("trajectory_rate_hz", 50.0, gt=0.0),
        neighbour_data=st.string("neighbour_data", "previous_tick", choices=NEIGHBOUR_DATA),
        rate_loop_bandwidth_radps=st.number("rate_loop_bandwidth_radps", 40.0, gt=0.0),
    )
    st.done()
    ratio = rate_hz / sim.trajectory_rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(
            f"{origin}: simulation.trajectory_rate_hz = {sim.trajectory_rate_hz:g}: must divide "
            f"controller.control_rate_hz = {rate_hz:g} (e.g. 50 for 250 Hz)"
        )

    mt = top.table("metrics")
    tol = mt.number("rendezvous_tolerance_m", 0.1, gt=0.0)
    mt.done()

    separation = _separation(top.table("separation"), model, g, controller, weights, origin)
    _check_formation(vehicles, separation, origin)
    absolute = [name for name, on in (("controller.drift_removal", drift_on), ("controller.anchor", anchor_on),
                                      ("vehicles.N.formation_offset_m", vehicles[0].formation_offset_m is not None),
                                      ("[separation]", separation is not None)) if on]  # fmt: skip
    sensing = parse_sensing(top.table("sensing"), seed=seed, mass_kg=mass, control_rate_hz=rate_hz,
                            absolute_features=absolute, origin=origin, gyro_noise_psd=gyro_noise_psd(dist))  # fmt: skip

    # Sections owned by other components are validated by them (the Monte Carlo runner reads
    # [montecarlo]); keep their data intact.
    for later in ("sitl", "bridge", "links", "montecarlo", "faults"):
        if top.has(later):
            top.raw(later)
    top.done()
    return Scenario(
        name, description, origin, seed, g, model, tuple(vehicles), weights, controller, dist, sim, tol, raw,
        frozenset(overridden or ()), separation, limits, bounds, sensing,
    )


def _separation(t: Table, model: VehicleModel, g: float, c: ControllerSpec, weights, origin: str) -> SeparationSpec | None:
    """``[separation]``: off unless ``enabled``; the design values are checked against the vehicle
    (docs/separation.md, D60-D62)."""
    if not t.boolean("enabled", False):
        for k in ("min_distance_m", "margin_m", "brake_accel_mps2", "max_accel_mps2", "turn_accel_mps2",
                  "max_body_rate_radps", "latency_s", "gamma_per_s", "max_speed_mps", "stale_after_s", "speed_margin_mps"):  # fmt: skip
            if t.has(k):
                t.raw(k)
        t.done()
        return None
    a_lim = min(0.9 * g, model.max_thrust_N / model.mass_kg - g)
    if not a_lim > 0.0:
        raise t.fail("enabled", True, f"vehicle.max_thrust_N = {model.max_thrust_N:g} leaves no acceleration "
                     "beyond hover: the guard cannot brake")  # fmt: skip
    a_cap = t.number("max_accel_mps2", 0.5 * a_lim, gt=0.0)
    if a_cap > a_lim:
        raise t.fail("max_accel_mps2", a_cap, f"must be <= min(0.9 g, max_thrust_N/mass_kg - g) = {a_lim:.4g} "
                     "(the filtered thrust must stay positive and within the vehicle's maximum)")  # fmt: skip
    a_b = t.number("brake_accel_mps2", 0.5 * a_cap, gt=0.0)
    if a_b > a_cap:
        raise t.fail("brake_accel_mps2", a_b, f"must be <= separation.max_accel_mps2 = {a_cap:g}")
    a_L = c.anchor_gain_N if c.anchor else 0.0  # the anchor's virtual leader is one more neighbour (D73)
    nominal = max((2.0 * (sum(r) + a_L) + (c.drift_gain_N if c.drift_removal else 0.0)) / model.mass_kg for r in weights)
    spec = SeparationSpec(
        min_distance_m=t.number("min_distance_m", gt=0.0),
        margin_m=t.number("margin_m", 0.2, ge=0.0),
        brake_accel_mps2=a_b,
        max_accel_mps2=a_cap,
        turn_accel_mps2=t.number("turn_accel_mps2", nominal, ge=0.0),
        max_body_rate_radps=t.number("max_body_rate_radps", 3.84, gt=0.0),
        latency_s=t.number("latency_s", 2.0 / c.control_rate_hz, ge=0.0),
        gamma_per_s=t.number("gamma_per_s", 1.0, gt=0.0),
        max_speed_mps=t.number("max_speed_mps", 10.0, gt=0.0),
        stale_after_s=t.number("stale_after_s", 0.1, gt=0.0),
        speed_margin_mps=t.number("speed_margin_mps", 0.5, ge=0.0),
    )
    t.done()
    return spec


def _check_formation(vehicles: list[VehicleSpec], sep: SeparationSpec | None, origin: str) -> None:
    """Offsets on every vehicle or none; with the guard, each pair at least ``min_distance_m`` apart."""
    have = [v.formation_offset_m is not None for v in vehicles]
    if any(have) and not all(have):
        k = have.index(False)
        raise ConfigError(f"{origin}: vehicles.{k + 1}.formation_offset_m: missing; give every vehicle an offset "
                          "(shared NED, m) or none")  # fmt: skip
    if not any(have) or sep is None:
        return
    for a in range(len(vehicles)):
        for b in range(a + 1, len(vehicles)):
            d = math.dist(vehicles[a].formation_offset_m, vehicles[b].formation_offset_m)  # type: ignore[arg-type]
            if d < sep.min_distance_m:
                raise ConfigError(f"{origin}: vehicles.{b + 1}.formation_offset_m: {d:.3g} m from vehicle {a + 1}'s: "
                                  f"offsets must be at least separation.min_distance_m = {sep.min_distance_m:g} apart")  # fmt: skip


def needs_expansion(raw: dict[str, Any]) -> bool:
    """Whether ``raw`` is a generated scenario (``[initial_conditions]`` or ``graph.generator``)."""
    g = raw.get("graph")
    return "initial_conditions" in raw or (isinstance(g, dict) and "generator" in g)


def _inertia(t: Table, name: str) -> tuple[float, ...]:
    v = t.raw(name)
    if isinstance(v, list) and len(v) == 3 and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v):
        vals = [float(c) for c in v]
        if not all(math.isfinite(c) and c > 0 for c in vals):
            raise t.fail(name, v, "diagonal entries must be finite and > 0")
        return (vals[0], 0.0, 0.0, 0.0, vals[1], 0.0, 0.0, 0.0, vals[2])
    if isinstance(v, list) and len(v) == 3 and all(isinstance(r, list) and len(r) == 3 for r in v):
        flat = [float(c) for r in v for c in r]
        if not all(math.isfinite(c) for c in flat):
            raise t.fail(name, v, "entries must be finite")
        try:
            return symmetric_pd(t.key(name), v)
        except ClassConditionError as e:
            raise t.fail(name, v, str(e).split(": ", 1)[-1]) from None
    raise t.fail(name, v, "expected 3 diagonal entries or a 3x3 matrix")


def _graph(t: Table, n: int, origin: str) -> tuple[tuple[float, ...], ...]:
    if t.has("adjacency"):
        if t.has("edges"):
            raise t.fail("edges", t.raw("edges"), "give either graph.edges or graph.adjacency, not both")
        adj = t.raw("adjacency")
        if not (isinstance(adj, list) and len(adj) == n and all(isinstance(r, list) and len(r) == n for r in adj)):
            raise t.fail("adjacency", adj, f"expected an {n}x{n} array (one row per vehicle)")
        w = []
        for i, row in enumerate(adj):
            for j, a in enumerate(row):
                if isinstance(a, bool) or not isinstance(a, (int, float)):
                    raise ConfigError(f"{origin}: graph.adjacency[{i + 1}][{j + 1}] = {a!r}: expected a number")
            w.append([float(a) for a in row])
    else:
        edges = t.raw("edges")
        if not isinstance(edges, list) or not edges:
            raise t.fail("edges", edges, "expected a non-empty array of [i, j] pairs (1-based vehicle ids)")
        ew = t.raw("weights", None)
        if ew is not None and (not isinstance(ew, list) or len(ew) != len(edges)):
            raise t.fail("weights", ew, f"expected {len(edges)} number(s), one per graph.edges entry")
        w = [[0.0] * n for _ in range(n)]
        for k, e in enumerate(edges):
            if not (isinstance(e, list) and len(e) == 2 and all(isinstance(c, int) and not isinstance(c, bool) for c in e)):
                raise ConfigError(f"{origin}: graph.edges[{k + 1}] = {e!r}: expected [i, j] with integer vehicle ids")
            i, j = e
            if not (1 <= i <= n and 1 <= j <= n):
                raise ConfigError(f"{origin}: graph.edges[{k + 1}] = {e!r}: vehicle ids must be 1..{n}")
            if i == j:
                raise ConfigError(f"{origin}: graph.edges[{k + 1}] = {e!r}: a vehicle is not its own neighbour")
            if w[i - 1][j - 1] != 0.0:
                raise ConfigError(f"{origin}: graph.edges[{k + 1}] = {e!r}: duplicate edge")
            a = 1.0 if ew is None else ew[k]
            if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a) or a <= 0:
                raise ConfigError(f"{origin}: graph.weights[{k + 1}] = {a!r}: edge weights must be finite and > 0")
            w[i - 1][j - 1] = w[j - 1][i - 1] = float(a)
    t.done()
    try:
        check_weights(w)
    except ClassConditionError as e:
        raise ConfigError(f"{origin}: {e}") from None
    return tuple(tuple(r) for r in w)
