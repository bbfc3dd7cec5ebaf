"""Minimum-separation guard: a control barrier function (CBF) on relative position, acting on the
desired thrust vector ``T_d`` (the consensus outer loop's output) before the inner loop.

Opt-in (``[separation]``, docs/separation.md; docs/decisions.md D60-D62); outside the paper's law.

Each vehicle is a double integrator in the outer loop: ``ẍ_i = g e3 + T_d/m`` (world), i.e. the
commanded acceleration in vehicle i's body frame is ``a = T_d/m - g up_body``. For every other
vehicle ``j`` (all-to-all, independent of the control graph) with relative position ``p`` (its
possible position: the centre of a ball of radius ``ρ``), relative velocity ``v``, ``r = ‖p‖``,
``n = p/r``, the gap and closing speed are::

    gap = r - D - ρ            c = -n·v + ρ̇

and the barrier (the braking distance, with the time ``τ`` to turn the thrust and the worst
relative acceleration ``A_R`` while it turns, then braking at ``A``)::

    h = gap - c τ - A_R τ²/2 - (c + A_R τ)⁺² / (2 A)

``h ≥ 0`` is the guaranteed set (docs/separation.md derives it). The filter keeps
``ḣ ≥ -γ h``, linear in the vehicle's acceleration: with ``β = τ + (c + A_R τ)⁺/A``::

    n·a_rel ≥ R = (c - γ h)/β - ‖v_t‖²/r + ρ̈         (a_rel = a_j - a_i)

A cooperating neighbour (fresh data, running the same filter) takes half: ``n·a_i ≤ -R/2``;
a stale one (a ball around its last report, which may not be filtering) none: ``n·a_i ≤ -R``.
All constraints and the bound ``‖a‖ ≤ a_cap`` (so that ``m(g - a_cap) ≤ ‖T_d‖ ≤ m(g + a_cap)``)
are solved as the projection of the nominal ``a`` onto their intersection (exactly: KKT over the
active sets of ≤ 3 half-spaces, the ball by tangent cuts, Dykstra's alternating projections as the
fallback; pure floats, no solver).
When the nominal command satisfies every constraint it passes unchanged: far from everyone the
law is the paper's.

The speed envelope (opt-in, ``speed_limit_mps``; D145): with the own velocity ``v`` (body frame)
the barrier ``h_v = V² - ‖v‖²`` gives one more half-space, ``v̂·a ≤ γ_v (V² - ‖v‖²) / (2 ‖v‖)``,
so the commanded motion never leaves ``‖v‖ ≤ V``. It has priority: when the pairs' constraints
cannot all be met within it (a stale ball that grows faster than ``V`` has swallowed the vehicle)
the command is the least violation of the pairs projected into the envelope, counted infeasible.

Pure: no clock, no I/O. Frames: every vector is in vehicle i's FRD body frame (a rotation
preserves the projection, so no heading is needed).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from rdv_mav.geometry import Vec3


class SafetyNeighbour(NamedTuple):
    """What vehicle ``i`` knows about another vehicle ``j`` for the guard (any vehicle, not just
    graph neighbours).

    Attributes:
        vehicle_id: j's 1-based id.
        x_rel_body: centre of j's possible position relative to i, m, i's body frame.
        v_rel_body: velocity of that centre relative to i, m/s, i's body frame.
        radius_m: ``ρ``, radius of the ball j may be anywhere in (0: exact).
        radius_rate_mps: ``ρ̇``, m/s.
        radius_accel_mps2: ``ρ̈``, m/s².
        cooperative: j runs the same filter on fresh data (the pair's braking is shared).
    """

    vehicle_id: int
    x_rel_body: Vec3
    v_rel_body: Vec3
    radius_m: float = 0.0
    radius_rate_mps: float = 0.0
    radius_accel_mps2: float = 0.0
    cooperative: bool = True


class SeparationParams(NamedTuple):
    """The guard's design values (``[separation]``, docs/config.md).

    Attributes:
        min_distance_m: ``D``, between the positions the vehicles report.
        brake_accel_mps2: ``a_b``, each vehicle's share of the braking (cooperative ``A = 2 a_b``).
        max_accel_mps2: ``a_cap``, bound on the filtered commanded acceleration, < g.
        turn_accel_mps2: ``a_t``, the worst acceleration of one vehicle while its thrust turns
            (``A_R = 2 a_t`` cooperative, ``a_t`` against a stale ball whose growth holds the other's).
        turn_time_s: ``τ``, the time to turn the thrust (π / max body rate plus latency).
        gamma_per_s: ``γ`` of ``ḣ ≥ -γ h``.
        mass_kg, gravity_mps2: the vehicle model of the outer loop.
        speed_limit_mps: ``V``, the own speed the filtered command keeps (the envelope's maximum
            speed less a margin, D145); ``inf`` (the default) leaves the speed alone.
        speed_gamma_per_s: ``γ_v`` of the speed barrier ``ḣ_v ≥ -γ_v h_v``.
    """

    min_distance_m: float
    brake_accel_mps2: float
    max_accel_mps2: float
    turn_accel_mps2: float
    turn_time_s: float
    gamma_per_s: float
    mass_kg: float
    gravity_mps2: float
    speed_limit_mps: float = math.inf
    speed_gamma_per_s: float = 2.0


class FilterResult(NamedTuple):
    """``T_d`` after the guard (body frame, N) and how it got there."""

    T_d: Vec3
    active: bool  # the nominal command violated a constraint and was changed
    constraints: int  # constraints that bound the command (nominal violated them)
    feasible: bool  # the projection satisfies every constraint (to 1e-6 m/s²)
    min_h_m: float  # the smallest barrier value over the pairs (inf without any)
    speed_limited: bool = False  # the command left the speed envelope and was held in it (D145)


def pair_barrier(p: SeparationParams, x: Vec3, v: Vec3, rho: float, rho_dot: float, rho_ddot: float,
                 cooperative: bool) -> tuple[float, Vec3, float]:  # fmt: skip
    """``(h, n, R)`` for one pair: the barrier value (m), the unit vector from i towards j and the
    required relative acceleration along it (module docstring)."""
    x0, x1, x2 = x
    r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if r < 1e-9:
        return -math.inf, (1.0, 0.0, 0.0), math.inf
    n0, n1, n2 = x0 / r, x1 / r, x2 / r
    nv = n0 * v[0] + n1 * v[1] + n2 * v[2]
    vt2 = max(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] - nv * nv, 0.0)
    c = -nv + rho_dot
    A = (2.0 if cooperative else 1.0) * p.brake_accel_mps2
    AR = (2.0 if cooperative else 1.0) * p.turn_accel_mps2
    tau = p.turn_time_s
    cp = max(c + AR * tau, 0.0)
    h = r - p.min_distance_m - rho - c * tau - 0.5 * AR * tau * tau - cp * cp / (2.0 * A)
    beta = tau + cp / A
    R = (c - p.gamma_per_s * h) / beta - vt2 / r + rho_ddot
    return h, (n0, n1, n2), R


def barrier_value(p: SeparationParams, x: Vec3, v: Vec3, cooperative: bool = True) -> float:
    """``h`` (m) of one pair with exact data: ``≥ 0`` inside the guaranteed set."""
    return pair_barrier(p, x, v, 0.0, 0.0, 0.0, cooperative)[0]


def stale_ball(age_s: float, max_speed_mps: float, max_accel_mps2: float) -> tuple[float, float, float]:
    """``(ρ, ρ̇, ρ̈)`` of the ball a vehicle heard ``age_s`` ago may be anywhere in, around its last
    reported position: ``ρ = v_max age + a_max age²/2``. It only grows: a stale vehicle is never
    dropped from the guard, however old (docs/separation.md)."""
    a = max(age_s, 0.0)
    return max_speed_mps * a + 0.5 * max_accel_mps2 * a * a, max_speed_mps + max_accel_mps2 * a, max_accel_mps2


_ITERATIONS = 200
_TOL = 1e-6


def speed_halfspace(p: SeparationParams, v_own_body: Vec3 | None) -> tuple[float, float, float, float] | None:
    """The speed envelope's half-space ``v̂·a ≤ γ_v (V² - ‖v‖²) / (2 ‖v‖)`` (``ḣ_v ≥ -γ_v h_v`` for
    ``h_v = V² - ‖v‖²``, ``ḣ_v = -2 v·a``), or None (no limit, no velocity, or at rest)."""
    V = p.speed_limit_mps
    if v_own_body is None or not math.isfinite(V):
        return None
    v0, v1, v2 = v_own_body
    s = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if s < 1e-9:
        return None
    return (v0 / s, v1 / s, v2 / s, p.speed_gamma_per_s * (V * V - s * s) / (2.0 * s))


def filter_thrust(p: SeparationParams, T_d: Vec3, up_body: Vec3, others: tuple[SafetyNeighbour, ...],
                  v_own_body: Vec3 | None = None) -> FilterResult:  # fmt: skip
    """The guard: ``T_d`` (N, body frame) projected so that every pair keeps ``ḣ ≥ -γ h`` and, with
    ``p.speed_limit_mps`` and ``v_own_body`` (the own velocity, m/s, body frame), the own speed
    stays within the envelope (module docstring)."""
    m, g = p.mass_kg, p.gravity_mps2
    ux, uy, uz = up_body
    a0 = (T_d[0] / m - g * ux, T_d[1] / m - g * uy, T_d[2] / m - g * uz)
    cap = p.max_accel_mps2
    halfspaces: list[tuple[float, float, float, float]] = []  # n·a <= b, every pair's
    min_h = math.inf
    active = 0
    for o in others:
        h, n, R = pair_barrier(p, o.x_rel_body, o.v_rel_body, o.radius_m, o.radius_rate_mps, o.radius_accel_mps2,
                               o.cooperative)  # fmt: skip
        if h < min_h:
            min_h = h
        b = -(0.5 * R if o.cooperative else R)
        if n[0] * a0[0] + n[1] * a0[1] + n[2] * a0[2] > b:
            active += 1
        # every pair's constraint, not only the violated ones, bounds the projection; one with
        # b >= a_cap is implied by the bound ‖a‖ <= a_cap and left out
        if b < cap:
            halfspaces.append((n[0], n[1], n[2], b))
    sp = speed_halfspace(p, v_own_body)
    if sp is not None and sp[3] >= cap:
        sp = None  # implied by ‖a‖ <= a_cap
    if not active:
        if sp is None or _dot(sp, a0) <= sp[3]:
            return FilterResult(T_d, False, 0, True, min_h)
        a = _project(a0, halfspaces + [sp], cap)
        return _result(p, a, halfspaces + [sp], sp, 1, min_h, up_body)
    a = _project(a0, halfspaces, cap)
    if sp is None or _dot(sp, a) <= sp[3]:
        return _result(p, a, halfspaces, None, active, min_h, up_body)
    # the pairs' projection leaves the envelope: the envelope is one more constraint, and it has
    # priority (D145): if no command meets them all, the least violation projected into it
    hs = halfspaces + [sp]
    a = _project(a0, hs, cap)
    if _dot(sp, a) > sp[3] + _TOL:
        a = _project(a, [sp], cap)
    return _result(p, a, hs, sp, active + 1, min_h, up_body)


def _dot(h: tuple[float, float, float, float], a: Vec3) -> float:
    return h[0] * a[0] + h[1] * a[1] + h[2] * a[2]


def _result(p: SeparationParams, a: Vec3, halfspaces: list[tuple[float, float, float, float]],
            sp: tuple[float, float, float, float] | None, active: int, min_h: float, up_body: Vec3) -> FilterResult:  # fmt: skip
    """The filter's answer for the acceleration ``a``: ``T_d`` and its feasibility; ``sp``: the
    speed envelope's half-space when it was a constraint (the command without it left it)."""
    m, g = p.mass_kg, p.gravity_mps2
    worst = max((_dot(h, a) - h[3] for h in halfspaces), default=0.0)
    feasible = worst <= _TOL and a[0] * a[0] + a[1] * a[1] + a[2] * a[2] <= p.max_accel_mps2**2 * (1 + 1e-9) + _TOL
    T = (m * (a[0] + g * up_body[0]), m * (a[1] + g * up_body[1]), m * (a[2] + g * up_body[2]))
    return FilterResult(T, True, active, feasible, min_h, sp is not None)


def _project(a0: Vec3, halfspaces: list[tuple[float, float, float, float]], cap: float) -> Vec3:
    """Exact projection of ``a0`` onto ``{n_k·a ≤ b_k}`` (KKT over active sets of at most 3
    constraints: in 3-D the optimum has at most 3 linearly independent active ones), with the ball
    ``‖a‖ ≤ cap`` as tangent cuts (each a half-space ``â·a ≤ cap``, 30 rounds at most; a projection
    onto the larger cut set that lies in the ball is the projection onto the ball's set); Dykstra's
    algorithm when no active set satisfies the KKT conditions (an empty or degenerate set)."""
    hs = list(halfspaces)
    a = None
    for _ in range(30):
        a = _polyhedron_projection(a0, hs)
        if a is None:
            return _dykstra(a0, halfspaces, cap)
        na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        if na <= cap * (1.0 + 1e-7):
            return a
        hs.append((a[0] / na, a[1] / na, a[2] / na, cap))
    return _dykstra(a0, halfspaces, cap)


def _polyhedron_projection(a0: Vec3, hs: list[tuple[float, float, float, float]]) -> Vec3 | None:
    """``argmin ‖a - a0‖`` over ``{n_k·a ≤ b_k}``, or None (no active set of ≤ 3 passes the KKT test)."""
    m = len(hs)
    x0, x1, x2 = a0
    viol = [h[0] * x0 + h[1] * x1 + h[2] * x2 - h[3] for h in hs]
    if all(v <= 0.0 for v in viol):
        return a0
    best = None
    best_d = math.inf
    tol = 1e-9
    for size in (1, 2, 3):
        for A in _subsets(m, size):
            # a = a0 - N_A^T λ with (N_A N_A^T) λ = N_A a0 - b_A, λ >= 0
            G = [[hs[i][0] * hs[j][0] + hs[i][1] * hs[j][1] + hs[i][2] * hs[j][2] for j in A] for i in A]
            r = [viol[i] for i in A]
            lam = _solve(G, r)
            if lam is None or min(lam) < -tol:
                continue
            a = [x0, x1, x2]
            for li, i in zip(lam, A):
                a[0] -= li * hs[i][0]
                a[1] -= li * hs[i][1]
                a[2] -= li * hs[i][2]
            if any(h[0] * a[0] + h[1] * a[1] + h[2] * a[2] - h[3] > 1e-9 for h in hs):
                continue
            d = (a[0] - x0) ** 2 + (a[1] - x1) ** 2 + (a[2] - x2) ** 2
            if d < best_d:
                best, best_d = (a[0], a[1], a[2]), d
        if best is not None:
            return best  # KKT point: the unique optimum (a smaller active set found it first)
    return None


def _subsets(m: int, size: int):
    if size == 1:
        return ((i,) for i in range(m))
    if size == 2:
        return ((i, j) for i in range(m) for j in range(i + 1, m))
    return ((i, j, k) for i in range(m) for j in range(i + 1, m) for k in range(j + 1, m))


def _solve(G: list[list[float]], r: list[float]) -> list[float] | None:
    """``G λ = r`` for a 1x1, 2x2 or 3x3 Gram matrix (None when singular)."""
    n = len(G)
    if n == 1:
        return None if G[0][0] < 1e-12 else [r[0] / G[0][0]]
    if n == 2:
        det = G[0][0] * G[1][1] - G[0][1] * G[1][0]
        if abs(det) < 1e-10:
            return None
        return [(r[0] * G[1][1] - G[0][1] * r[1]) / det, (G[0][0] * r[1] - G[1][0] * r[0]) / det]
    (a, b, c), (d, e, f), (g, h, i) = G
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if abs(det) < 1e-10:
        return None
    x, y, z = r
    return [
        (x * (e * i - f * h) - b * (y * i - f * z) + c * (y * h - e * z)) / det,
        (a * (y * i - f * z) - x * (d * i - f * g) + c * (d * z - y * g)) / det,
        (a * (e * z - y * h) - b * (d * z - y * g) + x * (d * h - e * g)) / det,
    ]


def _dykstra(a0: Vec3, halfspaces: list[tuple[float, float, float, float]], cap: float) -> Vec3:
    """Projection of ``a0`` onto ``{n_k·a ≤ b_k} ∩ {‖a‖ ≤ cap}`` by Dykstra's algorithm (converges,
    slowly, to the projection when the set is not empty; otherwise ends near a least-violation
    point): the fallback of :func:`_project`."""
    sets = len(halfspaces) + 1
    corr = [[0.0, 0.0, 0.0] for _ in range(sets)]
    x0, x1, x2 = a0
    for _ in range(_ITERATIONS):
        moved = 0.0
        for k in range(sets):
            ck = corr[k]
            y0, y1, y2 = x0 + ck[0], x1 + ck[1], x2 + ck[2]
            if k < sets - 1:
                n0, n1, n2, b = halfspaces[k]
                s = n0 * y0 + n1 * y1 + n2 * y2 - b
                if s > 0.0:
                    z0, z1, z2 = y0 - s * n0, y1 - s * n1, y2 - s * n2
                else:
                    z0, z1, z2 = y0, y1, y2
            else:
                ny = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
                f = cap / ny if ny > cap else 1.0
                z0, z1, z2 = y0 * f, y1 * f, y2 * f
            ck[0], ck[1], ck[2] = y0 - z0, y1 - z1, y2 - z2
            moved = max(moved, abs(z0 - x0) + abs(z1 - x1) + abs(z2 - x2))
            x0, x1, x2 = z0, z1, z2
        if moved < 1e-10:
            break
    return (x0, x1, x2)
