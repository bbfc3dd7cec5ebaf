"""Radial saturations ``σ(z) = z s(‖z‖)`` and the coefficients of their first two derivatives.

Every consensus law in :mod:`rdv_mav.control.consensus` is built from a radial saturation.
For ``z(t)`` with ``r = ‖z‖`` the chain rule gives (derived in docs/derivations.md)::

    dσ/dt   = s ż + h (z·ż) z
    d²σ/dt² = s z̈ + 2 h (z·ż) ż + (h (ż·ż + z·z̈) + k (z·ż)²) z

with ``h(r) = s'(r)/r`` and ``k(r) = h'(r)/r``. Both are smooth, even functions of ``r``, so
``coeffs(r)`` returning ``(s, h, k)`` is all a law needs, and the ``‖z‖ -> 0`` limit is a
series branch rather than a division by zero.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Protocol


def _tanh_over_r_coefficients(terms: int) -> tuple[float, ...]:
    """Taylor coefficients c_n of tanh(r)/r = sum c_n r^(2n), exactly, from Bernoulli numbers:
    c_n = 2^(2n+2) (2^(2n+2) - 1) B_(2n+2) / (2n+2)!."""
    B = [Fraction(1)]
    for m in range(1, 2 * terms + 3):
        B.append(-sum(Fraction(math.comb(m + 1, k)) * B[k] for k in range(m)) / (m + 1))
    out = []
    for n in range(terms):
        m = 2 * n + 2
        out.append(float(Fraction(2**m * (2**m - 1)) * B[m] / math.factorial(m)))
    return tuple(out)


_TANH_C = _tanh_over_r_coefficients(20)
_S_SERIES = _TANH_C
_H_SERIES = tuple(2 * n * _TANH_C[n] for n in range(1, len(_TANH_C)))  # h = sum 2n c_n r^(2n-2)
_K_SERIES = tuple(2 * n * (2 * n - 2) * _TANH_C[n] for n in range(2, len(_TANH_C)))  # k = sum ... r^(2n-4)
# Below this radius the closed forms lose digits (k loses ~eps/r^4, 3e-14 here); the series
# (radius of convergence pi/2) truncated after r^38 is exact to rounding below it.
_SERIES_RADIUS = 0.3


def _poly(coeffs: tuple[float, ...], x: float) -> float:
    acc = 0.0
    for c in reversed(coeffs):
        acc = acc * x + c
    return acc


class RadialSaturation(Protocol):
    """A smooth radial saturation ``σ(z) = z s(‖z‖)`` with ``‖σ(z)‖ < 1`` and ``z·σ(z) > 0``."""

    name: str

    def coeffs(self, r: float) -> tuple[float, float, float]:
        """``(s(r), h(r), k(r))`` for ``r >= 0``; see the module docstring."""
        ...


class TanhSaturation:
    """``σ(z) = z tanh(‖z‖)/‖z‖``: the paper's magnitude saturation (eq. 7)."""

    name = "tanh"

    def coeffs(self, r: float) -> tuple[float, float, float]:
        if r < _SERIES_RADIUS:
            r2 = r * r
            return _poly(_S_SERIES, r2), _poly(_H_SERIES, r2), _poly(_K_SERIES, r2)
        t = math.tanh(r)
        sech2 = 1.0 - t * t
        r2 = r * r
        r3 = r2 * r
        n = r * sech2 - t
        s = t / r
        h = n / r3
        k = -2.0 * sech2 * t / r3 - 3.0 * n / (r3 * r2)
        return s, h, k

    def __repr__(self) -> str:
        return "TanhSaturation()"


class AlgebraicSaturation:
    """``σ(z) = z / sqrt(1 + ‖z‖²)``: a second member with the same bound and sign properties.

    Slower to saturate than tanh (``‖σ‖ = 0.71`` at 1 m instead of 0.76, 0.89 at 2 m instead of
    0.96), everywhere analytic, no series branch needed.
    """

    name = "algebraic"

    def coeffs(self, r: float) -> tuple[float, float, float]:
        p = 1.0 / (1.0 + r * r)
        s = math.sqrt(p)
        return s, -s * p, 3.0 * s * p * p

    def __repr__(self) -> str:
        return "AlgebraicSaturation()"


SATURATIONS: dict[str, type] = {"tanh": TanhSaturation, "algebraic": AlgebraicSaturation}
