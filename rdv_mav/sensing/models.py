"""Onboard relative sensor models: what vehicle ``i``'s sensor reports about a sensing-graph
neighbour ``j`` (docs/sensing.md). Pure and seeded: the same truth, seed and schedule give the same
observations, bit for bit.

Frames: world NED, body FRD; an observation is in the OBSERVER's body frame: ``R_iᵀ (x_j - x_i)``,
``R_ij = R_iᵀ R_j`` (maps ``j``'s body coordinates into ``i``'s), ``R_iᵀ (v_j - v_i)`` and
``ω_ij = R_ij ω_j - ω_i`` (the paper's Definition 3). The world frame only enters through
differences, so the sensor is blind to any common offset or rotation of the truth.

Here: the ``ideal`` model (exact relative pose, optional twist, rate, constant latency and isotropic
Gaussian noise). The ``camera`` model (cameras, field of view, range, occlusion, detection probability,
jitter) is :mod:`rdv_mav.sensing.camera`.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Sequence
from typing import NamedTuple

from rdv_mav.geometry import Mat3, Vec3, mat_mul, mat_t_mul, mat_t_vec, mat_vec
from rdv_mav.sensing.so3 import so3_exp
from rdv_mav.sensing.spec import IdealSensorParams

_EPS_S = 1e-9  # schedule tolerance: a tick within this of a due time fires


class TruthState(NamedTuple):
    """One vehicle's true state in some world frame (only differences are used)."""

    position_m: Vec3
    velocity_mps: Vec3
    R: Mat3  # body -> world, row-major
    omega_body: Vec3  # rad/s, own body frame


class Observation(NamedTuple):
    """One relative observation of ``target_id`` by ``observer_id`` (1-based ids).

    Times are the sensing vehicle's clock (s): ``t_exposure_s`` when the pose held, ``t_delivery_s``
    when it reached the estimator. ``velocity_body_mps`` and ``omega_rel_body_radps`` are ``None``
    when the sensor does not measure them. The ``*_std`` fields are the reported 1-sigma noise,
    isotropic; 0 means exact.
    """

    observer_id: int
    target_id: int
    t_exposure_s: float
    t_delivery_s: float
    position_body_m: Vec3  # R_iᵀ x_ij, m
    R_rel: Mat3  # R_ij, row-major
    velocity_body_mps: Vec3 | None  # R_iᵀ v_ij, m/s
    omega_rel_body_radps: Vec3 | None  # ω_ij = R_ij ω_j - ω_i, rad/s, body i
    position_std_m: float = 0.0
    attitude_std_rad: float = 0.0  # right rotation vector, body j
    velocity_std_mps: float = 0.0
    rate_std_radps: float = 0.0
    quality: int = 100  # 0-100 as RDV_RELATIVE_POSE.quality (ideal: 100; camera: falls with range)


def relative_truth(i: TruthState, j: TruthState) -> tuple[Vec3, Mat3, Vec3, Vec3]:
    """``(R_iᵀ x_ij, R_ij, R_iᵀ v_ij, ω_ij)`` from two true states, with the same arithmetic as
    :func:`rdv_mav.measurement.absolute.build_local_input` (so a noise-free observation equals the
    shared-frame input bit for bit)."""
    R = i.R
    d = (j.position_m[0] - i.position_m[0], j.position_m[1] - i.position_m[1], j.position_m[2] - i.position_m[2])
    e = (j.velocity_mps[0] - i.velocity_mps[0], j.velocity_mps[1] - i.velocity_mps[1],
         j.velocity_mps[2] - i.velocity_mps[2])  # fmt: skip
    Rij = mat_t_mul(R, j.R)
    wj = mat_vec(Rij, j.omega_body)
    wi = i.omega_body
    return mat_t_vec(R, d), Rij, mat_t_vec(R, e), (wj[0] - wi[0], wj[1] - wi[1], wj[2] - wi[2])


class IdealSensorArray:
    """Every vehicle's ``ideal`` sensor: each observer sees each of its sensing-graph neighbours.

    Args:
        params: ``[sensing.ideal]``.
        neighbours: per observer (0-based), the 0-based vehicles it senses.
        tick_period_s: the caller's sampling period, the rate when ``params.rate_hz`` is ``None``.
        seed: noise seed; each observer draws from its own stream.
        ids: 1-based vehicle ids (default index + 1).

    The caller samples the truth with :meth:`sample` at its own instants (the in-process simulator:
    every control tick); an observation fires at the first sampling instant at or after each due
    time ``k / rate_hz``, so a rate above the sampling rate gives one observation per sample.
    """

    def __init__(self, params: IdealSensorParams, neighbours: Sequence[Sequence[int]], tick_period_s: float,
                 seed: int, ids: Sequence[int] | None = None) -> None:  # fmt: skip
        self.params = params
        self.neighbours = [list(nb) for nb in neighbours]
        n = len(self.neighbours)
        self.ids = list(ids) if ids is not None else [k + 1 for k in range(n)]
        self.period_s = 1.0 / params.rate_hz if params.rate_hz is not None else float(tick_period_s)
        self.rngs = [random.Random(f"rdv-mav/sensing/ideal/{seed}/{k}") for k in range(n)]
        self.queues: list[deque[Observation]] = [deque() for _ in range(n)]
        self.next_due_s = 0.0
        self.fired = [0] * n

    def sample(self, t_s: float, truth: Sequence[TruthState]) -> int:
        """Observe at ``t_s`` if due; returns how many observations fired (queued for delivery)."""
        if t_s + _EPS_S < self.next_due_s:
            return 0
        self.next_due_s = (math.floor((t_s + _EPS_S) / self.period_s) + 1.0) * self.period_s
        count = 0
        for i, nb in enumerate(self.neighbours):
            for j in nb:
                self.queues[i].append(self._observe(i, j, t_s, truth[i], truth[j]))
                count += 1
            self.fired[i] += len(nb)
        return count

    def _observe(self, i: int, j: int, t: float, ti: TruthState, tj: TruthState) -> Observation:
        p = self.params
        pos, Rij, vel, wij = relative_truth(ti, tj)
        rng = self.rngs[i]
        if p.position_std_m > 0.0:
            s = p.position_std_m
            pos = (pos[0] + s * rng.gauss(), pos[1] + s * rng.gauss(), pos[2] + s * rng.gauss())
        if p.attitude_std_rad > 0.0:
            s = p.attitude_std_rad
            Rij = mat_mul(Rij, so3_exp((s * rng.gauss(), s * rng.gauss(), s * rng.gauss())))
        v: Vec3 | None = None
        w: Vec3 | None = None
        if p.twist:
            v, w = vel, wij
            if p.velocity_std_mps > 0.0:
                s = p.velocity_std_mps
                v = (v[0] + s * rng.gauss(), v[1] + s * rng.gauss(), v[2] + s * rng.gauss())
            if p.rate_std_radps > 0.0:
                s = p.rate_std_radps
                w = (w[0] + s * rng.gauss(), w[1] + s * rng.gauss(), w[2] + s * rng.gauss())
        return Observation(self.ids[i], self.ids[j], t, t + p.latency_s, pos, Rij, v, w, p.position_std_m,
                           p.attitude_std_rad, p.velocity_std_mps if p.twist else 0.0,
                           p.rate_std_radps if p.twist else 0.0)  # fmt: skip

    def delivered(self, i: int, t_s: float) -> list[Observation]:
        """Observer ``i``'s (0-based) observations delivered by ``t_s``, oldest first."""
        return pop_delivered(self.queues[i], t_s)


def pop_delivered(q: deque[Observation], t_s: float) -> list[Observation]:
    """Take from the front of ``q`` (ordered by delivery time) every observation delivered by ``t_s``."""
    out = []
    while q and q[0].t_delivery_s <= t_s + _EPS_S:
        out.append(q.popleft())
    return out
