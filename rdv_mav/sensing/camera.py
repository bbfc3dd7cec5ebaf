"""The ``camera`` relative sensor model: a fiducial-marker (AprilTag-like) pose pipeline on each
vehicle (docs/sensing.md "The camera model", D220-D223).

Each vehicle carries one or more body-mounted cameras, exposed together at ``rate_hz``. At each frame
an observer reports a sensing-graph neighbour when it is within ``max_range_m``, inside at least one
camera's field of view, its line of sight is not blocked by another vehicle (a sphere of
``occlusion_radius_m`` around each, whose centre lies between the two) and the detection draw succeeds (``detection_probability``). The
pose is the neighbour's true relative pose (the ideal sensor's arithmetic) with isotropic Gaussian
noise whose 1-σ grows with range (position ``σ₀ + k₂ d²``, attitude ``σ₀ + k₁ d``). A frame's
detections are delivered together after a latency drawn uniformly in ``[latency_min_s,
latency_max_s]``, and never before the previous frame's (the pipeline is first in, first out), so an
estimator never sees them out of order. Pose only: no twist.

Pure and seeded: one ``random.Random`` stream per observer, drawn in a fixed order (the frame's
latency, then per candidate neighbour in graph order: detection, then noise), so a run is reproducible
bit for bit and one vehicle's draws do not depend on another's neighbours. The geometry uses only
differences of the true states: a common offset or rotation of the world changes nothing.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Sequence

from rdv_mav.geometry import Mat3, Vec3, euler_to_quat, mat_mul, mat_t_vec, quat_to_rot
from rdv_mav.sensing.models import IdealSensorArray, Observation, TruthState, pop_delivered, relative_truth
from rdv_mav.sensing.so3 import so3_exp
from rdv_mav.sensing.spec import CameraMount, CameraSensorParams, SensingSpec

_EPS_S = 1e-9
REASONS = ("detected", "out_of_range", "out_of_view", "occluded", "missed")


def mount_rotation(cam: CameraMount) -> Mat3:
    """Camera -> body rotation of a mount (roll, pitch, yaw in degrees, ZYX)."""
    r, p, y = (math.radians(a) for a in cam.rpy_deg)
    return quat_to_rot(euler_to_quat(r, p, y))


def in_view(R_bc: Mat3, half_h_rad: float, half_v_rad: float, los_body: Vec3) -> float | None:
    """The angle (rad) between the camera's optical axis and ``los_body`` (a line of sight in the body
    frame) if it lies within the camera's field of view, else ``None``."""
    cx, cy, cz = mat_t_vec(R_bc, los_body)
    rho = math.hypot(cx, cy)
    if abs(math.atan2(cy, cx)) > half_h_rad + 1e-12 or abs(math.atan2(cz, rho)) > half_v_rad + 1e-12:
        return None
    return math.atan2(math.hypot(cy, cz), cx)


def occluded(xi: Vec3, xj: Vec3, others: Sequence[Vec3], radius_m: float) -> bool:
    """Whether the line of sight ``xi -> xj`` is blocked: one of ``others`` (sphere centres) lies between
    the two (its projection on the segment strictly inside it) within ``radius_m`` of the line."""
    if radius_m <= 0.0:
        return False
    dx, dy, dz = xj[0] - xi[0], xj[1] - xi[1], xj[2] - xi[2]
    dd = dx * dx + dy * dy + dz * dz
    r2 = radius_m * radius_m
    for xk in others:
        ex, ey, ez = xk[0] - xi[0], xk[1] - xi[1], xk[2] - xi[2]
        s = 0.0 if dd == 0.0 else (ex * dx + ey * dy + ez * dz) / dd
        if not 0.0 < s < 1.0:  # not between the two: behind the observer or beyond the target
            continue
        fx, fy, fz = ex - s * dx, ey - s * dy, ez - s * dz
        if fx * fx + fy * fy + fz * fz < r2:
            return True
    return False


class CameraSensorArray:
    """Every vehicle's cameras; the same interface as :class:`~rdv_mav.sensing.models.IdealSensorArray`
    (:meth:`sample` at the caller's instants, :meth:`delivered` per observer, ``fired``), plus the
    per-observer ``counts`` of each frame's outcome per neighbour (:data:`REASONS`).

    Args:
        params: ``[sensing.camera]``.
        neighbours: per observer (0-based), the 0-based vehicles it tries to detect.
        seed: the noise seed; each observer draws from its own stream.
        ids: 1-based vehicle ids (default index + 1).
    """

    def __init__(self, params: CameraSensorParams, neighbours: Sequence[Sequence[int]], seed: int,
                 ids: Sequence[int] | None = None) -> None:  # fmt: skip
        self.params = params
        self.neighbours = [list(nb) for nb in neighbours]
        n = len(self.neighbours)
        self.ids = list(ids) if ids is not None else [k + 1 for k in range(n)]
        self.period_s = 1.0 / params.rate_hz
        self.cams = [(mount_rotation(c), 0.5 * math.radians(c.hfov_deg), 0.5 * math.radians(c.vfov_deg))
                     for c in params.cameras]  # fmt: skip
        self.rngs = [random.Random(f"rdv-mav/sensing/camera/{seed}/{k}") for k in range(n)]
        self.queues: list[deque[Observation]] = [deque() for _ in range(n)]
        self.last_delivery_s = [-math.inf] * n
        self.next_due_s = 0.0
        self.fired = [0] * n
        self.frames = 0
        self.counts = [dict.fromkeys(REASONS, 0) for _ in range(n)]

    def sample(self, t_s: float, truth: Sequence[TruthState]) -> int:
        """Expose every camera at ``t_s`` if a frame is due; returns how many detections it made."""
        if t_s + _EPS_S < self.next_due_s:
            return 0
        self.next_due_s = (math.floor((t_s + _EPS_S) / self.period_s) + 1.0) * self.period_s
        self.frames += 1
        p = self.params
        pos = [s.position_m for s in truth]
        count = 0
        for i, nb in enumerate(self.neighbours):
            rng = self.rngs[i]
            delivery = max(t_s + rng.uniform(p.latency_min_s, p.latency_max_s), self.last_delivery_s[i])
            self.last_delivery_s[i] = delivery
            for j in nb:
                why, obs = self._detect(i, j, t_s, delivery, truth, pos, rng)
                self.counts[i][why] += 1
                if obs is not None:
                    self.queues[i].append(obs)
                    count += 1
                    self.fired[i] += 1
        return count

    def _detect(self, i: int, j: int, t: float, delivery: float, truth: Sequence[TruthState], pos: Sequence[Vec3],
                rng: random.Random) -> tuple[str, Observation | None]:  # fmt: skip
        p = self.params
        xi, xj = pos[i], pos[j]
        d = math.dist(xi, xj)
        if d > p.max_range_m:
            return "out_of_range", None
        ti, tj = truth[i], truth[j]
        los = mat_t_vec(ti.R, (xj[0] - xi[0], xj[1] - xi[1], xj[2] - xi[2]))
        if not any(in_view(R, h, v, los) is not None for R, h, v in self.cams):
            return "out_of_view", None
        if occluded(xi, xj, [x for k, x in enumerate(pos) if k != i and k != j], p.occlusion_radius_m):
            return "occluded", None
        if rng.random() >= p.detection_probability:
            return "missed", None
        rel, Rij, _, _ = relative_truth(ti, tj)
        sp = p.position_std_m + p.position_std_per_m2 * d * d
        sa = p.attitude_std_rad + p.attitude_std_per_m * d
        if sp > 0.0:
            rel = (rel[0] + sp * rng.gauss(), rel[1] + sp * rng.gauss(), rel[2] + sp * rng.gauss())
        if sa > 0.0:
            Rij = mat_mul(Rij, so3_exp((sa * rng.gauss(), sa * rng.gauss(), sa * rng.gauss())))
        quality = max(1, min(100, int(round(100.0 * (1.0 - d / p.max_range_m))))) if p.max_range_m > 0 else 1
        return "detected", Observation(self.ids[i], self.ids[j], t, delivery, rel, Rij, None, None, sp, sa, 0.0, 0.0,
                                       quality)  # fmt: skip

    def delivered(self, i: int, t_s: float) -> list[Observation]:
        """Observer ``i``'s (0-based) detections delivered by ``t_s``, oldest first."""
        return pop_delivered(self.queues[i], t_s)

    def summary(self) -> dict:
        """Frames and, per observer, each neighbour-frame's outcome."""
        return {"frames": self.frames, "per_vehicle": [dict(c) for c in self.counts]}


def sensor_array(spec: SensingSpec, neighbours: Sequence[Sequence[int]], tick_period_s: float,
                 ids: Sequence[int] | None = None) -> IdealSensorArray | CameraSensorArray:  # fmt: skip
    """The scenario's sensor model for every vehicle (``spec.model``), seeded with ``spec.seed``:
    what both the in-process simulator and the SITL (sim/sensing.py) run."""
    if spec.model == "camera":
        return CameraSensorArray(spec.camera, neighbours, spec.seed, ids)
    return IdealSensorArray(spec.ideal, neighbours, tick_period_s, spec.seed, ids)
