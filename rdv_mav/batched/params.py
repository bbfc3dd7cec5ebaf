"""Per-vehicle parameters of a stacked batch: a float when one value holds for every vehicle
(the common case: numpy then broadcasts a scalar, no memory traffic), else an ``(M,)`` array.

Matrices (inertia ``J``, damping ``K_ω``) are :class:`Mat3Field`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rdv_mav.batched.spec import SwarmSpec
from rdv_mav.dynamics.rigid_body import _inverse3

Param = float | np.ndarray


def per_vehicle(values: np.ndarray) -> Param:
    """``values (M,)`` -> a float if all equal, else a float64 array."""
    v = np.asarray(values, dtype=np.float64)
    if v.size and np.all(v == v[0]):
        return float(v[0])
    return v


class Mat3Field:
    """A 3x3 matrix per vehicle (inertia, damping gain): shared ``(3, 3)`` or per vehicle
    ``(3, 3, M)``, applied with the reference's operation order
    (``A[r,0] v0 + A[r,1] v1 + A[r,2] v2``, no BLAS: results do not depend on the batch size).
    A diagonal matrix is one broadcast product, equal to the general form (its off-diagonal terms
    add exact zeros)."""

    def __init__(self, values: np.ndarray) -> None:
        """``values (M, 9)`` row-major."""
        v = np.asarray(values, dtype=np.float64)
        if np.all(v == v[0]):
            A = v[0].reshape(3, 3).copy()
        else:
            A = np.ascontiguousarray(v.T.reshape(3, 3, -1))
        self.A = A
        off = A.copy()
        for r in range(3):
            off[r, r] = 0.0
        self.diagonal = not np.any(off)
        self.d = np.stack([A[0, 0], A[1, 1], A[2, 2]])  # (3,) or (3, M)

    @property
    def shared(self) -> bool:
        return self.A.ndim == 2

    def rows(self, v0: int, v1: int) -> Mat3Field:
        """The same matrices for vehicles ``v0..v1-1``."""
        if self.shared:
            return self
        new = object.__new__(Mat3Field)
        new.A = self.A[:, :, v0:v1]
        new.diagonal = self.diagonal
        new.d = self.d[:, v0:v1]
        return new

    def entry(self, r: int, c: int) -> Param:
        a = self.A[r, c]
        return float(a) if self.shared else a

    def apply(self, v: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
        """``out = A v`` for a ``(3, ...)`` field (vehicles on the last axis); ``tmp`` like ``v[0]``;
        ``out`` must not alias ``v``."""
        if self.diagonal:
            d = self.d.reshape((3,) + (1,) * (v.ndim - 1)) if self.shared else self.d.reshape((3,) + (1,) * (v.ndim - 2) + (-1,))
            return np.multiply(v, d, out=out)
        A = self.A
        for r in range(3):
            np.multiply(v[0], A[r, 0], out=out[r])
            np.multiply(v[1], A[r, 1], out=tmp)
            out[r] += tmp
            np.multiply(v[2], A[r, 2], out=tmp)
            out[r] += tmp
        return out


@dataclass(frozen=True, eq=False)
class BatchParams:
    """Everything per vehicle that the controller and the dynamics read, for ``M`` stacked vehicles.

    Attributes (SI units, see :class:`~rdv_mav.config.scenario.ControllerSpec`):
        mass_kg, inv_mass, gravity_mps2, max_thrust_N, alpha_N, b, drift_gain_N, k_q, omega_sat,
        rate_gain, rate_loop_bw: :data:`Param`.
        J, J_inv, K_omega: :class:`Mat3Field`.
        tanh: per-vehicle bool mask (saturation ``tanh``; else ``algebraic``), or a bool for all.
        paper_tdc: per-vehicle bool mask (``paper``; else ``saturated_damping``), or a bool for all.
        any_drift: some vehicle has drift removal on.
        output_mode: ``torque`` or ``rate`` (shared by the batch).
    """

    n: int
    mass_kg: Param
    inv_mass: Param
    gravity_mps2: Param
    max_thrust_N: Param
    alpha_N: Param
    b: Param
    drift_gain_N: Param
    k_q: Param
    omega_sat: Param
    rate_gain: Param
    rate_loop_bw: Param
    J: Mat3Field
    J_inv: Mat3Field
    K_omega: Mat3Field
    tanh: bool | np.ndarray
    paper_tdc: bool | np.ndarray
    any_drift: bool
    output_mode: str

    def rows(self, v0: int, v1: int) -> BatchParams:
        """The parameters of vehicles ``v0..v1-1``."""
        def cut(x):
            if isinstance(x, Mat3Field):
                return x.rows(v0, v1)
            if isinstance(x, np.ndarray):
                return x[v0:v1]
            return x

        return dataclasses.replace(self, n=v1 - v0, **{f.name: cut(getattr(self, f.name)) for f in dataclasses.fields(self)
                                                       if f.name not in ("n", "any_drift", "output_mode")})  # fmt: skip

    @classmethod
    def from_specs(cls, specs: Sequence[SwarmSpec]) -> BatchParams:
        counts = [s.n for s in specs]

        def col(f) -> np.ndarray:
            return np.repeat(np.array([f(s) for s in specs], dtype=np.float64), counts)

        def mat(f) -> np.ndarray:
            return np.repeat(np.array([f(s) for s in specs], dtype=np.float64).reshape(len(specs), 9), counts, axis=0)

        def mask(f) -> bool | np.ndarray:
            m = np.repeat(np.array([bool(f(s)) for s in specs]), counts)
            return bool(m[0]) if np.all(m == m[0]) else m

        modes = {s.controller.output_mode for s in specs}
        if len(modes) != 1:
            raise ValueError(f"controller.output_mode differs between the swarms of one batch: {sorted(modes)}")
        J = mat(lambda s: s.vehicle.inertia_kgm2)
        # the per-vehicle integrator's own inverse (same rounding)
        Jinv = np.repeat(np.array([_inverse3(s.vehicle.inertia_kgm2) for s in specs], dtype=np.float64), counts, axis=0)
        mass = col(lambda s: s.vehicle.mass_kg)
        return cls(
            n=int(sum(counts)),
            mass_kg=per_vehicle(mass),
            inv_mass=per_vehicle(1.0 / mass),
            gravity_mps2=per_vehicle(col(lambda s: s.gravity_mps2)),
            max_thrust_N=per_vehicle(col(lambda s: s.vehicle.max_thrust_N)),
            alpha_N=per_vehicle(col(lambda s: s.controller.alpha_w_N)),
            b=per_vehicle(col(lambda s: s.controller.b)),
            drift_gain_N=per_vehicle(col(lambda s: s.controller.drift_gain_N if s.controller.drift_removal else 0.0)),
            k_q=per_vehicle(col(lambda s: s.controller.k_q_Nm)),
            omega_sat=per_vehicle(col(lambda s: s.controller.omega_sat_radps)),
            rate_gain=per_vehicle(col(lambda s: s.controller.rate_gain_per_s)),
            rate_loop_bw=per_vehicle(col(lambda s: s.simulation.rate_loop_bandwidth_radps)),
            J=Mat3Field(J),
            J_inv=Mat3Field(Jinv),
            K_omega=Mat3Field(mat(lambda s: s.controller.K_omega_Nms)),
            tanh=mask(lambda s: s.controller.saturation == "tanh"),
            paper_tdc=mask(lambda s: s.controller.thrust_direction == "paper"),
            any_drift=any(s.controller.drift_removal for s in specs),
            output_mode=modes.pop(),
        )
