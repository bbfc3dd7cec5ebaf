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
Times are integer microseconds on the swarm's shared clock (simulated time in lockstep, Unix time
otherwise): ages and extrapolation intervals are then exact differences, so a lockstep run does
not depend on when (in absolute time) the release happened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rdv_mav.control.inputs import LocalInput
from rdv_mav.geometry import Quat, Vec3, quat_mul, quat_normalize, quat_to_rot
from rdv_mav.measurement.absolute import AbsoluteMeasurement, build_local_input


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
    received: int = 0
    duplicates: int = 0  # same seq again
    out_of_order: int = 0  # older seq than the newest held
    malformed: int = 0  # non-finite fields, wrong sender
    lost: int = 0  # gaps in seq
    sender_restarts: int = 0  # seq went back while the stamp moved on (the neighbour's bridge restarted)
    stale_ticks: int = 0  # ticks with 0 < fade < 1 or 0
    faded_out_ticks: int = 0  # ticks with fade == 0 (includes "never heard")
    ages_s: list[float] = field(default_factory=list)


def fade_weight(age_s: float, start_s: float, end_s: float) -> float:
    """1 below ``start_s``, 0 above ``end_s``, C¹-smooth in between."""
    if age_s <= start_s:
        return 1.0
    if age_s >= end_s:
        return 0.0
    s = (age_s - start_s) / (end_s - start_s)
    return 1.0 - s * s * (3.0 - 2.0 * s)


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
    """Newest sample per neighbour, with sequence checks and statistics."""

    def __init__(self, neighbour_ids: list[int]) -> None:
        self.ids = list(neighbour_ids)
        self.latest: dict[int, NeighbourSample] = {}
        self.stats = {j: NeighbourStats() for j in self.ids}
        self.unknown_sender = 0

    def offer(self, s: NeighbourSample) -> bool:
        """Accept a sample if it is from a neighbour, finite and newer (by its stamp) than the one held."""
        st = self.stats.get(s.vehicle_id)
        if st is None:
            self.unknown_sender += 1
            return False
        vals = (*s.position_m, *s.velocity_mps, *s.q, *s.omega_body, s.u, s.u_dot)
        if not all(math.isfinite(x) for x in vals) or not sum(c * c for c in s.q) > 0.5:
            st.malformed += 1
            return False
        old = self.latest.get(s.vehicle_id)
        if old is not None:
            # order by the sender's stamp (the shared clock), losses by its sequence number
            if s.seq == old.seq and s.t_us == old.t_us:
                st.duplicates += 1
                return False
            if s.t_us <= old.t_us:
                st.out_of_order += 1
                return False
            gap = (s.seq - old.seq) % 2**32
            if gap == 0 or gap > 2**31:  # newer stamp, older sequence: the sender restarted
                st.sender_restarts += 1
            else:
                st.lost += gap - 1
        st.received += 1
        self.latest[s.vehicle_id] = s
        return True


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
                 fade_start_s: float, fade_end_s: float, max_extrapolation_s: float, with_own_velocity: bool) -> None:  # fmt: skip
        self.vehicle_id = vehicle_id
        self.own = OwnState()
        self.table = NeighbourTable(neighbour_ids)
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
        ids, fades, used = [], [], []
        for j in self.table.ids:
            st = self.table.stats[j]
            nb = self.table.latest.get(j)
            if nb is None:
                st.faded_out_ticks += 1
                used.append((j, 0, 0.0))
                continue
            age = (t_us - nb.t_us) * 1e-6
            if len(st.ages_s) < 500000:  # bounded memory on long runs
                st.ages_s.append(age)
            f = fade_weight(age, self.fade_start, self.fade_end)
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
        return inp, used
