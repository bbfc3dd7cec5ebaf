"""Eqs. 1-2 for many rigid bodies at once: classical RK4 on ``(x, v, q, ω)``, inputs held.

The same stages, the same operations in the same order as :meth:`rdv_mav.dynamics.RigidBody.step`
(the reference, itself bit-identical to the C kernel): a batched step reproduces the
per-vehicle step bit for bit (tested), so the batched and per-vehicle simulators differ only by
the controller's rounding. NED world, FRD
body, thrust along ``-b3``::

    ẋ = v,   m v̇ = m g e3 - u R e3 + f_ext,   q̇ = ½ q ⊗ (0, ω),   J ω̇ = τ + τ_ext - ω × J ω

State field ``S (13, M)``: rows ``x(3) v(3) q(4) ω(3)``, one column per vehicle.
"""

from __future__ import annotations

import numpy as np

from rdv_mav.batched.params import BatchParams
from rdv_mav.batched.rotations import cross


class BatchedRigidBody:
    """Fixed-step RK4 for ``M`` bodies with per-vehicle (or shared) mass, inertia and gravity."""

    def __init__(self, params: BatchParams) -> None:
        self.p = params
        M = params.n
        self.M = M
        f8 = np.float64
        self._K = np.empty((4, 13, M), f8)
        self._Ss = np.empty((13, M), f8)
        self._tmp13 = np.empty((13, M), f8)
        self._m = np.empty((3, M), f8)  # τ + τ_ext
        self._f = np.empty((3, M), f8)  # f_ext / m (with g on the z row)
        self._um = np.empty(M, f8)
        self._w = np.empty((10, M), f8)
        self._v3 = np.empty((3, 3, M), f8)

    def _deriv(self, S: np.ndarray, K: np.ndarray) -> None:
        """``K = dS/dt`` at the stage state ``S`` with the held inputs of :meth:`step`."""
        mul, add, sub = np.multiply, np.add, np.subtract
        w = self._w
        K[0:3] = S[3:6]
        pw, px, py, pz = S[6], S[7], S[8], S[9]
        a, b, c = S[10], S[11], S[12]
        # v̇: k = 2/‖q‖², R e3 = k (xz + wy, yz - wx, 1/k - x² - y²)
        sq = w[0:4]
        mul(S[6:10], S[6:10], out=sq)
        kk = w[4]
        add(sq[0], sq[1], out=kk)
        kk += sq[2]
        kk += sq[3]
        np.divide(2.0, kk, out=kk)
        umk = w[5]
        mul(self._um, kk, out=umk)
        t, t2 = w[6], w[7]
        mul(px, pz, out=t)
        mul(pw, py, out=t2)
        t += t2
        t *= umk
        sub(self._f[0], t, out=K[3])
        mul(py, pz, out=t)
        mul(pw, px, out=t2)
        t -= t2
        t *= umk
        sub(self._f[1], t, out=K[4])
        add(sq[1], sq[2], out=t)
        t *= kk
        sub(1.0, t, out=t)
        t *= self._um
        sub(self._f[2], t, out=K[5])
        # q̇ = ½ q ⊗ (0, ω)
        q0 = K[6]
        mul(px, a, out=q0)
        np.negative(q0, out=q0)
        mul(py, b, out=t)
        q0 -= t
        mul(pz, c, out=t)
        q0 -= t
        q1 = K[7]
        mul(pw, a, out=q1)
        mul(py, c, out=t)
        q1 += t
        mul(pz, b, out=t)
        q1 -= t
        q2 = K[8]
        mul(pw, b, out=q2)
        mul(px, c, out=t)
        q2 -= t
        mul(pz, a, out=t)
        q2 += t
        q3 = K[9]
        mul(pw, c, out=q3)
        mul(px, b, out=t)
        q3 += t
        mul(py, a, out=t)
        q3 -= t
        K[6:10] *= 0.5
        # ω̇ = J⁻¹ (τ + τ_ext - ω × J ω)
        om = S[10:13]
        Jw = self._v3[0]
        self.p.J.apply(om, Jw, t)
        cr = self._v3[1]
        cross(om, Jw, cr, t)
        n = self._v3[2]
        sub(self._m, cr, out=n)
        self.p.J_inv.apply(n, K[10:13], t)

    def step(
        self,
        S: np.ndarray,
        u: np.ndarray,
        tau: np.ndarray,
        dt: float,
        f_ext: np.ndarray | None = None,
        tau_ext: np.ndarray | None = None,
    ) -> None:
        """Advance ``S`` in place by one RK4 step of ``dt`` s; the quaternions are re-normalised.

        Args:
            u: ``(M,)`` thrust, N (applied along ``-R e3``).
            tau: ``(3, M)`` control torque, N·m, body.
            f_ext: ``(3, M)`` disturbance force, N, world (NED); None = 0.
            tau_ext: ``(3, M)`` disturbance torque, N·m, body; None = 0.
        """
        p = self.p
        im = p.inv_mass
        if tau_ext is None:
            self._m[...] = tau
        else:
            np.add(tau, tau_ext, out=self._m)
        f = self._f
        if f_ext is None:
            f[...] = 0.0
        else:
            np.multiply(f_ext, im, out=f)
        f[2] += p.gravity_mps2
        np.multiply(u, im, out=self._um)
        K, Ss, tmp = self._K, self._Ss, self._tmp13
        h2 = 0.5 * dt
        self._deriv(S, K[0])
        np.multiply(K[0], h2, out=tmp)
        np.add(S, tmp, out=Ss)
        self._deriv(Ss, K[1])
        np.multiply(K[1], h2, out=tmp)
        np.add(S, tmp, out=Ss)
        self._deriv(Ss, K[2])
        np.multiply(K[2], dt, out=tmp)
        np.add(S, tmp, out=Ss)
        self._deriv(Ss, K[3])
        h6 = dt / 6.0
        # S + h6 (K1 + 2 (K2 + K3) + K4)
        np.add(K[1], K[2], out=tmp)
        tmp *= 2.0
        tmp += K[0]
        tmp += K[3]
        tmp *= h6
        S += tmp
        q = S[6:10]
        sq = self._w[0:4]
        np.multiply(q, q, out=sq)
        nrm = self._w[4]
        np.add(sq[0], sq[1], out=nrm)
        nrm += sq[2]
        nrm += sq[3]
        np.sqrt(nrm, out=nrm)
        np.divide(1.0, nrm, out=nrm)
        q *= nrm

