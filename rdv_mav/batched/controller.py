"""The RC law (eqs. 5, 7, 8, Lemma 1) for every vehicle of a stacked batch at once.

Same mathematics as :class:`rdv_mav.control.RendezvousController` (the reference this module is
tested against to 1e-9, tests/batched/test_batched.py), organised for numpy:

* **World frame, one rotation at the end.** Every term of eq. 7 and of its derivatives is
  rotation-equivariant (``R_iᵀ σ(z) = σ(R_iᵀ z)``, ``R_iᵀ Dσ(z) R_i = Dσ(R_iᵀ z)``), so
  ``R_i T̄_d`` is computed from world-frame relative states with the measured attitudes, and
  only ``n = T_d/u``, ``n × ṅ`` and ``n × n̈`` are rotated into body frame ``i``. The body-frame
  equations of docs/derivations.md become, with ``b3_i = R_i e3`` and
  ``c_i = R_i (ω_i × e3)`` (measured ``R_i``, ``ω_i``):

      R_i R_iᵀ v̇_ij = (u_i b3_i - u_j b3_j)/m
      R_i R_iᵀ v̈_ij = (u̇_i b3_i + u_i c_i - u̇_j b3_j - u_j c_j)/m

* **Edges as padded slots** (:class:`~rdv_mav.batched.layout.EdgeLayout`): the owner's
  quantities broadcast, the neighbours' come from one gather per stage, the sums over
  neighbours are contiguous reductions. No Python loop over vehicles or edges.

* **The order** ``T_d -> u -> Ṫ_d -> u̇ -> T̈_d`` over the whole batch: with
  ``simultaneous=True`` the neighbours' ``(u_j, u̇_j)`` are this evaluation's own values (the
  continuous-time law, exactly what :meth:`SwarmController.evaluate_simultaneous` computes in
  three passes); otherwise they are the ``(u, u̇)`` each vehicle shared last tick.
"""

from __future__ import annotations

import numpy as np

from rdv_mav.batched.layout import EdgeLayout
from rdv_mav.batched.params import BatchParams
from rdv_mav.batched.rotations import cross, dot, rot_t_apply
from rdv_mav.control.saturation import _H_SERIES, _K_SERIES, _SERIES_RADIUS

# The tanh series of h and k (``s = tanh r / r`` is accurate from its closed form at any r > 0):
# the reference's coefficients, as many as an element's own ``y = r²`` needs for a truncation error
# below 1e-17 relative. Each element's term count depends only on its own radius (a few buckets),
# so results never depend on what else is in the batch.
_HK_SERIES = np.array([_H_SERIES[:14], _K_SERIES[:14]])
_SERIES_TOL = 1e-17


def _y_limit(terms: int) -> float:
    """The largest ``y`` for which ``terms`` terms suffice: the first omitted term bounds the rest
    (the terms shrink by a factor > 25 per step below the series radius)."""
    return min((_SERIES_TOL * abs(c[0]) / abs(c[terms])) ** (1.0 / terms) for c in (_H_SERIES, _K_SERIES))


_BUCKETS = ((4, _y_limit(4)), (8, _y_limit(8)), (14, _SERIES_RADIUS**2))  # (terms, largest y)
assert _y_limit(14) > _SERIES_RADIUS**2
CHUNK_EDGES = 1 << 18
"""Directed edges per row chunk: bounds the per-edge temporaries (about 620 B per directed edge,
160 MB per chunk). L2-sized chunks (1k-8k edges) measured no faster on the shared test machine
(docs/batched.md), so a batch up to 10,000 vehicles of degree 10 is one chunk."""

OUTPUT_FIELDS = ("T_d", "T_d_dot", "T_d_ddot", "q_tilde", "q_ref_dot", "q_ref_ddot", "omega_ref", "omega_ref_dot", "omega_tilde", "tau")
"""The :class:`~rdv_mav.control.RCOutput` vector fields :meth:`BatchedController.full_outputs` returns."""


def tanh_coeffs(r: np.ndarray, r2: np.ndarray, s: np.ndarray, h: np.ndarray, k: np.ndarray, work: np.ndarray) -> None:
    """``(s, h, k)`` of ``σ(z) = z tanh‖z‖/‖z‖`` (rdv_mav/control/saturation.py) at radii ``r``
    (``r2 = r²``), written into ``s, h, k``; ``work`` is ``(3,) + r.shape`` scratch.

    Closed forms everywhere, then, on the radii below ``_SERIES_RADIUS`` where the closed forms of
    ``h`` and ``k`` lose digits, their Taylor series (``s = tanh r / r`` stays accurate; ``s(0) = 1``).
    """
    t, sech2, nn = work[0], work[1], work[2]
    inv_r = h  # h's storage holds 1/r, then 1/r³, for a moment
    with np.errstate(divide="ignore", invalid="ignore"):
        np.tanh(r, out=t)
        np.divide(1.0, r, out=inv_r)
        np.multiply(t, inv_r, out=s)
        np.multiply(t, t, out=sech2)
        np.subtract(1.0, sech2, out=sech2)
        np.multiply(r, sech2, out=nn)
        nn -= t  # n = r sech²r - tanh r
        # k = (-2 sech² tanh - 3 n / r²) / r³,  h = n / r³
        np.multiply(sech2, t, out=k)
        k *= -2.0
        np.multiply(inv_r, inv_r, out=t)  # 1/r²
        inv_r *= t  # 1/r³
        t *= nn
        t *= 3.0
        k -= t
        k *= inv_r
        np.multiply(nn, inv_r, out=h)
    flat_r = r.reshape(-1)
    small = np.flatnonzero(flat_r < _SERIES_RADIUS)
    if small.size == 0:
        return
    y = r2.reshape(-1).take(small)
    bucket = np.searchsorted(np.array([b[1] for b in _BUCKETS[:-1]]), y)
    for j, (terms, _) in enumerate(_BUCKETS):
        sel = np.flatnonzero(bucket == j) if len(_BUCKETS) > 1 else np.arange(small.size)
        if sel.size == 0:
            continue
        hk = _series(y.take(sel), terms)
        at = small.take(sel)
        np.put(h, at, hk[0])
        np.put(k, at, hk[1])
    zero = small.take(np.flatnonzero(y == 0.0))
    if zero.size:
        np.put(s, zero, 1.0)


def _series(y: np.ndarray, terms: int) -> np.ndarray:
    """``(h, k)`` rows from the first ``terms`` terms of their series in ``y = r²`` (Horner, both at once)."""
    C = _HK_SERIES[:, :terms]
    acc = np.empty((2, y.size))
    acc[...] = C[:, -1:]
    for j in range(terms - 2, -1, -1):
        acc *= y
        acc += C[:, j : j + 1]
    return acc


def algebraic_coeffs(r2: np.ndarray, s: np.ndarray, h: np.ndarray, k: np.ndarray, work: np.ndarray) -> None:
    """``(s, h, k)`` of ``σ(z) = z/√(1+‖z‖²)``: ``p = 1/(1+r²)``, ``s = √p``, ``h = -s p``, ``k = 3 s p²``."""
    p = work[0]
    np.add(r2, 1.0, out=p)
    np.divide(1.0, p, out=p)
    np.sqrt(p, out=s)
    np.multiply(s, p, out=h)
    np.multiply(h, p, out=k)
    k *= 3.0
    np.negative(h, out=h)


def saturation_coeffs(tanh: bool | np.ndarray, r: np.ndarray, r2: np.ndarray, s, h, k, work: np.ndarray) -> None:
    """Per-vehicle choice of saturation; ``tanh`` is a bool or a mask broadcastable to ``r``."""
    if tanh is True:
        tanh_coeffs(r, r2, s, h, k, work)
    elif tanh is False:
        algebraic_coeffs(r2, s, h, k, work)
    else:
        tanh_coeffs(r, r2, s, h, k, work)
        a = np.empty((3,) + r.shape)
        algebraic_coeffs(r2, a[0], a[1], a[2], work)
        alg = np.broadcast_to(~tanh, r.shape)
        np.copyto(s, a[0], where=alg)
        np.copyto(h, a[1], where=alg)
        np.copyto(k, a[2], where=alg)


def _sum3(P: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out = P[:, 0] + P[:, 1] + P[:, 2]`` (the component sum of stacked products; two adds are
    faster than ``np.sum(axis=1)`` here)."""
    np.add(P[:, 0], P[:, 1], out=out)
    out += P[:, 2]
    return out


class BatchedController:
    """The RC law for ``M`` vehicles: directed sensing edges ``src -> dst`` (``dst`` a neighbour of
    ``src``, block-diagonal over stacked swarms, sorted by ``src``) with weights ``a_ij``.

    The vehicles are processed in contiguous row chunks of about ``chunk_edges`` directed edges
    (bounding the per-edge temporaries); the chunks share the per-vehicle inputs and outputs.
    Results do not depend on the chunking (tested bit for bit).

    Args:
        src, dst, weight: the directed edges (0-based vehicle indices) and ``a_ij``.
        params: per-vehicle gains and vehicle model.
        chunk_edges: target directed edges per chunk.

    After :meth:`compute`, the attributes hold (body frame of each vehicle, SI units):
    ``u (M,)`` N, ``u_dot (M,)`` N/s, ``tau (3, M)`` N·m (eq. 5), ``omega_cmd (3, M)`` rad/s and
    ``thrust_normalised (M,)``, ``thrust_saturated (M,)`` (the rate-level law, as
    :meth:`RendezvousController.rate_command`), and the command the simulator applies,
    ``u_cmd (M,)``, ``tau_cmd (3, M)``: ``(u, τ)`` in torque mode; in rate mode the normalised
    thrust times ``max_thrust_N`` and the idealised rate loop's torque
    (:func:`rdv_mav.dynamics.rate_loop.rate_loop_torque`).
    """

    def __init__(self, src: np.ndarray, dst: np.ndarray, weight: np.ndarray, params: BatchParams, *,
                 chunk_edges: int = CHUNK_EDGES) -> None:  # fmt: skip
        M = params.n
        src = np.asarray(src, dtype=np.intp)
        dst = np.asarray(dst, dtype=np.intp)
        weight = np.asarray(weight, dtype=np.float64)
        if len(src) and (src.min() < 0 or src.max() >= M or dst.min() < 0 or dst.max() >= M):
            raise ValueError(f"edge vehicle index out of range 0..{M - 1}")
        self.M = M
        self.p = params
        self.n_edges = len(src)
        f8 = np.float64
        self.u = np.empty(M, f8)
        self.u_dot = np.empty(M, f8)
        self.tau = np.empty((3, M), f8)
        self.omega_cmd = np.empty((3, M), f8)
        self.thrust_normalised = np.empty(M, f8)
        self.thrust_saturated = np.empty(M, bool)
        self.u_cmd = np.empty(M, f8)
        self.tau_cmd = np.empty((3, M), f8)
        self._C = np.empty((3, M), f8)  # c_i = R_i (ω_i × e3), world
        self._PP = np.empty((6, M), f8)  # u_i b3_i/m, u_i c_i/m (this evaluation)
        self._QQ = np.empty((6, M), f8)  # u_j b3_j/m, (u_j c_j + u̇_j b3_j)/m with the shared u_j, u̇_j
        self._T3 = np.empty((3, M), f8)  # u̇_j b3_j (simultaneous mode)
        self._tmp = np.empty((3, M), f8)
        self._t = np.empty(M, f8)
        bounds = chunk_bounds(np.bincount(src, minlength=M), chunk_edges)
        starts = np.searchsorted(src, bounds)
        self.chunks = [
            _RowKernel(self, v0, v1, src[a:b] - v0, dst[a:b], weight[a:b]) for (v0, v1), (a, b) in
            zip(zip(bounds[:-1], bounds[1:]), zip(starts[:-1], starts[1:]))
        ]  # fmt: skip

    def compute(
        self,
        XV: np.ndarray,
        R: np.ndarray,
        omega: np.ndarray,
        u_shared: np.ndarray | None,
        u_dot_shared: np.ndarray | None,
        *,
        simultaneous: bool,
    ) -> None:
        """Evaluate the law for every vehicle.

        Args:
            XV: ``(6, M)`` positions (m) over velocities (m/s), NED, as the sensors report them.
            R: ``(9, M)`` measured attitudes (FRD body -> NED, row-major).
            omega: ``(3, M)`` measured body rates, rad/s.
            u_shared, u_dot_shared: ``(M,)`` the ``(u_j, u̇_j)`` each vehicle last shared (N, N/s);
                ignored (may be None) when ``simultaneous``.
            simultaneous: use this evaluation's own ``(u_j, u̇_j)`` (continuous-time law).
        """
        mul = np.multiply
        b3 = R[2::3]  # R_i e3, world
        C = self._C
        # c_i = R_i (ω × e3) = ω_y R_i[:, 0] - ω_x R_i[:, 1]
        mul(R[0::3], omega[1], out=C)
        mul(R[1::3], omega[0], out=self._tmp)
        C -= self._tmp
        if simultaneous:
            # T_d -> u for everyone, then Ṫ_d -> u̇ with this evaluation's u_j, then the u̇_j terms
            for k in self.chunks:
                k.pass1(XV, R, C)
            for k in self.chunks:
                k.pass2(self._PP, R, C)
            mul(b3, self.u_dot, out=self._T3)
            for k in self.chunks:
                k.neighbour_u_dot_term(self._T3)
                k.finish(R, omega)
            return
        QQ, t = self._QQ, self._t
        inv_m = self.p.inv_mass
        mul(u_shared, inv_m, out=t)
        mul(b3, t, out=QQ[0:3])
        mul(C, t, out=QQ[3:6])
        mul(u_dot_shared, inv_m, out=t)
        mul(b3, t, out=self._tmp)
        QQ[3:6] += self._tmp
        for k in self.chunks:
            k.pass1(XV, R, C)
            k.pass2(QQ, R, C)
            k.finish(R, omega)

    def full_outputs(self, R: np.ndarray) -> dict[str, np.ndarray]:
        """Every :class:`~rdv_mav.control.RCOutput` field of the last :meth:`compute`, body frame,
        ``(3, M)`` each (``u``, ``u_dot`` ``(M,)``); ``R`` is the attitude field passed to it."""
        parts = [k.full_outputs(R[:, k.v0 : k.v1]) for k in self.chunks]
        return {f: np.concatenate([q[f] for q in parts], axis=-1) for f in parts[0]}


def chunk_bounds(degree: np.ndarray, chunk_edges: int) -> np.ndarray:
    """Vehicle boundaries ``[0, ..., M]`` of contiguous chunks of about ``chunk_edges`` edges."""
    M = len(degree)
    cum = np.concatenate([[0], np.cumsum(degree)])
    n_chunks = max(1, int(round(cum[-1] / max(chunk_edges, 1))))
    cuts = np.searchsorted(cum, np.arange(1, n_chunks) * cum[-1] / n_chunks)
    return np.unique(np.concatenate([[0], np.clip(cuts, 1, M - 1) if M > 1 else [], [M]])).astype(np.intp)


class _RowKernel:
    """The law for vehicles ``v0..v1-1`` (its rows): own quantities are slices of the batch's
    per-vehicle arrays, neighbours' quantities are gathered from the whole batch."""

    def __init__(self, parent: BatchedController, v0: int, v1: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray) -> None:
        self.v0, self.v1 = int(v0), int(v1)
        sl = slice(self.v0, self.v1)
        self.sl = sl
        params = parent.p.rows(self.v0, self.v1)
        self.p = params
        L = EdgeLayout.build(self.v1 - self.v0, src, dst, weight, pad_offset=self.v0)
        self.layout = L
        M, w, R = params.n, L.width, L.n_rows
        self.M = M
        ex = L.expand
        f8 = np.float64

        def rows(x):
            """A per-vehicle parameter as a per-row broadcastable value."""
            return x if np.ndim(x) == 0 else ex(np.asarray(x)[None, :])[0]

        a = L.weight
        self._inv_m_r = rows(params.inv_mass)
        self._aab = np.stack([a, a / rows(params.b)])  # (2, w, R): a_ij, a_ij/b
        self._abm = self._aab[1] * self._inv_m_r  # a_ij/(b m)
        tanh = params.tanh
        self._tanh_e = tanh if isinstance(tanh, bool) else rows(tanh.astype(np.float64)).astype(bool)[None, None, :]
        self._tanh_v = tanh  # per vehicle (the drift-removal term)
        # per-edge buffers
        self._U = np.empty((4, 3, w, R), f8)  # x_ij, v_ij, f = R_i R_iᵀ v̇_ij, g (world)
        self._PR = np.empty((6, 3, w, R), f8)  # products for the dot products
        self._DOT = np.empty((6, w, R), f8)
        self._r2 = np.empty((2, w, R), f8)
        self._r = np.empty((2, w, R), f8)
        self._S = np.empty((2, w, R), f8)
        self._H = np.empty((2, w, R), f8)
        self._K = np.empty((2, w, R), f8)
        self._cw = np.empty((2, w, R), f8)
        self._AS = np.empty((2, w, R), f8)
        self._AH = np.empty((2, w, R), f8)
        self._AP = np.empty((2, w, R), f8)
        self._S2 = np.empty((2, w, R), f8)
        self._t2 = np.empty((2, w, R), f8)
        self._e1 = np.empty((3, 2, w, R), f8)
        self._V3 = np.empty((3, w, R), f8)
        self._OUT = np.empty((10, w, R), f8)
        # per-vehicle buffers (own rows)
        self._T = np.empty((3, M), f8)
        self._SUM2 = np.empty((10, M), f8)
        self._A = np.empty((3, M), f8)
        self._G = np.empty((3, M), f8)
        self._m = np.empty((8, M), f8)
        self._v3 = np.empty((6, 3, M), f8)
        self._ND = np.empty((3, 2, M), f8)
        self._dz = np.empty((3, M), f8)  # drift removal: s, h, k of σ(v_i)
        self._dzw = np.empty((3, M), f8)
        self._NV = np.empty((3, 3, M), f8)  # world n, n × ṅ, n × n̈
        self._NB = np.empty((3, 3, M), f8)  # the same in body frame
        self._NBt = np.empty((3, 3, M), f8)
        self._WW = np.empty((3, 3, M), f8)  # ω, ω̃, ω̇_ref (body)
        self._JW = np.empty((3, 3, M), f8)
        self._X2 = np.empty((3, 2, M), f8)
        self._t2M = np.empty((2, M), f8)
        self._damp = np.empty((3, M), f8)
        # outputs: views of the batch's arrays
        self.u = parent.u[sl]
        self.u_dot = parent.u_dot[sl]
        self.tau = parent.tau[:, sl]
        self.omega_cmd = parent.omega_cmd[:, sl]
        self.thrust_normalised = parent.thrust_normalised[sl]
        self.thrust_saturated = parent.thrust_saturated[sl]
        self.u_cmd = parent.u_cmd[sl]
        self.tau_cmd = parent.tau_cmd[:, sl]
        self._PP = parent._PP[:, sl]
        self._rate_mode = params.output_mode == "rate"
        self._kdiag = params.K_omega.d.reshape(3, -1) if not params.K_omega.shared else params.K_omega.d.reshape(3, 1)
        self._world: dict[str, np.ndarray] = {}

    def pass1(self, XV: np.ndarray, R: np.ndarray, C: np.ndarray) -> None:
        """``x_ij, v_ij``, the saturation coefficients, ``T_d`` and ``u = ‖T_d‖``; fills this
        chunk's columns of the batch's ``u`` and ``(u_i b3_i/m, u_i c_i/m)`` table."""
        p, L, sl = self.p, self.layout, self.sl
        U, PR = self._U, self._PR
        mul, sub = np.multiply, np.subtract
        xv = U[0:2].reshape(6, *U.shape[2:])
        L.gather(XV, xv)
        sub(xv, L.expand(XV[:, sl])[:, None, :], out=xv)
        sq = PR[0:2]
        mul(U[0:2], U[0:2], out=sq)
        _sum3(sq, self._r2)
        np.sqrt(self._r2, out=self._r)
        S, H, K = self._S, self._H, self._K
        saturation_coeffs(self._tanh_e, self._r, self._r2, S, H, K, self._e1)
        AS = self._AS
        mul(self._aab, S, out=AS)  # a s_x, (a/b) s_v
        W1 = self._OUT[0:3]
        mul(U[0], AS[0], out=W1)
        mul(U[1], AS[1], out=self._V3)
        W1 += self._V3
        T = self._T
        L.reduce(W1, out=T)
        T[2] -= p.alpha_N  # α w = -‖α w‖ e3 in NED
        if p.any_drift:
            self._drift_pass1(XV[3:6, sl])
        u = self.u
        dot(T, T, u, self._m[0])
        np.sqrt(u, out=u)
        um = self._m[1]
        mul(u, p.inv_mass, out=um)
        mul(R[2::3, sl], um, out=self._PP[0:3])
        mul(C[:, sl], um, out=self._PP[3:6])

    def pass2(self, table: np.ndarray, R: np.ndarray, C: np.ndarray) -> None:
        """``Ṫ_d``, the ``u̇_i``-free part of ``T̈_d``, ``G`` (``T̈_d = A + u̇_i G``) and ``u̇``, with the
        neighbours' ``(u_j b3_j/m, (u_j c_j + u̇_j b3_j)/m)`` from ``table (6, M_batch)``."""
        p, L, sl = self.p, self.layout, self.sl
        U, PR, DOT = self._U, self._PR, self._DOT
        mul, add, sub = np.multiply, np.add, np.subtract
        H, K, AS = self._H, self._K, self._AS
        b3 = R[2::3, sl]
        fg = U[2:4].reshape(6, *U.shape[2:])
        L.gather(table, fg)
        sub(L.expand(self._PP)[:, None, :], fg, out=fg)  # f = P_i - Q_j, g likewise
        mul(U[0:2], U[1:3], out=PR[0:2])  # x·v, v·f
        mul(U[0:2], U[2:4], out=PR[2:4])  # x·f, v·g
        mul(U[1:3], U[1:3], out=PR[4:6])  # v·v, f·f
        _sum3(PR[0:6], DOT)
        S1 = DOT[0:2]  # (x·v, v·f) = (z·ż) for z = x, v
        S2 = self._S2
        add(DOT[2:4], DOT[4:6], out=S2)  # (ż·ż + z·z̈)
        AH, AP, t2 = self._AH, self._AP, self._t2
        mul(H, S1, out=AH)  # h (z·ż)
        mul(H, S2, out=AP)
        mul(S1, S1, out=t2)
        t2 *= K
        AP += t2  # p = h (ż·ż + z·z̈) + k (z·ż)²
        AH *= self._aab  # (a h_x x·v, (a/b) h_v v·f)
        AP *= self._aab
        cw = self._cw
        OUT = self._OUT
        # D_e = AH0 x + (AS0 + AH1) v + AS1 f
        D, A, V3 = OUT[0:3], OUT[3:6], self._V3
        mul(U[0], AH[0], out=D)
        add(AS[0], AH[1], out=cw[0])
        mul(U[1], cw[0], out=V3)
        D += V3
        mul(U[2], AS[1], out=V3)
        D += V3
        # A_e = AP0 x + (2 AH0 + AP1) v + (AS0 + 2 AH1) f + AS1 g
        mul(U[0], AP[0], out=A)
        mul(AH[0], 2.0, out=cw[0])
        cw[0] += AP[1]
        mul(U[1], cw[0], out=V3)
        A += V3
        mul(AH[1], 2.0, out=cw[0])
        cw[0] += AS[0]
        mul(U[2], cw[0], out=V3)
        A += V3
        mul(U[3], AS[1], out=V3)
        A += V3
        # G_e = (a/(b m)) Dσ(v) b3_i = (a/(b m)) (s_v b3_i + h_v (v·b3_i) v)
        vb = cw[1]
        mul(U[1], L.expand(b3)[:, None, :], out=V3)
        add(V3[0], V3[1], out=vb)
        vb += V3[2]
        vb *= H[1]
        vb *= self._abm
        mul(U[1], vb, out=OUT[6:9])
        mul(AS[1], self._inv_m_r, out=OUT[9])
        SUM2 = self._SUM2
        L.reduce(OUT, out=SUM2)
        Dv = SUM2[0:3]
        A_ = self._A
        A_[...] = SUM2[3:6]
        G = self._G
        mul(b3, SUM2[9], out=G)
        G += SUM2[6:9]
        if p.any_drift:
            self._drift_pass2(Dv, A_, G, self.u, b3, C[:, sl])
        ud = self.u_dot
        dot(self._T, Dv, ud, self._m[0])
        ud /= self.u
        mul(G, ud, out=self._v3[0])
        A_ += self._v3[0]

    def neighbour_u_dot_term(self, table3: np.ndarray) -> None:
        """Add ``-Σ_j (a/(b m)) u̇_j Dσ(v_ij) b3_j`` (the ``u̇_j`` part of ``g``) once every
        ``u̇_j`` of this evaluation is known; ``table3 (3, M_batch)`` holds ``u̇_j b3_j``."""
        L, U = self.layout, self._U
        Z = self._PR[0]
        L.gather(table3, Z)
        V3, c = self._V3, self._cw[1]
        np.multiply(U[1], Z, out=V3)
        np.add(V3[0], V3[1], out=c)  # v·(u̇_j b3_j)
        c += V3[2]
        c *= self._H[1]
        c *= self._abm
        np.multiply(U[1], c, out=V3)
        np.multiply(self._S[1], self._abm, out=c)
        Z *= c
        Z += V3
        acc = self._v3[1]
        L.reduce(Z, out=acc)
        self._A -= acc

    def _drift_pass1(self, Vw: np.ndarray) -> None:
        """Opt-in drift removal: ``T_d += -(a_0/b) σ(v_i)``, own ABSOLUTE velocity (world)."""
        p = self.p
        m = self._m
        r2, r = m[2], m[3]
        dot(Vw, Vw, r2, m[0])
        np.sqrt(r2, out=r)
        sz, hz, kz = self._dz
        saturation_coeffs(self._tanh_v, r, r2, sz, hz, kz, self._dzw)
        a0 = -np.asarray(p.drift_gain_N) / np.asarray(p.b)  # 0 where drift removal is off
        self._a0 = a0
        c = np.multiply(sz, a0)
        self._T += Vw * c
        self._z = Vw

    def _drift_pass2(self, D: np.ndarray, A: np.ndarray, G: np.ndarray, u, b3, C) -> None:
        """Derivatives of the drift term along the dynamics: ``ż = g e3 - (u/m) b3``,
        ``z̈ = -(u c + u̇ b3)/m`` (world); its ``u̇`` part goes into ``G``."""
        p = self.p
        z, a0 = self._z, self._a0
        sz, hz, kz = self._dz
        um = u * p.inv_mass
        f = -b3 * um
        f[2] += p.gravity_mps2
        gd = -C * um
        zf = (z * f).sum(axis=0)
        hzf = hz * zf
        pz = hz * ((f * f).sum(axis=0) + (z * gd).sum(axis=0)) + kz * zf * zf
        D += a0 * (sz * f + hzf * z)
        A += a0 * (sz * gd + 2.0 * hzf * f + pz * z)
        c = -a0 * p.inv_mass
        zb = (z * b3).sum(axis=0)
        G += c * (sz * b3 + hz * zb * z)

    def finish(self, R: np.ndarray, omega: np.ndarray) -> None:
        """``n = T/u`` and its derivatives, ``ω_ref``, ``ω̇_ref`` (world, then body), eq. 8/TDC and eq. 5;
        ``R``, ``omega`` are the batch's fields (this chunk reads its columns)."""
        p = self.p
        R = R[:, self.sl]
        omega = omega[:, self.sl]
        T, D, A = self._T, self._SUM2[0:3], self._A
        mul = np.multiply
        u, ud = self.u, self.u_dot
        m = self._m
        inv_u = m[2]
        np.divide(1.0, u, out=inv_u)
        NV = self._NV
        n = self._v3[2]
        ND = self._ND  # (3, 2, M): ṅ, n̈
        nd = ND[:, 0]
        ndd = ND[:, 1]
        tmp3 = self._v3[5]
        mul(T, inv_u, out=n)
        mul(n, ud, out=nd)
        np.subtract(D, nd, out=nd)
        nd *= inv_u
        udd = m[3]
        dot(nd, D, udd, m[4])
        dot(n, A, m[5], m[4])
        udd += m[5]
        # n̈ = (A - 2 u̇ ṅ - ü n)/u
        mul(nd, ud, out=ndd)
        ndd *= -2.0
        ndd += A
        mul(n, udd, out=tmp3)
        ndd -= tmp3
        ndd *= inv_u
        NV[:, 0] = n
        cross(n[:, None, :], ND, NV[:, 1:3], self._t2M)  # n × ṅ, n × n̈
        NB = self._NB
        rot_t_apply(R, NV, NB, self._NBt)
        nb, wr, xb = NB[:, 0], NB[:, 1], NB[:, 2]  # R_iᵀ n = -q̃, ω_ref, R_iᵀ(n × n̈)
        WW = self._WW
        WW[:, 0] = omega
        np.subtract(omega, wr, out=WW[:, 1])  # ω̃
        cross(wr, omega, WW[:, 2], m[4])  # ω̇_ref = ω × (ṅ × n)_body + R_iᵀ(n × n̈) = ω_ref × ω + ...
        WW[:, 2] += xb
        JW = self._JW
        p.J.apply(WW, JW, self._NBt[0])
        X2 = self._X2
        cross(WW[:, 0:2], JW[:, 0:2], X2, self._t2M)  # ω × Jω, ω̃ × Jω̃
        wt = WW[:, 1]
        tau = self.tau
        # τ_d: k_q e3 × q̃ = k_q (n_y, -n_x, 0) in body, minus the damping
        if p.paper_tdc is True:
            p.K_omega.apply(wt, tau, m[4])
            np.negative(tau, out=tau)
        else:
            damp = np.divide(wt, p.omega_sat, out=self._damp)
            np.tanh(damp, out=damp)
            damp *= self._kdiag
            damp *= np.asarray(p.omega_sat)
            if p.paper_tdc is False:
                np.negative(damp, out=tau)
            else:
                p.K_omega.apply(wt, tau, m[4])
                np.negative(tau, out=tau)
                np.copyto(tau, -damp, where=~p.paper_tdc[None, :])
        kq = p.k_q
        mul(nb[1], kq, out=m[4])
        tau[0] += m[4]
        mul(nb[0], kq, out=m[4])
        tau[1] -= m[4]
        # eq. 5: τ = τ_d - ω̃ × Jω̃ + ω × Jω + J ω̇_ref
        tau -= X2[:, 1]
        tau += X2[:, 0]
        tau += JW[:, 2]
        # rate level: ω_cmd = ω_ref + k e3 × q̃, thrust u/u_max clipped at 1
        oc = self.omega_cmd
        oc[...] = wr
        k = p.rate_gain
        mul(nb[1], k, out=m[4])
        oc[0] += m[4]
        mul(nb[0], k, out=m[4])
        oc[1] -= m[4]
        tn = self.thrust_normalised
        np.divide(u, p.max_thrust_N, out=tn)
        np.greater(tn, 1.0, out=self.thrust_saturated)
        np.minimum(tn, 1.0, out=tn)
        if self._rate_mode:
            # idealised rate loop: τ = J k_r (ω_cmd - ω) + ω × Jω
            mul(tn, p.max_thrust_N, out=self.u_cmd)
            e = self._v3[5]
            np.subtract(oc, omega, out=e)
            e *= p.rate_loop_bw
            p.J.apply(e, self.tau_cmd, m[4])
            self.tau_cmd += X2[:, 0]
        else:
            self.u_cmd[...] = u
            self.tau_cmd[...] = tau
        self._world = {"T": T, "D": D, "A": A, "nd": nd, "ndd": ndd}

    # -- for tests and diagnostics -----------------------------------------------------------------
    def full_outputs(self, R: np.ndarray) -> dict[str, np.ndarray]:
        """This chunk's RCOutput fields (``R``: its columns of the attitude field)."""
        w = self._world
        out = {"u": self.u.copy(), "u_dot": self.u_dot.copy()}
        tmp = np.empty((3, self.M))
        for name, key, sign in (("T_d", "T", 1.0), ("T_d_dot", "D", 1.0), ("T_d_ddot", "A", 1.0),
                                ("q_ref_dot", "nd", -1.0), ("q_ref_ddot", "ndd", -1.0)):  # fmt: skip
            v = np.empty((3, self.M))
            rot_t_apply(R, w[key], v, tmp)
            out[name] = sign * v
        NB, WW = self._NB, self._WW
        out["q_tilde"] = -NB[:, 0]
        out["omega_ref"] = NB[:, 1].copy()
        out["omega_ref_dot"] = WW[:, 2].copy()
        out["omega_tilde"] = WW[:, 1].copy()
        out["tau"] = self.tau.copy()
        return out
