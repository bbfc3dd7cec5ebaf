"""The paper's disturbance model (Section VI), seeded and reproducible.

Per vehicle and per sample period (held constant in between, zero-order hold):

* additive force on the body, uniform in the ball ``‖f‖ <= force_max_N`` (world frame);
* additive torque, uniform in the ball ``‖τ‖ <= torque_max_Nm`` (body frame);
* attitude measurement noise: roll, pitch and yaw angles each uniform in ``±attitude_max_rad``,
  applied multiplicatively in the body frame (``q_meas = q ⊗ q(roll, pitch, yaw)``), which is
  well defined at any attitude (additive Euler noise is not, near pitch ±90°);
* rate measurement noise uniform in the ball ``‖n‖ <= rate_max_radps`` plus a constant gyro
  bias vector.

Each vehicle draws from its own stream spawned from one seed (``SeedSequence(seed).spawn(n)``),
so adding a vehicle never changes another's noise. Draws come in blocks (vectorised) and are
handed out in order, so results do not depend on the block size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from rdv_mav.geometry import Quat, Vec3, euler_to_quat

_BLOCK = 512


@dataclass(frozen=True)
class DisturbanceParams:
    enabled: bool = True
    force_max_N: float = 0.5
    torque_max_Nm: float = 0.5
    attitude_max_rad: float = 0.5
    rate_max_radps: float = 0.5
    gyro_bias_radps: tuple[float, float, float] = (0.1, 0.1, 0.1)
    sample_period_s: float = 0.004


class DisturbanceSample(NamedTuple):
    force_N: Vec3  # world (NED) frame
    torque_Nm: Vec3  # body (FRD) frame
    attitude_noise: Quat  # body-frame rotation applied to the measured attitude
    rate_noise_radps: Vec3  # includes the constant gyro bias


_ZERO = DisturbanceSample((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def _ball(rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = radius * np.cbrt(rng.random(n))
    return d * r[:, None]


class DisturbanceModel:
    """Seeded per-vehicle disturbance streams.

    ``sample(i, k)`` returns vehicle ``i``'s (0-based) ``k``-th sample; ``k`` must be
    non-decreasing per vehicle (streams are consumed in order).
    """

    def __init__(self, params: DisturbanceParams, n_vehicles: int, seed: int) -> None:
        self.params = params
        self.n = n_vehicles
        self.seed = int(seed)
        children = np.random.SeedSequence(self.seed).spawn(n_vehicles)
        self._rngs = [np.random.Generator(np.random.PCG64(c)) for c in children]
        self._blocks: list[list[DisturbanceSample]] = [[] for _ in range(n_vehicles)]
        self._block_start = [0] * n_vehicles
        self._last: list[tuple[int, DisturbanceSample] | None] = [None] * n_vehicles

    def _draw_block(self, i: int) -> list[DisturbanceSample]:
        p = self.params
        rng = self._rngs[i]
        f = _ball(rng, _BLOCK, p.force_max_N).tolist()
        t = _ball(rng, _BLOCK, p.torque_max_Nm).tolist()
        e = (rng.uniform(-1.0, 1.0, (_BLOCK, 3)) * p.attitude_max_rad).tolist()
        w = _ball(rng, _BLOCK, p.rate_max_radps)
        w += np.asarray(p.gyro_bias_radps, dtype=float)[None, :]
        w = w.tolist()
        return [
            DisturbanceSample(tuple(f[k]), tuple(t[k]), euler_to_quat(*e[k]), tuple(w[k]))  # type: ignore[arg-type]
            for k in range(_BLOCK)
        ]

    def sample(self, i: int, k: int) -> DisturbanceSample:
        if not self.params.enabled:
            return _ZERO
        last = self._last[i]
        if last is not None and last[0] == k:
            return last[1]
        start = self._block_start[i]
        block = self._blocks[i]
        if k < start:
            raise ValueError(f"disturbance stream of vehicle {i + 1} already consumed sample {k}")
        while k >= start + len(block):
            start += len(block)
            block = self._draw_block(i)
        self._blocks[i] = block
        self._block_start[i] = start
        s = block[k - start]
        self._last[i] = (k, s)
        return s

    def index_at(self, t_s: float) -> int:
        """Index of the sample in force at ``t_s`` (constant 0 when disabled)."""
        if not self.params.enabled:
            return 0
        return int(max(t_s, 0.0) / self.params.sample_period_s + 1e-9)

    def at_time(self, i: int, t_s: float) -> DisturbanceSample:
        """The sample in force at simulated time ``t_s`` (ZOH over ``sample_period_s``)."""
        return self.sample(i, int(t_s / self.params.sample_period_s + 1e-9))
