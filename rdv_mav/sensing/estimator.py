"""Per-neighbour relative-state estimation in the observer's own body frame (docs/sensing.md).

One :class:`RelativeEstimator` per vehicle ``i`` keeps one :class:`NeighbourTrack` per sensing-graph
neighbour ``j``: a Kalman filter on

- the translation ``p = R_iᵀ x_ij``, ``w = R_iᵀ v_ij`` (constant velocity, optionally with the known
  thrust input), propagated with the own gyro: ``ṗ = -ω_i × p + w``, ``ẇ = -ω_i × w + R_iᵀ a_ij``;
- the relative attitude ``R_ij`` and the neighbour's body rate ``ω_j`` (constant rate):
  ``Ṙ_ij = R_ij ω_j^× - ω_i^× R_ij``, error ``R_ij = R̂_ij exp(δθ^×)`` in ``j``'s body frame.

Over a step ``h`` with the gyro held at ``ω_i`` (``Φ = exp(ω_i h)``): ``p⁺ = Φᵀ(p + w h + a h²/2)``,
``w⁺ = Φᵀ(w + a h)``, ``R_ij⁺ = Φᵀ R_ij exp(ω_j h)``, exact for constant ``ω_i``, ``ω_j`` and inertial
``a``. With isotropic process and measurement noise the translation covariance is a 2x2 matrix
times ``I₃`` (the rotation ``Φ`` leaves it unchanged), so each filter runs on floats; the attitude
block uses the same form (its ``ω_j × δθ`` coupling is left out of the covariance). The own gyro's
white noise (``gyro_noise_psd_rad2ps``) turns the propagated frame at random: it adds ``(2/3) q h``
times ``(|p|², p·w, |w|²)`` to the translation block (the isotropic share of ``q h (|p|² I - p pᵀ)``)
and ``q h`` to the attitude.

Latency: each track holds its state at the exposure time of its last accepted observation; the
gyro and thrust histories (:class:`StepSignal`) carry it to a later exposure and to the control
instant. Outliers: the normalised innovation squared (NIS) is gated at a chi-square quantile; the
statistics are kept per track. Pure and deterministic: no clock, no randomness, floats only.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

from rdv_mav.geometry import Mat3, Vec3, mat_mul, mat_t_mul, mat_t_vec
from rdv_mav.sensing.models import Observation
from rdv_mav.sensing.so3 import chi2_quantile, so3_exp, so3_log
from rdv_mav.sensing.spec import EstimatorParams

ZERO3: Vec3 = (0.0, 0.0, 0.0)
_EPS_S = 1e-9


class StepSignal:
    """A zero-order-hold signal from time-ordered samples ``(t, value)``: :meth:`at` gives the sample in
    force at ``t`` (the latest at or before it; the first one before all samples; ``None`` if empty)."""

    __slots__ = ("t", "v", "dropped", "rewrites")

    def __init__(self) -> None:
        self.t: list[float] = []
        self.v: list[Any] = []
        self.dropped = 0  # samples pruned from the front, so that ``dropped + len(t)`` counts every append
        self.rewrites = 0  # replacements of the last sample by a different value

    def add(self, t: float, value: Any) -> None:
        """Append a sample; one at the same time replaces the last; an older one is ignored."""
        if self.t and t <= self.t[-1]:
            if t == self.t[-1] and value != self.v[-1]:
                self.v[-1] = value
                self.rewrites += 1
            return
        self.t.append(t)
        self.v.append(value)

    def mark(self) -> tuple[int, int]:
        """Where the history stands (for :meth:`unchanged_until`)."""
        return self.dropped + len(self.t), self.rewrites

    def unchanged_until(self, mark: tuple[int, int], t: float) -> bool:
        """Whether every sample before ``t`` is as it was at ``mark`` (appends at ``t`` or later only: they
        change nothing a propagation up to ``t`` uses)."""
        n, rewrites = mark
        if rewrites != self.rewrites:
            return False
        k = n - self.dropped
        return k >= len(self.t) or (k >= 0 and self.t[k] >= t)

    def has(self, t: float) -> bool:
        """A sample at exactly ``t``."""
        k = bisect.bisect_left(self.t, t)
        return k < len(self.t) and self.t[k] == t

    def at(self, t: float) -> Any:
        if not self.t:
            return None
        k = bisect.bisect_right(self.t, t + _EPS_S) - 1
        return self.v[max(k, 0)]

    def breaks(self, ta: float, tb: float) -> list[float]:
        """Sample times strictly inside ``(ta, tb)``."""
        lo = bisect.bisect_right(self.t, ta + _EPS_S)
        hi = bisect.bisect_left(self.t, tb - _EPS_S)
        return self.t[lo:hi]

    def prune(self, t: float) -> None:
        """Drop the samples no query at or after ``t`` can need."""
        k = bisect.bisect_right(self.t, t + _EPS_S) - 1
        if k > 0:
            del self.t[:k]
            del self.v[:k]
            self.dropped += k


class NeighbourEstimate(NamedTuple):
    """Track ``vehicle_id``'s estimate at ``t_s``, in the observer's FRD body frame (``omega_body`` in
    the neighbour's). ``age_s``: time since its last accepted observation's exposure."""

    vehicle_id: int
    t_s: float
    age_s: float
    x_rel_body: Vec3
    v_rel_body: Vec3
    R_rel: Mat3
    omega_body: Vec3
    position_std_m: float
    velocity_std_mps: float
    attitude_std_rad: float
    rate_std_radps: float


class TrackStats(NamedTuple):
    accepted: int
    rejected: int  # failed the innovation gate
    late: int  # exposure older than the track's state (out of order)
    reinits: int
    nis_mean: float | None  # over the gated (accepted or rejected) updates
    nis_max: float | None
    nis_dof: int  # degrees of freedom of one observation's NIS (6 pose, 12 with twist)
    last_exposure_s: float | None


def _update_block(P: tuple[float, float, float], z0: Vec3, r0: Vec3, s0: float, z1: Vec3 | None, r1: Vec3 | None,
                  s1: float, x1: Vec3) -> tuple[Vec3, Vec3, tuple[float, float, float], float]:  # fmt: skip
    """Kalman update of one ``(first, second) ⊗ I₃`` block, ``P = (a, b, c)`` = ``[[a, b], [b, c]]``.

    ``first`` is always measured (value ``z0``, innovation ``r0``, variance ``s0``); ``second`` when ``z1``
    is given. Returns ``(first⁺, second⁺, P⁺, NIS)``; a measured component comes out as ``z - s S⁻¹ r``,
    so an exact measurement (variance 0) is taken exactly.
    """
    a, b, c = P
    if z1 is None or r1 is None:
        S = a + s0
        if not S > 0.0:
            return z0, x1, (0.0, 0.0, c), 0.0
        nis = (r0[0] * r0[0] + r0[1] * r0[1] + r0[2] * r0[2]) / S
        k0 = s0 / S
        k1 = b / S
        first = (z0[0] - k0 * r0[0], z0[1] - k0 * r0[1], z0[2] - k0 * r0[2]) if s0 > 0.0 else z0
        second = (x1[0] + k1 * r0[0], x1[1] + k1 * r0[1], x1[2] + k1 * r0[2])
        return first, second, (s0 * a / S, s0 * b / S, c - b * b / S), nis
    A, C = a + s0, c + s1
    det = A * C - b * b
    if not det > 0.0:
        return z0, z1, (0.0, 0.0, 0.0), 0.0
    nis = 0.0
    f = [0.0, 0.0, 0.0]
    g = [0.0, 0.0, 0.0]
    for k in range(3):
        y0 = (C * r0[k] - b * r1[k]) / det
        y1 = (A * r1[k] - b * r0[k]) / det
        nis += r0[k] * y0 + r1[k] * y1
        f[k] = z0[k] - s0 * y0 if s0 > 0.0 else z0[k]
        g[k] = z1[k] - s1 * y1 if s1 > 0.0 else z1[k]
    Pn = (s0 * (C * a - b * b) / det, s0 * s1 * b / det, s1 * (A * c - b * b) / det)
    return (f[0], f[1], f[2]), (g[0], g[1], g[2]), Pn, nis


class NeighbourTrack:
    """One neighbour's filter (the module docstring has the model)."""

    __slots__ = ("vehicle_id", "params", "thrust", "t_s", "p", "w", "R", "wj", "Pt", "Pr", "accepted", "rejected",
                 "late", "reinits", "streak", "nis_sum", "nis_n", "nis_max", "dof", "cache")  # fmt: skip

    def __init__(self, vehicle_id: int, params: EstimatorParams) -> None:
        self.vehicle_id = vehicle_id
        self.params = params
        self.thrust = StepSignal()  # the neighbour's communicated u_j, stamped with when it applies
        self.t_s: float | None = None
        self.p = self.w = self.wj = ZERO3
        self.R: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        self.Pt = self.Pr = (0.0, 0.0, 0.0)
        self.accepted = self.rejected = self.late = self.reinits = self.streak = 0
        self.nis_sum = 0.0
        self.nis_n = 0
        self.nis_max = 0.0
        self.dof = 6
        # the last estimate's (t, state, t_s it was carried from, the three signals' marks): the next one
        # continues from it when that is the same arithmetic (see :meth:`estimate`)
        self.cache: tuple | None = None

    # -- propagation ---------------------------------------------------------------------------
    def _propagate(self, state: tuple, ta: float, tb: float, gyro: StepSignal, own_u: StepSignal) -> tuple:
        """Carry ``state = (p, w, R, wj, Pt, Pr)`` from ``ta`` to ``tb`` on the held gyro and thrusts."""
        if not tb > ta:
            return state
        prm = self.params
        thrust_in = prm.acceleration == "thrust"
        cuts = gyro.breaks(ta, tb) + own_u.breaks(ta, tb) + self.thrust.breaks(ta, tb)
        if cuts:
            cuts = sorted(set(cuts))
        p, w, R, wj, Pt, Pr = state
        qa, qr, qg = prm.accel_psd_m2ps3, prm.rate_psd_rad2ps3, prm.gyro_noise_psd_rad2ps
        inv_m = 1.0 / prm.mass_kg
        t0 = ta
        for t1 in [*cuts, tb]:
            h = t1 - t0
            if h <= 0.0:
                continue
            om = gyro.at(t0) or ZERO3
            ax = ay = az = 0.0
            if thrust_in:
                ui, uj = own_u.at(t0), self.thrust.at(t0)
                if ui is not None and uj is not None:  # (u_i e3 - u_j R_ij e3) / m
                    ax, ay, az = -uj * R[2] * inv_m, -uj * R[5] * inv_m, (ui - uj * R[8]) * inv_m
            hh = 0.5 * h * h
            Phi = so3_exp((om[0] * h, om[1] * h, om[2] * h))
            p = mat_t_vec(Phi, (p[0] + w[0] * h + ax * hh, p[1] + w[1] * h + ay * hh, p[2] + w[2] * h + az * hh))
            w = mat_t_vec(Phi, (w[0] + ax * h, w[1] + ay * h, w[2] + az * h))
            R = mat_t_mul(Phi, mat_mul(R, so3_exp((wj[0] * h, wj[1] * h, wj[2] * h))))
            h3 = h * hh / 1.5
            a, b, c = Pt
            Pt = (a + 2.0 * h * b + h * h * c + qa * h3, b + h * c + qa * hh, c + qa * h)
            a, b, c = Pr
            Pr = (a + 2.0 * h * b + h * h * c + qr * h3, b + h * c + qr * hh, c + qr * h)
            if qg > 0.0:  # the gyro's error turns the frame: δp = p × δφ, δw = w × δφ, δθ = R_ijᵀ δφ (D221)
                g = qg * h
                g3 = g / 1.5
                a, b, c = Pt
                Pt = (a + g3 * (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]), b + g3 * (p[0] * w[0] + p[1] * w[1] + p[2] * w[2]),
                      c + g3 * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))  # fmt: skip
                Pr = (Pr[0] + g, Pr[1], Pr[2])
            t0 = t1
        return p, w, R, wj, Pt, Pr

    # -- observations --------------------------------------------------------------------------
    def _init(self, obs: Observation, gyro: StepSignal) -> None:
        prm = self.params
        self.p = obs.position_body_m
        self.R = obs.R_rel
        s_p, s_a = obs.position_std_m, obs.attitude_std_rad
        if obs.velocity_body_mps is not None:
            self.w = obs.velocity_body_mps
            vv = obs.velocity_std_mps ** 2
        else:
            self.w, vv = ZERO3, prm.init_velocity_std_mps ** 2
        if obs.omega_rel_body_radps is not None:
            self.wj = _omega_j(obs.R_rel, gyro.at(obs.t_exposure_s) or ZERO3, obs.omega_rel_body_radps)
            ww = obs.rate_std_radps ** 2
        else:
            self.wj, ww = ZERO3, prm.init_rate_std_radps ** 2
        self.Pt = (s_p * s_p, 0.0, vv)
        self.Pr = (s_a * s_a, 0.0, ww)
        self.t_s = obs.t_exposure_s
        self.streak = 0
        self.dof = 6 + 6 * (obs.velocity_body_mps is not None)

    def update(self, obs: Observation, gyro: StepSignal, own_u: StepSignal, gate: float) -> bool:
        """Take one observation (its exposure no older than the track's state); ``False``: rejected."""
        if self.t_s is None:
            self._init(obs, gyro)
            self.accepted += 1
            return True
        if obs.t_exposure_s < self.t_s - _EPS_S:
            self.late += 1
            return False
        p, w, R, wj, Pt, Pr = self._propagate((self.p, self.w, self.R, self.wj, self.Pt, self.Pr), self.t_s,
                                              obs.t_exposure_s, gyro, own_u)  # fmt: skip
        z = obs.position_body_m
        rp = (z[0] - p[0], z[1] - p[1], z[2] - p[2])
        zv = obs.velocity_body_mps
        rv = None if zv is None else (zv[0] - w[0], zv[1] - w[1], zv[2] - w[2])
        rth = so3_log(mat_t_mul(R, obs.R_rel))
        zw: Vec3 | None = None
        rw: Vec3 | None = None
        if obs.omega_rel_body_radps is not None:
            zw = _omega_j(obs.R_rel, gyro.at(obs.t_exposure_s) or ZERO3, obs.omega_rel_body_radps)
            rw = (zw[0] - wj[0], zw[1] - wj[1], zw[2] - wj[2])
        p2, w2, Pt2, nis_t = _update_block(Pt, z, rp, obs.position_std_m ** 2, zv, rv, obs.velocity_std_mps ** 2, w)
        c, wj2, Pr2, nis_r = _update_block(Pr, rth, rth, obs.attitude_std_rad ** 2, zw, rw, obs.rate_std_radps ** 2, wj)
        nis = nis_t + nis_r
        self.nis_sum += nis
        self.nis_n += 1
        if nis > self.nis_max:
            self.nis_max = nis
        exact = not (obs.position_std_m or obs.attitude_std_rad or obs.velocity_std_mps or obs.rate_std_radps)
        if nis > gate and not exact:  # an observation that reports no noise at all is taken as exact (D153)
            self.rejected += 1
            self.streak += 1
            if self.streak >= self.params.reinit_after:  # lost: restart from this observation
                self.reinits += 1
                self._init(obs, gyro)
                return True
            return False
        # the attitude: R_ij⁺ = R_meas exp(δ), δ = (posterior δθ) - (innovation) -> exactly R_meas when exact
        d = (c[0] - rth[0], c[1] - rth[1], c[2] - rth[2])
        self.R = obs.R_rel if d == ZERO3 else mat_mul(obs.R_rel, so3_exp(d))
        self.p, self.w, self.wj, self.Pt, self.Pr = p2, w2, wj2, Pt2, Pr2
        self.t_s = obs.t_exposure_s
        self.streak = 0
        self.accepted += 1
        return True

    def estimate(self, t: float, gyro: StepSignal, own_u: StepSignal) -> NeighbourEstimate | None:
        """The estimate carried to ``t`` (``None`` before the first observation)."""
        if self.t_s is None:
            return None
        state = (self.p, self.w, self.R, self.wj, self.Pt, self.Pr)
        if t > self.t_s:
            ta, c = self.t_s, self.cache
            # continue from the last estimate when the propagation from t_s would cut at its instant anyway
            # (a sample there) and no sample at or before it changed since: the same steps, bit for bit
            if (c is not None and c[2] == self.t_s and self.t_s < c[0] <= t
                    and (gyro.has(c[0]) or own_u.has(c[0]) or self.thrust.has(c[0]))
                    and gyro.unchanged_until(c[3], c[0]) and own_u.unchanged_until(c[4], c[0])
                    and self.thrust.unchanged_until(c[5], c[0])):  # fmt: skip
                ta, state = c[0], c[1]
            state = self._propagate(state, ta, t, gyro, own_u)
            self.cache = (t, state, self.t_s, gyro.mark(), own_u.mark(), self.thrust.mark())
        p, w, R, wj, Pt, Pr = state
        return NeighbourEstimate(self.vehicle_id, t, max(0.0, t - self.t_s), p, w, R, wj, math.sqrt(max(Pt[0], 0.0)),
                                 math.sqrt(max(Pt[2], 0.0)), math.sqrt(max(Pr[0], 0.0)), math.sqrt(max(Pr[2], 0.0)))  # fmt: skip

    def stats(self) -> TrackStats:
        n = self.nis_n
        return TrackStats(self.accepted, self.rejected, self.late, self.reinits, self.nis_sum / n if n else None,
                          self.nis_max if n else None, self.dof, self.t_s)  # fmt: skip


def _omega_j(R_rel: Mat3, omega_i: Vec3, omega_rel: Vec3) -> Vec3:
    """Remark 1: ``ω_j = R_ijᵀ (ω_i + ω_ij)``."""
    return mat_t_vec(R_rel, (omega_i[0] + omega_rel[0], omega_i[1] + omega_rel[1], omega_i[2] + omega_rel[2]))


class RelativeEstimator:
    """Vehicle ``i``'s tracks of its sensing-graph neighbours ``neighbour_ids`` (1-based), fed with the
    own gyro (:meth:`gyro`), the own thrust (:meth:`own_thrust`), the neighbours' communicated thrusts
    (:meth:`neighbour_thrust`) and the relative observations (:meth:`observe`), all on the vehicle's
    own clock (s). A sample applies from its stamp until the next one (zero-order hold)."""

    def __init__(self, neighbour_ids: Sequence[int], params: EstimatorParams) -> None:
        self.params = params
        self.ids = list(neighbour_ids)
        self.tracks = {j: NeighbourTrack(j, params) for j in self.ids}
        self.gyro_signal = StepSignal()
        self.thrust_signal = StepSignal()
        self.unknown = 0  # observations of vehicles that are not tracked
        self._gates: dict[int, float] = {}

    def gate(self, dof: int) -> float:
        g = self._gates.get(dof)
        if g is None:
            g = self._gates[dof] = chi2_quantile(self.params.gate_probability, dof)
        return g

    def gyro(self, t: float, omega_body: Vec3) -> None:
        self.gyro_signal.add(t, omega_body)

    def own_thrust(self, t: float, u: float) -> None:
        self.thrust_signal.add(t, u)

    def neighbour_thrust(self, vehicle_id: int, t: float, u: float) -> None:
        tr = self.tracks.get(vehicle_id)
        if tr is not None:
            tr.thrust.add(t, u)

    def observe(self, obs: Observation) -> bool:
        """Take one observation; ``False`` if rejected (gate, out of order, or an untracked vehicle)."""
        tr = self.tracks.get(obs.target_id)
        if tr is None:
            self.unknown += 1
            return False
        dof = 6 + 3 * (obs.velocity_body_mps is not None) + 3 * (obs.omega_rel_body_radps is not None)
        return tr.update(obs, self.gyro_signal, self.thrust_signal, self.gate(dof))

    def estimates(self, t: float) -> list[NeighbourEstimate | None]:
        """Every track carried to ``t``, in ``neighbour_ids`` order (``None``: never observed); drops the
        gyro and thrust history older than ``buffer_s`` before ``t``."""
        out = [self.tracks[j].estimate(t, self.gyro_signal, self.thrust_signal) for j in self.ids]
        keep = t - self.params.buffer_s  # a track silent for longer propagates on the oldest kept sample
        self.gyro_signal.prune(keep)
        self.thrust_signal.prune(keep)
        for tr in self.tracks.values():
            tr.thrust.prune(keep)
        return out

    def stats(self) -> dict[int, TrackStats]:
        return {j: tr.stats() for j, tr in self.tracks.items()}


def fade_weight(age_s: float, start_s: float, end_s: float) -> float:
    """1 below ``start_s``, 0 above ``end_s``, C¹ smoothstep in between (as the bridge fades a stale
    neighbour, rdv_mav/bridge/measurement.py)."""
    if age_s <= start_s:
        return 1.0
    if age_s >= end_s:
        return 0.0
    s = (age_s - start_s) / (end_s - start_s)
    return 1.0 - s * s * (3.0 - 2.0 * s)
