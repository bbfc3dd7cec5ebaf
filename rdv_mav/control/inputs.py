"""The controller's input and output types (immutable NamedTuples: cheap to build per tick).

:class:`LocalInput` holds exactly the *locally distributed* quantities of the paper's
Definition 3 (plus the up direction the paper assumes available): everything is relative and
expressed in the body frame of the vehicle that runs the controller. No absolute position,
velocity or attitude can enter the controller through it, with one labelled exception
(``v_own_body``, used only by the opt-in drift-removal term).
"""

from __future__ import annotations

from typing import NamedTuple

from rdv_mav.geometry import Mat3, Vec3


class NeighbourInput(NamedTuple):
    """What vehicle ``i`` knows about neighbour ``j`` at the control instant.

    Attributes:
        vehicle_id: the neighbour's id (1-based index in the scenario), used to look up ``a_ij``.
        x_rel_body: ``R_i^T (x_j - x_i)``, m, in i's FRD body frame.
        v_rel_body: ``R_i^T (v_j - v_i)``, m/s, in i's FRD body frame.
        R_rel: ``R_ij = R_i^T R_j`` (row-major), maps j's body coordinates into i's.
        omega_body: ``ω_j``, rad/s, in **j's** body frame (Remark 1: recoverable from relative rates).
        u: ``u_j``, N, the neighbour's thrust magnitude.
        u_dot: ``u̇_j``, N/s.
        fade: multiplier in [0, 1] on ``a_ij`` (1 = fresh data; the bridge fades stale neighbours).
    """

    vehicle_id: int
    x_rel_body: Vec3
    v_rel_body: Vec3
    R_rel: Mat3
    omega_body: Vec3
    u: float
    u_dot: float
    fade: float = 1.0


class LocalInput(NamedTuple):
    """Vehicle ``i``'s locally distributed measurements (Definition 3).

    Attributes:
        up_body: unit "up" direction ``R_i^T w`` with ``w = -e3`` (NED), in i's body frame.
            From the attitude estimate, not the accelerometer (docs/decisions.md).
        omega_body: ``ω_i``, rad/s, own body rate (gyro).
        neighbours: one entry per neighbour in the sensing graph.
        v_own_body: ABSOLUTE own velocity ``R_i^T v_i`` (m/s). Leaves the paper's relative-only
            setting; read only when the drift-removal term is enabled, otherwise ``None``.
        R_own: ABSOLUTE own attitude (body->shared NED, row-major): the heading reference a
            formation needs to rotate its NED offsets into the body frame (rdv_mav/control/formation.py);
            ``None`` unless formation offsets are configured.
        others: every other vehicle (all-to-all, not the graph) for the separation guard
            (rdv_mav/control/separation.py); empty unless ``[separation]`` is enabled.
    """

    up_body: Vec3
    omega_body: Vec3
    neighbours: tuple[NeighbourInput, ...]
    v_own_body: Vec3 | None = None
    R_own: Mat3 | None = None
    others: tuple = ()  # tuple[SafetyNeighbour, ...]


class RCOutput(NamedTuple):
    """Everything the RC composition (eq. 5) computes for one vehicle, all in its body frame.

    Inertial derivatives are expressed in body coordinates (``T_d_dot = R_i^T Ṫ_d``), except
    ``omega_ref_dot`` which is the time derivative of the body-frame vector ``ω_ref``.
    """

    u: float  # N, ‖T_d‖
    u_dot: float  # N/s
    tau: Vec3  # N·m, eq. 5
    T_d: Vec3  # N, R_i^T T_d
    T_d_dot: Vec3  # N/s, R_i^T Ṫ_d
    T_d_ddot: Vec3  # N/s², R_i^T T̈_d
    q_tilde: Vec3  # R_i^T q_ref, q_ref = -T_d/‖T_d‖ (sign erratum, docs/decisions.md)
    q_ref_dot: Vec3  # R_i^T q̇_ref, 1/s
    q_ref_ddot: Vec3  # R_i^T q̈_ref, 1/s²
    omega_ref: Vec3  # rad/s
    omega_ref_dot: Vec3  # rad/s², d/dt of the body-frame ω_ref
    omega_tilde: Vec3  # rad/s, ω - ω_ref


class RateCommand(NamedTuple):
    """Rate-mode setpoint: body rates (FRD, rad/s) and collective thrust normalised to [0, 1]."""

    omega_cmd: Vec3
    thrust_normalised: float
    thrust_saturated: bool
