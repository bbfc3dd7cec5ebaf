"""Reference implementation of the RC law in numpy, written to read like the paper.

Slow (numpy on 3-vectors) and deliberately organised differently from the fast kernel in
:mod:`rdv_mav.control.consensus` / :mod:`rdv_mav.control.rendezvous` (matrices ``Dσ``, the
derivative chain staged literally as ``T_d -> u -> Ṫ_d -> u̇ -> T̈_d``). Tests check the two
agree; ``rdv-mav bench`` uses it as the baseline.
"""

from __future__ import annotations

import numpy as np

from rdv_mav.control.inputs import LocalInput
from rdv_mav.control.rendezvous import RendezvousController

E3 = np.array([0.0, 0.0, 1.0])


def _coeffs(ctrl: RendezvousController, z: np.ndarray) -> tuple[float, float, float]:
    return ctrl.consensus.saturation.coeffs(float(np.linalg.norm(z)))


def _sigma(c, z):
    return c[0] * z


def _dsigma(c, z):
    """Jacobian ``Dσ(z) = s I + h z zᵀ``."""
    return c[0] * np.eye(3) + c[1] * np.outer(z, z)


def _d2sigma(c, z, zd):
    """``D²σ(z)[ż, ż]``: the part of ``d²σ/dt²`` that does not involve ``z̈``."""
    zz = z @ zd
    return 2.0 * c[1] * zz * zd + (c[1] * (zd @ zd) + c[2] * zz * zz) * z


def reference_compute(ctrl: RendezvousController, inp: LocalInput) -> dict[str, np.ndarray | float]:
    """Eq. 5 for one vehicle; returns the same quantities as :class:`RCOutput` as numpy arrays."""
    cc = ctrl.consensus
    m, b, g = cc.mass_kg, cc.b, cc.gravity_mps2
    J = np.array(ctrl.J).reshape(3, 3)
    w = np.array(inp.omega_body)
    up = np.array(inp.up_body)
    terms = []
    for nb in inp.neighbours:
        a = cc.weights.get(nb.vehicle_id, 0.0) * nb.fade
        if a == 0.0:
            continue
        x = np.array(nb.x_rel_body)
        v = np.array(nb.v_rel_body)
        Rij = np.array(nb.R_rel).reshape(3, 3)
        terms.append((a, x, v, Rij, np.array(nb.omega_body), nb.u, nb.u_dot))
    # eq. 7 in body frame
    T = cc.alpha_N * up
    for a, x, v, *_ in terms:
        T = T + a * (_sigma(_coeffs(ctrl, x), x) + _sigma(_coeffs(ctrl, v), v) / b)
    vo = None
    if cc.drift_gain_N > 0.0:
        vo = np.array(inp.v_own_body)
        T = T - cc.drift_gain_N / b * _sigma(_coeffs(ctrl, vo), vo)
    u = float(np.linalg.norm(T))
    # first derivative (Lemma 1)
    Td = np.zeros(3)
    vdots = []
    for a, x, v, Rij, _wj, uj, _udj in terms:
        vdot = (u * E3 - uj * Rij @ E3) / m
        vdots.append(vdot)
        Td = Td + a * (_dsigma(_coeffs(ctrl, x), x) @ v + _dsigma(_coeffs(ctrl, v), v) @ vdot / b)
    if vo is not None:
        vodot = -g * up - u * E3 / m
        Td = Td - cc.drift_gain_N / b * (_dsigma(_coeffs(ctrl, vo), vo) @ vodot)
    ud = float(T @ Td / u)
    # second derivative
    Tdd = np.zeros(3)
    for (a, x, v, Rij, wj, uj, udj), vdot in zip(terms, vdots):
        vddot = (ud * E3 + u * np.cross(w, E3) - udj * Rij @ E3 - uj * Rij @ np.cross(wj, E3)) / m
        cx, cv = _coeffs(ctrl, x), _coeffs(ctrl, v)
        sxdd = _dsigma(cx, x) @ vdot + _d2sigma(cx, x, v)
        svdd = _dsigma(cv, v) @ vddot + _d2sigma(cv, v, vdot)
        Tdd = Tdd + a * (sxdd + svdd / b)
    if vo is not None:
        vodot = -g * up - u * E3 / m
        voddot = -(ud * E3 + u * np.cross(w, E3)) / m
        co = _coeffs(ctrl, vo)
        Tdd = Tdd - cc.drift_gain_N / b * (_dsigma(co, vo) @ voddot + _d2sigma(co, vo, vodot))
    # q_ref = -T/‖T‖ and its derivatives (unit-vector calculus)
    qa = -T / u
    qb = -(Td - (T / u) * ud) / u
    udd = float(-qb @ Td + (T / u) @ Tdd)  # ü = ṅ·Ṫ + n·T̈
    n, nd = T / u, (Td - (T / u) * ud) / u
    ndd = (Tdd - 2.0 * ud * nd - udd * n) / u
    qc = -ndd
    omega_ref = np.cross(qa, qb)
    omega_ref_dot = np.cross(w, np.cross(qb, qa)) + np.cross(qa, qc)
    wt = w - omega_ref
    tau_d = np.array(ctrl.tdc.torque(tuple(qa), tuple(wt)))
    tau = tau_d - np.cross(wt, J @ wt) + np.cross(w, J @ w) + J @ omega_ref_dot
    return {
        "u": u,
        "u_dot": ud,
        "tau": tau,
        "T_d": T,
        "T_d_dot": Td,
        "T_d_ddot": Tdd,
        "q_tilde": qa,
        "q_ref_dot": qb,
        "q_ref_ddot": qc,
        "omega_ref": omega_ref,
        "omega_ref_dot": omega_ref_dot,
        "omega_tilde": wt,
    }
