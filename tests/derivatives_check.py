"""Analytic derivatives against finite differences along continuous closed-loop trajectories: the
check itself and a near-zero-relative-state scenario, shared by tests/control/test_derivatives.py
and tests/control/test_envelope.py (no test module imports another: docs/testing.md).

NOTES.md's two traps are avoided: the trajectories come from the continuous reference (control
re-evaluated inside the integrator, so u̇ is the real u̇), and inertial derivatives are checked by
differencing the inertial quantity ``R_i · (body-frame value)``.
"""

from __future__ import annotations

import math

import numpy as np

from rdv_mav.geometry import quat_to_rot
from rdv_mav.simulation.continuous import ContinuousReference
from tests.conftest import small_raw

REL, ABS = 1e-6, 1e-9
H = 2e-3  # s; 4th-order central stencil, truncation ~H^4


def _R(y, i):
    return np.array(quat_to_rot(tuple(y[13 * i + 6 : 13 * i + 10]))).reshape(3, 3)


def _quantities(ref: ContinuousReference, y: np.ndarray) -> list[dict]:
    outs = ref.outputs(y)
    rows = []
    for i, o in enumerate(outs):
        R = _R(y, i)
        w = np.array(y[13 * i + 10 : 13 * i + 13])
        qt = np.array(o.q_tilde)
        rows.append(
            {
                "T_d": R @ np.array(o.T_d),
                "T_d_dot": R @ np.array(o.T_d_dot),
                "T_d_ddot": R @ np.array(o.T_d_ddot),
                "u": np.array([o.u]),
                "u_dot": np.array([o.u_dot]),
                "q_ref": R @ qt,
                "q_ref_dot": R @ np.array(o.q_ref_dot),
                "q_ref_ddot": R @ np.array(o.q_ref_ddot),
                "omega_ref_x_q_ref": np.cross(R @ np.array(o.omega_ref), R @ qt),
                "omega_ref": np.array(o.omega_ref),
                "omega_ref_dot": np.array(o.omega_ref_dot),
                "q_tilde": qt,
                "q_tilde_x_omega_tilde": np.cross(qt, w - np.array(o.omega_ref)),
            }
        )
    return rows


# (quantity differenced, analytic derivative)
PAIRS = [
    ("T_d", "T_d_dot"),
    ("T_d_dot", "T_d_ddot"),
    ("u", "u_dot"),
    ("q_ref", "q_ref_dot"),
    ("q_ref", "omega_ref_x_q_ref"),  # checks ω_ref: q̇_ref = (R ω_ref) × q_ref
    ("q_ref_dot", "q_ref_ddot"),
    ("omega_ref", "omega_ref_dot"),
    ("q_tilde", "q_tilde_x_omega_tilde"),  # thrust-direction error dynamics q̃̇ = q̃ × ω̃
]


def check_derivatives(sc, t0: float) -> dict[str, float]:
    ref = ContinuousReference(sc)
    y0 = ref.initial_state()
    if t0 > 0:
        y0 = ref.integrate(y0, 0.0, t0, rtol=1e-10, atol=1e-10).y[:, -1]
    ys = {}
    for k in (-2, -1, 1, 2):
        ys[k] = ref.integrate(y0, t0, t0 + k * H, rtol=1e-13, atol=1e-13).y[:, -1]
    q = {k: _quantities(ref, y) for k, y in ys.items()}
    q0 = _quantities(ref, y0)
    worst: dict[str, float] = {}
    for i in range(sc.n):
        for f, df in PAIRS:
            fd = (8.0 * (q[1][i][f] - q[-1][i][f]) - (q[2][i][f] - q[-2][i][f])) / (12.0 * H)
            an = q0[i][df]
            err = float(np.linalg.norm(fd - an))
            bound = REL * float(np.linalg.norm(an)) + ABS
            assert err <= bound, (
                f"vehicle {i + 1}: d/dt {f} vs {df} at t = {t0}: |fd - analytic| = {err:.3e} > {bound:.3e} "
                f"(fd = {fd}, analytic = {an})"
            )
            worst[f"{f}->{df}"] = max(worst.get(f"{f}->{df}", 0.0), err / bound)
    return worst


def near_zero_raw(**controller):
    c45 = math.cos(0.4)
    s45 = math.sin(0.4)
    vehicles = [
        {"position_m": [0.0, 0.0, 0.0], "velocity_mps": [0.01, -0.02, 0.005], "quaternion_wxyz": [c45, s45, 0.0, 0.0],
         "omega_radps": [0.3, -0.2, 0.1]},
        {"position_m": [0.012, -0.006, 0.004], "velocity_mps": [0.0, 0.0, 0.0], "quaternion_wxyz": [c45, 0.0, s45, 0.0],
         "omega_radps": [-0.1, 0.4, 0.0]},
        {"position_m": [3.0, 1.0, -0.5], "velocity_mps": [0.0, 0.5, 0.0], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]},
    ]  # fmt: skip
    return small_raw(vehicles, [[1, 2], [2, 3]], **controller)
