"""The paper's disturbance model for stacked swarms: seeded, deterministic, vectorised.

Same distributions as :mod:`rdv_mav.dynamics.disturbances` (docs/decisions.md D5), drawn per
sample period and held (zero-order hold):

* force on the body, uniform in the ball ``‖f‖ <= force_max_N`` (world frame);
* torque, uniform in the ball ``‖τ‖ <= torque_max_Nm`` (body frame);
* attitude measurement noise: roll, pitch, yaw each uniform in ``±attitude_max_rad``, applied in
  body frame (``q_meas = q ⊗ q(roll, pitch, yaw)``);
* gyro noise uniform in the ball ``‖n‖ <= rate_max_radps`` plus the constant bias.

The streams are not the per-vehicle model's (that one spawns one generator per vehicle and draws
in blocks of 512 per vehicle: 10,000 vehicles would mean 80,000 generator calls per block).
Here each swarm (trial) owns seven generators spawned from ``SeedSequence(seed)``, one per drawn
quantity (force direction, force radius, torque direction, torque radius, attitude angles, gyro
direction, gyro radius), each drawing ``(samples, n, ...)`` in sample-major order. A generator
that only ever draws one kind of number yields the same sequence whatever the block length, so a
trial's noise depends only on its seed and vehicle count: not on the block size, nor on which
other trials share the batch (tests/batched/test_batched.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rdv_mav.dynamics.disturbances import DisturbanceParams

_STREAMS = 7
_TARGET_FLOATS = 1 << 21  # about 16 MB of block per refill


class BatchedDisturbances:
    """Noise for ``M`` stacked vehicles in swarms ``[offsets[t], offsets[t+1])``.

    Args:
        params: each swarm's :class:`DisturbanceParams` (swarms with ``enabled=False`` get zeros and
            identity attitude noise).
        seeds: each swarm's seed.
        offsets: ``(T+1,)`` column offsets of the swarms.
        sample_period_s: shared by every enabled swarm (checked by the caller).
        block: samples drawn per refill (default: about 16 MB worth); results do not depend on it.
    """

    def __init__(self, params: Sequence[DisturbanceParams], seeds: Sequence[int], offsets: np.ndarray,
                 sample_period_s: float, *, block: int | None = None) -> None:  # fmt: skip
        self.params = list(params)
        self.seeds = [int(s) for s in seeds]
        self.offsets = np.asarray(offsets, dtype=np.intp)
        self.M = int(self.offsets[-1])
        self.sample_period_s = float(sample_period_s)
        self._rngs: list[list[np.random.Generator] | None] = [
            [np.random.Generator(np.random.PCG64(c)) for c in np.random.SeedSequence(s).spawn(_STREAMS)] if p.enabled else None
            for p, s in zip(self.params, self.seeds)
        ]
        self.block = int(block) if block is not None else max(1, min(512, _TARGET_FLOATS // max(13 * self.M, 1)))
        self._start = 0
        self._len = 0
        self._alloc()

    def _alloc(self) -> None:
        B, M = self.block, self.M
        self.force = np.zeros((B, 3, M))
        self.torque = np.zeros((B, 3, M))
        self.attitude = np.zeros((B, 4, M))
        self.attitude[:, 0] = 1.0
        self.rate = np.zeros((B, 3, M))

    def index_at(self, t_s: float) -> int:
        """The sample in force at simulated time ``t_s`` (as ``DisturbanceModel.at_time``)."""
        return int(t_s / self.sample_period_s + 1e-9)

    def sample(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sample ``k``: ``force (3, M)`` N world, ``torque (3, M)`` N·m body, attitude noise
        ``(4, M)`` quaternion, gyro noise with bias ``(3, M)`` rad/s (views into the block).
        ``k`` must not decrease."""
        if k < self._start:
            raise ValueError(f"disturbance sample {k} already consumed (streams are read in order)")
        while k >= self._start + self._len:
            self._refill(self._start + self._len)
        b = k - self._start
        return self.force[b], self.torque[b], self.attitude[b], self.rate[b]

    def _refill(self, first: int) -> None:
        B = self.block
        for t, (p, rngs) in enumerate(zip(self.params, self._rngs)):
            if rngs is None:
                continue
            sl = slice(self.offsets[t], self.offsets[t + 1])
            n = sl.stop - sl.start
            fd, fr, td, tr, ea, wd, wr = rngs
            self.force[:, :, sl] = _ball(fd, fr, B, n, p.force_max_N)
            self.torque[:, :, sl] = _ball(td, tr, B, n, p.torque_max_Nm)
            e = ea.uniform(-1.0, 1.0, (B, n, 3)) * p.attitude_max_rad
            self.attitude[:, :, sl] = _euler_to_quat(e[..., 0], e[..., 1], e[..., 2])
            r = _ball(wd, wr, B, n, p.rate_max_radps)
            r += np.asarray(p.gyro_bias_radps, dtype=np.float64)[None, :, None]
            self.rate[:, :, sl] = r
        self._start = first
        self._len = B

    def subset(self, keep: Sequence[int]) -> BatchedDisturbances:
        """The streams of swarms ``keep`` (indices into this batch), with the samples already drawn
        into the current block carried over, so the kept swarms' noise continues unchanged."""
        keep = list(keep)
        new = object.__new__(BatchedDisturbances)
        new.params = [self.params[t] for t in keep]
        new.seeds = [self.seeds[t] for t in keep]
        cols = np.concatenate([np.arange(self.offsets[t], self.offsets[t + 1]) for t in keep]) if keep else np.zeros(0, np.intp)
        sizes = [self.offsets[t + 1] - self.offsets[t] for t in keep]
        new.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.intp)
        new.M = int(new.offsets[-1])
        new.sample_period_s = self.sample_period_s
        new._rngs = [self._rngs[t] for t in keep]
        new.block = self.block
        new._start, new._len = self._start, self._len
        new.force = self.force[:, :, cols].copy()
        new.torque = self.torque[:, :, cols].copy()
        new.attitude = self.attitude[:, :, cols].copy()
        new.rate = self.rate[:, :, cols].copy()
        return new


def _ball(gd: np.random.Generator, gr: np.random.Generator, B: int, n: int, radius: float) -> np.ndarray:
    """``(B, 3, n)`` uniform in the ball: normalised normal direction times ``radius ∛U``."""
    d = gd.standard_normal((B, n, 3))
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    d *= (radius * np.cbrt(gr.random((B, n))))[:, :, None]
    return d.transpose(0, 2, 1)


def _euler_to_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``(B, 4, n)`` quaternions of the ZYX sequence (as :func:`rdv_mav.geometry.euler_to_quat`)."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=1,
    )
