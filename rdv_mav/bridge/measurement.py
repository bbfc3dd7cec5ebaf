"""Measurement layer of the bridge: own telemetry + neighbour messages -> :class:`LocalInput`.

- Own attitude and body rate from ATTITUDE_QUATERNION (the attitude estimate gives the up
  direction; the accelerometer cannot, see docs/decisions.md D2); own position and velocity from
  LOCAL_POSITION_NED plus the vehicle's local-origin offset in the shared NED datum.
- Neighbours from RDV_NEIGHBOUR_STATE, extrapolated from their stamp to the control instant with
  the thrust they sent (``a_j = g e3 - (u_j/m) R_j e3``, ``u_j`` advanced with ``u̇_j``, the
  attitude advanced with their body rate), at most ``max_extrapolation_s``.
- Staleness: a neighbour's weight fades smoothly (``1 - smoothstep``) from 1 at age
  ``fade_start_s`` to 0 at ``fade_end_s`` and back when fresh data arrives; an abrupt drop would
  break the graph's symmetry and spike ``ω̇_ref``.
- Lost members (``[bridge.lost_member]``, supervisor/lost.py): a vehicle silent for ``timeout_s`` of
  control time is declared lost here, tick by tick (so replay re-executes it); its consensus weight
  has faded to 0 already (``timeout_s >= fade_end_s``), and in the guard its ball stops growing at
  its landing radius until it is heard again.
Times are integer microseconds on the swarm's shared clock (simulated time in lockstep, Unix time
otherwise): ages and extrapolation intervals are then exact differences, so a lockstep run does
not depend on when (in absolute time) the release happened.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from rdv_mav.bridge.supervisor.lost import finite_speed, landing_radius
from rdv_mav.control.inputs import LocalInput
from rdv_mav.control.separation import SafetyNeighbour, stale_ball
from rdv_mav.geometry import Quat, Vec3, quat_mul, quat_normalize, quat_to_rot
from rdv_mav.measurement.absolute import AbsoluteMeasurement, build_local_input
from rdv_mav.sensing import fade_weight  # the one fade of a neighbour by its data's age

if TYPE_CHECKING:
    from rdv_mav.bridge.config import BridgeConfig
    from rdv_mav.bridge.supervisor.lost import LostMemberConfig


@dataclass(slots=True)
class NeighbourSample:
    vehicle_id: int
    t_us: int
    seq: int
    position_m: Vec3
    velocity_mps: Vec3
    q: Quat
    omega_body: Vec3
    u: float
    u_dot: float


@dataclass
class NeighbourStats:
    received: int = 0  # accepted samples
    duplicates: int = 0  # same seq again
    out_of_order: int = 0  # older seq than the newest held
    malformed: int = 0  # non-finite fields (with limits: also rejected["nonfinite"], and quarantines)
    lost: int = 0  # gaps in seq
    sender_restarts: int = 0  # seq went back while the stamp moved on (the neighbour's bridge restarted)
    stale_ticks: int = 0  # ticks with 0 < fade < 1 or 0
    faded_out_ticks: int = 0  # ticks with fade == 0 (includes "never heard")
    ages_s: array = field(default_factory=lambda: array("d"))  # packed doubles: 8 B per sample
    future: int = 0  # stamped more than the tolerance ahead of the receiver's clock: dropped
    sequence_resets: int = 0  # seq jumped further than the stamps allow: a reset, not losses
    rejected: dict[str, int] = field(default_factory=dict)  # out-of-bound samples by reason
    quarantines: int = 0  # times the neighbour entered quarantine
    rejoins: int = 0  # times it left quarantine (N consistent samples)
    quarantined_ticks: int = 0  # control ticks while in quarantine
    last_reject: str = ""  # reason of the newest rejected sample


@dataclass(frozen=True, slots=True)
class NeighbourLimits:
    """What a neighbour sample must satisfy to steer this vehicle (docs/SECURITY.md; the
    ``bridge.neighbour_*`` keys, docs/config.md). Every bound is a necessary condition for a real
    vehicle of the scenario, so genuine data never fails one; a sample that does is evidence of a
    fault or a lie and quarantines its sender (docs/decisions.md D31)."""

    future_tolerance_us: int  # a stamp this far ahead of the receiver's clock (shared clock) is refused
    max_position_m: float  # |p| in the shared NED datum
    max_speed_mps: float  # |v|, and |Δp| / (Δt + jump_slack_s) between consecutive samples
    max_accel_mps2: float  # |Δv| / (Δt + jump_slack_s)
    u_max_N: float  # 0 <= u <= u_max
    max_u_dot_Nps: float  # |u̇|
    max_rate_radps: float  # |ω| (body rate, gyro)
    quat_norm_tol: float  # | ‖q‖ - 1 |
    jump_slack_s: float  # added to Δt in the jump checks (telemetry and clock granularity)
    quarantine_samples: int  # N consecutive consistent samples end a quarantine
    send_rate_hz: float  # the senders' message rate: a seq jump beyond 2 Δt rate + 8 is a reset

    @classmethod
    def from_config(cls, cfg: BridgeConfig, send_rate_hz: float) -> NeighbourLimits:
        """From a :class:`rdv_mav.bridge.config.BridgeConfig` (its ``neighbour_*`` fields)."""
        return cls(int(round(cfg.neighbour_future_tolerance_s * 1e6)), cfg.neighbour_max_position_m,
                   cfg.neighbour_max_speed_mps, cfg.neighbour_max_accel_mps2, cfg.neighbour_max_thrust_N,
                   cfg.neighbour_max_thrust_rate_Nps, cfg.neighbour_max_rate_radps, cfg.neighbour_quaternion_tolerance,
                   cfg.neighbour_jump_slack_s, cfg.neighbour_quarantine_samples, send_rate_hz)  # fmt: skip


class _Track:
    """Per-neighbour validation state (the accepted sample itself lives in ``NeighbourTable.latest``)."""

    __slots__ = ("quarantined", "candidate", "streak", "seen_t", "seen_seq")

    def __init__(self) -> None:
        self.quarantined = False
        self.candidate: NeighbourSample | None = None  # newest in-bound sample while quarantined
        self.streak = 0  # consecutive consistent in-bound samples while quarantined
        self.seen_t: int | None = None  # newest in-order stamp and its seq (loss accounting)
        self.seen_seq = 0


def _advance_quat(q: Quat, w: Vec3, dt: float) -> Quat:
    """``q ⊗ exp(ω dt / 2)`` (body rate held)."""
    wx, wy, wz = w
    n = math.sqrt(wx * wx + wy * wy + wz * wz)
    if n * dt < 1e-12:
        return q
    a = 0.5 * n * dt
    s = math.sin(a) / n
    return quat_normalize(quat_mul(q, (math.cos(a), wx * s, wy * s, wz * s)))


def extrapolate(nb: NeighbourSample, t_us: int, mass_kg: float, g: float, max_dt: float) -> AbsoluteMeasurement:
    dt = min(max((t_us - nb.t_us) * 1e-6, 0.0), max_dt)
    R = quat_to_rot(nb.q)
    if dt > 0.0:
        u_mid = nb.u + 0.5 * nb.u_dot * dt
        k = u_mid / mass_kg
        ax, ay, az = -k * R[2], -k * R[5], g - k * R[8]
        p, v = nb.position_m, nb.velocity_mps
        pos = (p[0] + v[0] * dt + 0.5 * ax * dt * dt, p[1] + v[1] * dt + 0.5 * ay * dt * dt, p[2] + v[2] * dt + 0.5 * az * dt * dt)
        vel = (v[0] + ax * dt, v[1] + ay * dt, v[2] + az * dt)
        R = quat_to_rot(_advance_quat(nb.q, nb.omega_body, dt))
        return AbsoluteMeasurement(pos, vel, R, nb.omega_body, nb.u + nb.u_dot * dt, nb.u_dot)
    return AbsoluteMeasurement(nb.position_m, nb.velocity_mps, R, nb.omega_body, nb.u, nb.u_dot)


class NeighbourTable:
    """Newest accepted sample per neighbour, with sequence checks, validation and statistics.

    Without ``limits`` only the original checks run (finite, newer stamp). With them
    (docs/decisions.md D31): a stamp beyond the tolerance ahead of ``rx_us`` is dropped; a sample
    outside a bound, or inconsistent with the accepted one (position/velocity jump), quarantines
    its sender: nothing it sends is accepted, so its last accepted sample ages and fades out as a
    stale neighbour's does, until ``quarantine_samples`` consecutive in-bound samples that agree
    with each other arrive; the newest of them is then accepted. A single packet therefore costs
    the genuine sender at most the future tolerance plus ``quarantine_samples + 1`` of its messages.
    """

    def __init__(self, neighbour_ids: list[int], limits: NeighbourLimits | None = None) -> None:
        self.ids = list(neighbour_ids)
        self.latest: dict[int, NeighbourSample] = {}
        self.stats = {j: NeighbourStats() for j in self.ids}
        self.unknown_sender = 0
        self.limits = limits
        self.tracks = {j: _Track() for j in self.ids}

    def offer(self, s: NeighbourSample, rx_us: int | None = None) -> bool:
        """Accept a sample if it is from a neighbour, finite, within the limits and newer (by its
        stamp) than the one held. ``rx_us``: its receive time on the shared clock (the future-stamp
        check is skipped without it)."""
        st = self.stats.get(s.vehicle_id)
        if st is None:
            self.unknown_sender += 1
            return False
        lim = self.limits
        if lim is None:
            return self._offer_plain(s, st)
        if rx_us is not None and s.t_us - rx_us > lim.future_tolerance_us:
            st.future += 1
            return False
        tr = self.tracks[s.vehicle_id]
        ref = tr.candidate if tr.quarantined else self.latest.get(s.vehicle_id)
        if _not_newer(s, ref, st):
            return False
        self._count_sequence(s, st, tr, lim)
        why = _out_of_bounds(s, lim)
        if why is not None:
            if why == "nonfinite":
                st.malformed += 1
            self._reject(st, tr, why, None)
            return False
        if ref is not None:
            why = _jump(ref, s, lim)
            if why is not None:
                self._reject(st, tr, why, s)
                return False
        if tr.quarantined:
            tr.candidate = s
            tr.streak += 1
            if tr.streak < lim.quarantine_samples:
                return False
            tr.quarantined, tr.candidate, tr.streak = False, None, 0
            st.rejoins += 1
        st.received += 1
        self.latest[s.vehicle_id] = s
        return True

    def quarantined(self, j: int) -> bool:
        return self.tracks[j].quarantined

    def _reject(self, st: NeighbourStats, tr: _Track, why: str, restart: NeighbourSample | None) -> None:
        """Count ``why`` and (re)start the quarantine; ``restart`` (an in-bound sample that failed a
        jump check) begins the streak that can end it."""
        st.rejected[why] = st.rejected.get(why, 0) + 1
        st.last_reject = why
        if not tr.quarantined:
            tr.quarantined = True
            st.quarantines += 1
        tr.candidate = restart
        tr.streak = 0 if restart is None else 1

    @staticmethod
    def _count_sequence(s: NeighbourSample, st: NeighbourStats, tr: _Track, lim: NeighbourLimits) -> None:
        """Losses by sequence between consecutive in-order samples (accepted or not)."""
        if tr.seen_t is not None and s.t_us > tr.seen_t:
            gap = (s.seq - tr.seen_seq) % 2**32
            if gap == 0 or gap > 2**31:  # newer stamp, older sequence: the sender restarted
                st.sender_restarts += 1
            elif gap > 2.0 * (s.t_us - tr.seen_t) * 1e-6 * lim.send_rate_hz + 8.0:
                st.sequence_resets += 1  # more messages than the stamps leave room for: not losses
            else:
                st.lost += gap - 1
        if tr.seen_t is None or s.t_us > tr.seen_t:
            tr.seen_t, tr.seen_seq = s.t_us, s.seq

    def _offer_plain(self, s: NeighbourSample, st: NeighbourStats) -> bool:
        """Without limits: finite, newer by its stamp; losses by its sequence number."""
        vals = (*s.position_m, *s.velocity_mps, *s.q, *s.omega_body, s.u, s.u_dot)
        if not all(math.isfinite(x) for x in vals) or not sum(c * c for c in s.q) > 0.5:
            st.malformed += 1
            return False
        old = self.latest.get(s.vehicle_id)
        if _not_newer(s, old, st):
            return False
        if old is not None:
            gap = (s.seq - old.seq) % 2**32
            if gap == 0 or gap > 2**31:  # newer stamp, older sequence: the sender restarted
                st.sender_restarts += 1
            else:
                st.lost += gap - 1
        st.received += 1
        self.latest[s.vehicle_id] = s
        return True


_isfinite = math.isfinite


def _out_of_bounds(s: NeighbourSample, lim: NeighbourLimits) -> str | None:
    """The first bound ``s`` violates, or None. Plain float arithmetic: the per-packet path."""
    px, py, pz = s.position_m
    vx, vy, vz = s.velocity_mps
    q0, q1, q2, q3 = s.q
    wx, wy, wz = s.omega_body
    u, ud = s.u, s.u_dot
    if not (_isfinite(px + py + pz + vx + vy + vz + u + ud) and _isfinite(q0 + q1 + q2 + q3 + wx + wy + wz)):
        return "nonfinite"
    # squares of finite floats can overflow to inf: inf > bound is then still a violation
    if px * px + py * py + pz * pz > lim.max_position_m * lim.max_position_m:
        return "position"
    if vx * vx + vy * vy + vz * vz > lim.max_speed_mps * lim.max_speed_mps:
        return "velocity"
    if not 0.0 <= u <= lim.u_max_N:
        return "thrust"
    if abs(ud) > lim.max_u_dot_Nps:
        return "thrust_rate"
    if wx * wx + wy * wy + wz * wz > lim.max_rate_radps * lim.max_rate_radps:
        return "body_rate"
    if abs(math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3) - 1.0) > lim.quat_norm_tol:
        return "quaternion"
    return None


def _jump(a: NeighbourSample, b: NeighbourSample, lim: NeighbourLimits) -> str | None:
    """Whether ``b`` (stamped after ``a``) is reachable from ``a`` by a vehicle within the speed and
    acceleration limits; the name of the failed check, or None."""
    h = (b.t_us - a.t_us) * 1e-6 + lim.jump_slack_s
    ap, bp, av, bv = a.position_m, b.position_m, a.velocity_mps, b.velocity_mps
    dx, dy, dz = bp[0] - ap[0], bp[1] - ap[1], bp[2] - ap[2]
    r = lim.max_speed_mps * h
    if dx * dx + dy * dy + dz * dz > r * r:
        return "position_jump"
    dx, dy, dz = bv[0] - av[0], bv[1] - av[1], bv[2] - av[2]
    r = lim.max_accel_mps2 * h
    if dx * dx + dy * dy + dz * dz > r * r:
        return "velocity_jump"
    return None


@dataclass(frozen=True, slots=True)
class SafetyModel:
    """How the bridge bounds where another vehicle may be for the separation guard
    (``[separation]``: ``max_speed_mps``, ``max_accel_mps2``, ``stale_after_s``)."""

    max_speed_mps: float
    max_accel_mps2: float
    stale_after_s: float


@dataclass
class OwnState:
    t_att_us: int | None = None
    att_time_boot_ms: int = 0
    q: Quat = (1.0, 0.0, 0.0, 0.0)
    omega: Vec3 = (0.0, 0.0, 0.0)
    t_pos_us: int | None = None
    pos_time_boot_ms: int = 0
    position_m: Vec3 = (0.0, 0.0, 0.0)  # shared datum
    velocity_mps: Vec3 = (0.0, 0.0, 0.0)

    @property
    def ready(self) -> bool:
        return self.t_att_us is not None and self.t_pos_us is not None


class BridgeMeasurement:
    def __init__(self, vehicle_id: int, neighbour_ids: list[int], *, mass_kg: float, gravity_mps2: float,
                 fade_start_s: float, fade_end_s: float, max_extrapolation_s: float, with_own_velocity: bool,
                 limits: NeighbourLimits | None = None, safety: SafetyModel | None = None,
                 heading: bool = False, lost: LostMemberConfig | None = None) -> None:  # fmt: skip
        self.vehicle_id = vehicle_id
        self.lost_cfg = lost  # [bridge.lost_member]: declare silent vehicles lost (None: never)
        self.lost: dict[int, tuple[int, float]] = {}  # vehicle -> (stamp of its last sample, landing radius m)
        self.lost_events: list[tuple[str, int, int, str]] = []  # (lost | rejoined, vehicle, t_us, text): the daemon takes them
        self._first_tick_us: int | None = None
        self.safety = safety  # the separation guard's view of every vehicle (LocalInput.others)
        self.heading = heading  # formation: pass the own attitude as the heading reference (LocalInput.R_own)
        self.safety_unheard_ticks = 0  # vehicle-ticks with a vehicle the guard has never heard from
        self.own = OwnState()
        self.table = NeighbourTable(neighbour_ids, limits)
        self.m = mass_kg
        self.g = gravity_mps2
        self.fade_start = fade_start_s
        self.fade_end = fade_end_s
        self.max_dt = max_extrapolation_s
        self.with_own_velocity = with_own_velocity

    def build(self, t_us: int, u_own: float = 0.0, u_dot_own: float = 0.0) -> tuple[LocalInput, list[tuple[int, int, float]]]:
        """The controller input at ``t_us`` and, per neighbour, ``(id, seq used, fade)``."""
        own = self.own
        meas = [AbsoluteMeasurement(own.position_m, own.velocity_mps, quat_to_rot(own.q), own.omega, u_own, u_dot_own)]
        if self.lost_cfg is not None:
            self._declare(t_us)
        ids, fades, used = [], [], []
        for j in self.table.ids:
            st = self.table.stats[j]
            if self.table.tracks[j].quarantined:
                st.quarantined_ticks += 1
            nb = self.table.latest.get(j)
            if nb is None:
                st.faded_out_ticks += 1
                used.append((j, 0, 0.0))
                continue
            age = (t_us - nb.t_us) * 1e-6
            if len(st.ages_s) < 500000:  # bounded memory on long runs
                st.ages_s.append(age)
            f = fade_weight(age, self.fade_start, self.fade_end)  # a lost vehicle's is 0: timeout_s >= fade_end_s
            if f < 1.0:
                st.stale_ticks += 1
                if f == 0.0:
                    st.faded_out_ticks += 1
            used.append((j, nb.seq, f))
            if f == 0.0:
                continue
            meas.append(extrapolate(nb, t_us, self.m, self.g, self.max_dt))
            ids.append(j)
            fades.append(f)
        inp = build_local_input(0, meas, list(range(1, len(meas))), with_own_velocity=self.with_own_velocity,
                                fades=fades, ids=ids)  # fmt: skip
        if self.safety is not None or self.heading:
            inp = inp._replace(R_own=meas[0].R if self.heading else None,
                               others=self._others(t_us, meas[0]) if self.safety is not None else ())  # fmt: skip
            if self.safety is not None and inp.v_own_body is None:
                # the guard's speed envelope needs the own velocity (D145); the consensus reads
                # v_own_body only with drift removal on
                R, v = meas[0].R, own.velocity_mps
                inp = inp._replace(v_own_body=(R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
                                               R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
                                               R[2] * v[0] + R[5] * v[1] + R[8] * v[2]))  # fmt: skip
        return inp, used

    def _declare(self, t_us: int) -> None:
        """Declare lost every vehicle silent for ``timeout_s`` since its last sample (or since this
        bridge's first tick, if later), and re-admit a lost one whose data has come back (D200)."""
        cfg = self.lost_cfg
        assert cfg is not None
        if self._first_tick_us is None:
            self._first_tick_us = t_us
        timeout_us = int(round(cfg.timeout_s * 1e6))
        for j in self.table.ids:
            nb = self.table.latest.get(j)
            held = self.lost.get(j)
            if held is not None:
                if nb is not None and nb.t_us > held[0]:
                    del self.lost[j]
                    self.lost_events.append(("rejoined", j, t_us, f"vehicle {j} heard again: back in the consensus"))
                continue
            since = self._first_tick_us if nb is None else max(nb.t_us, self._first_tick_us)
            if t_us - since > timeout_us:
                radius = math.inf if nb is None else landing_radius(finite_speed(nb.velocity_mps), cfg)
                self.lost[j] = (-1 if nb is None else nb.t_us, radius)
                silence = (t_us - (since if nb is None else nb.t_us)) * 1e-6
                self.lost_events.append(("lost", j, t_us, _lost_text(j, silence, cfg, radius)))

    def take_lost_events(self) -> list[tuple[str, int, int, str]]:
        out, self.lost_events = self.lost_events, []
        return out

    def _others(self, t_us: int, me: AbsoluteMeasurement) -> tuple[SafetyNeighbour, ...]:
        """Every vehicle in the table for the separation guard, whatever its fade or quarantine:
        fresh data (age <= ``stale_after_s``) extrapolated like the consensus's, a cooperating
        neighbour with a margin ``a_max age²/2`` for the extrapolation; older data a ball around the last
        report growing with the age (:func:`stale_ball`), which the guard keeps out of alone. Fading
        never removes a vehicle; one never heard from cannot be guarded against (counted)."""
        sm = self.safety
        assert sm is not None  # build() calls this only with a safety model
        R = me.R
        xi, vi = me.position_m, me.velocity_mps
        out = []
        for j in self.table.ids:
            nb = self.table.latest.get(j)
            if nb is None:
                self.safety_unheard_ticks += 1
                continue
            age = (t_us - nb.t_us) * 1e-6
            if age <= sm.stale_after_s:
                m = extrapolate(nb, t_us, self.m, self.g, self.max_dt)
                p, v = m.position_m, m.velocity_mps
                a = max(age, 0.0)
                # the extrapolation's error bound, a margin reset by each new sample (not a growing
                # ball: the cooperating neighbour's acceleration is what the pair's barrier reasons about)
                rho, rho_d, rho_dd, coop = 0.5 * sm.max_accel_mps2 * a * a, 0.0, 0.0, True
            else:
                p, v = nb.position_m, (0.0, 0.0, 0.0)
                rho, rho_d, rho_dd = stale_ball(age, sm.max_speed_mps, sm.max_accel_mps2)
                coop = False
                lost = self.lost.get(j)
                if lost is not None and rho >= lost[1]:  # landing by its failsafe: the ball stops growing (D201)
                    rho, rho_d, rho_dd = lost[1], 0.0, 0.0
            d0, d1, d2 = p[0] - xi[0], p[1] - xi[1], p[2] - xi[2]
            e0, e1, e2 = v[0] - vi[0], v[1] - vi[1], v[2] - vi[2]
            out.append(SafetyNeighbour(
                j,
                (R[0] * d0 + R[3] * d1 + R[6] * d2, R[1] * d0 + R[4] * d1 + R[7] * d2, R[2] * d0 + R[5] * d1 + R[8] * d2),
                (R[0] * e0 + R[3] * e1 + R[6] * e2, R[1] * e0 + R[4] * e1 + R[7] * e2, R[2] * e0 + R[5] * e1 + R[8] * e2),
                rho, rho_d, rho_dd, coop,
            ))  # fmt: skip
        return tuple(out)


def _lost_text(j: int, silence_s: float, cfg: LostMemberConfig, radius_m: float) -> str:
    where = f"landing within {radius_m:.1f} m of its last report" if math.isfinite(radius_m) else "never heard"
    return (f"lost vehicle {j}: silent for {silence_s:.2f} s > bridge.lost_member.timeout_s = {cfg.timeout_s:g} s "
            f"({where}); policy {cfg.policy}")


def _not_newer(s: NeighbourSample, ref: NeighbourSample | None, st: NeighbourStats) -> bool:
    """Samples are ordered by the sender's stamp (the shared clock, D23): the same sequence and
    stamp is a duplicate, an older or equal stamp is out of order (both counted)."""
    if ref is None:
        return False
    if s.seq == ref.seq and s.t_us == ref.t_us:
        st.duplicates += 1
        return True
    if s.t_us <= ref.t_us:
        st.out_of_order += 1
        return True
    return False
