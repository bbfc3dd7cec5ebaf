"""Vectors, quaternions and rotation matrices stacked over many vehicles (component-major).

A 3-vector field is an array ``(3, ...)`` (one contiguous row per component), a quaternion field
``(4, ...)`` ``(w, x, y, z)`` Hamilton, body -> world, and a rotation field ``(9, ...)``
row-major ``(r00, r01, r02, r10, ..., r22)``, mapping FRD body to NED world coordinates: the
conventions of :mod:`rdv_mav.geometry`, one column per vehicle. Every function writes into
``out`` (no allocation in the hot loop); per-component calls on contiguous rows were measured
faster than ``np.cross``, ``np.einsum`` or fancy-indexed rolls for these shapes.
"""

from __future__ import annotations

import numpy as np


def cross(a: np.ndarray, b: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """``out = a × b`` for ``(3, ...)`` fields; ``tmp`` has the shape of one component. ``out``
    must not alias ``a`` or ``b``."""
    mul, sub = np.multiply, np.subtract
    mul(a[1], b[2], out=out[0])
    mul(a[2], b[1], out=tmp)
    sub(out[0], tmp, out=out[0])
    mul(a[2], b[0], out=out[1])
    mul(a[0], b[2], out=tmp)
    sub(out[1], tmp, out=out[1])
    mul(a[0], b[1], out=out[2])
    mul(a[1], b[0], out=tmp)
    sub(out[2], tmp, out=out[2])
    return out


def dot(a: np.ndarray, b: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """``out = a · b`` over the component axis of ``(3, ...)`` fields."""
    np.multiply(a[0], b[0], out=out)
    np.multiply(a[1], b[1], out=tmp)
    out += tmp
    np.multiply(a[2], b[2], out=tmp)
    out += tmp
    return out


def quat_mul(p: np.ndarray, q: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """Hamilton product ``out = p ⊗ q`` of ``(4, ...)`` fields (as :func:`rdv_mav.geometry.quat_mul`)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    mul = np.multiply
    o = out

    def acc(k: int, terms: tuple) -> None:
        (s0, a0, b0), *rest = terms
        mul(a0, b0, out=o[k])
        if s0 < 0:
            np.negative(o[k], out=o[k])
        for s, a, b in rest:
            mul(a, b, out=tmp)
            if s > 0:
                o[k] += tmp
            else:
                o[k] -= tmp

    acc(0, ((1, pw, qw), (-1, px, qx), (-1, py, qy), (-1, pz, qz)))
    acc(1, ((1, pw, qx), (1, px, qw), (1, py, qz), (-1, pz, qy)))
    acc(2, ((1, pw, qy), (-1, px, qz), (1, py, qw), (1, pz, qx)))
    acc(3, ((1, pw, qz), (1, px, qy), (-1, py, qx), (1, pz, qw)))
    return out


def quat_to_rot(q: np.ndarray, out: np.ndarray, work: np.ndarray) -> np.ndarray:
    """Rotation field ``(9, M)`` of a quaternion field ``(4, M)``, normalising on the way (as
    :func:`rdv_mav.geometry.quat_to_rot`: ``s = 2/‖q‖²``). ``work`` is ``(10, M)`` scratch."""
    w, x, y, z = q
    mul = np.multiply
    sq = work[0:4]
    mul(q, q, out=sq)
    s = work[4]
    np.add(sq[0], sq[1], out=s)  # w² + x² + y² + z², in the reference's order
    s += sq[2]
    s += sq[3]
    np.divide(2.0, s, out=s)
    xx, yy, zz = work[5], work[6], work[7]
    mul(sq[1], s, out=xx)
    mul(sq[2], s, out=yy)
    mul(sq[3], s, out=zz)
    t, u = work[8], work[9]
    # diagonal
    np.subtract(1.0, yy, out=out[0])
    out[0] -= zz
    np.subtract(1.0, xx, out=out[4])
    out[4] -= zz
    np.subtract(1.0, xx, out=out[8])
    out[8] -= yy
    # xy ± wz
    mul(x, y, out=t)
    t *= s
    mul(w, z, out=u)
    u *= s
    np.subtract(t, u, out=out[1])
    np.add(t, u, out=out[3])
    # xz ± wy
    mul(x, z, out=t)
    t *= s
    mul(w, y, out=u)
    u *= s
    np.add(t, u, out=out[2])
    np.subtract(t, u, out=out[6])
    # yz ± wx
    mul(y, z, out=t)
    t *= s
    mul(w, x, out=u)
    u *= s
    np.subtract(t, u, out=out[5])
    np.add(t, u, out=out[7])
    return out


def rot_t_apply(R: np.ndarray, v: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """``out = Rᵀ v`` (world -> body) for a rotation field ``(9, M)`` and ``v`` of shape
    ``(3, K, M)`` (``K`` vectors per vehicle at once) or ``(3, M)``; ``tmp`` like ``out``."""
    if v.ndim == 3:
        c0, c1, c2 = R[0:3, None, :], R[3:6, None, :], R[6:9, None, :]
        v0, v1, v2 = v[0][None], v[1][None], v[2][None]
    else:
        c0, c1, c2 = R[0:3], R[3:6], R[6:9]
        v0, v1, v2 = v[0][None], v[1][None], v[2][None]
    np.multiply(c0, v0, out=out)
    np.multiply(c1, v1, out=tmp)
    out += tmp
    np.multiply(c2, v2, out=tmp)
    out += tmp
    return out


def orthonormality_error(R: np.ndarray) -> float:
    """Worst ``max |RᵀR - I|`` over the field (as :func:`rdv_mav.geometry.orthonormality_error`)."""
    Rm = R.reshape(3, 3, -1)
    P = np.einsum("rim,rjm->ijm", Rm, Rm)
    P[0, 0] -= 1.0
    P[1, 1] -= 1.0
    P[2, 2] -= 1.0
    return float(np.abs(P).max()) if P.size else 0.0
