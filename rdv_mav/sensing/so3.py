"""The rotation-group maps the relative-sensing code needs: ``exp``/``log`` of SO(3) on row-major
9-tuples, a rotation vector from a quaternion, and the chi-square quantile of the innovation gate.

Row-major 3x3 tuples and ``(w, x, y, z)`` quaternions as in :mod:`rdv_mav.geometry`.
"""

from __future__ import annotations

import math

from rdv_mav.geometry import Mat3, Vec3, rot_to_quat

IDENTITY: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def so3_exp(v: Vec3) -> Mat3:
    """``exp(v^×)`` (Rodrigues); exactly the identity for ``v = 0``."""
    x, y, z = v
    t2 = x * x + y * y + z * z
    if t2 == 0.0:
        return IDENTITY
    if t2 < 1e-8:  # series: sin t / t = 1 - t²/6, (1 - cos t)/t² = 1/2 - t²/24
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    return (
        1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z,
        a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z,
        -a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y),
    )  # fmt: skip


def so3_log(R: Mat3) -> Vec3:
    """The rotation vector ``v`` with ``exp(v^×) = R``, ``‖v‖ <= π`` (through the quaternion, so it
    stays accurate near ``π``)."""
    w, x, y, z = rot_to_quat(R)  # w >= 0
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def chi2_quantile(p: float, dof: int) -> float:
    """The ``p`` quantile of the chi-square distribution with ``dof`` degrees of freedom (bisection
    on the regularised lower incomplete gamma function's series; 1e-10 relative)."""
    if not 0.0 < p < 1.0 or dof < 1:
        raise ValueError(f"chi2_quantile: p = {p!r} must be in (0, 1), dof = {dof!r} >= 1")
    a = 0.5 * dof

    def cdf(x: float) -> float:  # P(a, x/2)
        h = 0.5 * x
        if h <= 0.0:
            return 0.0
        if h > a + 40.0 + 10.0 * math.sqrt(a):
            return 1.0
        term = 1.0 / a
        total = term
        n = 1
        while term > total * 1e-17:
            term *= h / (a + n)
            total += term
            n += 1
        return min(1.0, math.exp(a * math.log(h) - h - math.lgamma(a)) * total)

    lo, hi = 0.0, float(dof)
    while cdf(hi) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if cdf(mid) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-10 * hi:
            break
    return 0.5 * (lo + hi)
