"""The saturation coefficients (s, h, k) against an independent extended-precision evaluation."""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
import pytest

from rdv_mav.control import AlgebraicSaturation, TanhSaturation


def tanh_reference(r: float) -> tuple[float, float, float]:
    """Closed forms in 60-digit decimal arithmetic: the cancellation (~1e-60/r^4) is harmless."""
    with localcontext() as ctx:
        ctx.prec = 60
        r = Decimal(r)
        e2 = (2 * r).exp()
        t = (e2 - 1) / (e2 + 1)
        sech2 = 1 - t * t
        n = r * sech2 - t
        s = t / r
        h = n / r**3
        k = -2 * sech2 * t / r**3 - 3 * n / r**5
        return float(s), float(h), float(k)


@pytest.mark.parametrize("r", [1e-3, 0.01, 0.1, 0.2999999, 0.3, 0.3000001, 0.5, 1.0, 3.0, 12.0])
def test_tanh_coeffs_match_extended_precision(r):
    got = TanhSaturation().coeffs(r)
    want = tanh_reference(r)
    for g, w, name in zip(got, want, "shk"):
        assert g == pytest.approx(w, rel=1e-12, abs=1e-15), (name, r)


def test_tanh_coeffs_limit_at_zero():
    s, h, k = TanhSaturation().coeffs(0.0)
    assert (s, h, k) == (1.0, -2.0 / 3.0, 16.0 / 15.0)


def test_tanh_large_radius_is_saturated_and_finite():
    for r in (30.0, 1e3, 1e8):
        s, h, k = TanhSaturation().coeffs(r)
        assert s == pytest.approx(1.0 / r, rel=1e-12)
        assert all(math.isfinite(c) for c in (s, h, k))
        assert r * s <= 1.0


@pytest.mark.parametrize("sat", [TanhSaturation(), AlgebraicSaturation()])
def test_h_and_k_are_derivatives_of_s(sat):
    """h = s'/r and k = h'/r, checked by central differences away from the series radius."""
    for r in (0.3, 0.7, 1.5, 4.0):
        e = 1e-5
        s_p, h_p, _ = sat.coeffs(r + e)
        s_m, h_m, _ = sat.coeffs(r - e)
        _, h, k = sat.coeffs(r)
        assert (s_p - s_m) / (2 * e) / r == pytest.approx(h, rel=1e-7)
        assert (h_p - h_m) / (2 * e) / r == pytest.approx(k, rel=1e-7)


@pytest.mark.parametrize("sat", [TanhSaturation(), AlgebraicSaturation()])
def test_class_properties_bounded_by_one(sat):
    for r in np.linspace(0, 50, 501):
        s, _, _ = sat.coeffs(float(r))
        assert r * s <= 1.0 and s > 0.0  # tanh rounds to 1.0 in floats beyond r ~ 19
