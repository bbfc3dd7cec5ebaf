"""Online hover-thrust estimate: what normalised thrust really holds the vehicle up (D45).

The paper's law is relative-only, so an error in the force -> normalised-thrust map is a constant
vertical force on every vehicle (docs/autopilot-facts.md §1.5). PX4 publishes no hover estimate
over MAVLink and never writes MPC_THR_HOVER (§2.18); ArduPilot's learned MOT_THST_HOVER is only a
seed (§3.12). So the bridge fits it itself, from the accelerometer.

Model, body frame FRD. The accelerometer (HIGHRES_IMU ``zacc``) measures specific force: thrust
along -z plus drag, no gravity. With the setpoint ``x`` (0..1) and the autopilot's thrust map
linear (THR_MDL_FAC / MOT_THST_EXPO right), ``T = m g x / h`` where ``h`` is the true hover
fraction; linear drag ``-k v`` adds ``-k v_bz`` along body z, so

    y = -a_z,body = (g / h) x + (k / m) v_bz = θ1 x + θ2 v_bz,   v_bz = (R^T v_ned)_z.

At hover, level and still, ``a_z,body = -g`` and ``h = x``. Drag has to be in the model: in a
steady climb the accelerometer reads exactly -g again (thrust minus drag = m g), so a thrust-only
fit learns ``h = x`` there and the climb never stops. And a steady climb alone cannot tell the
two apart (one equation, two unknowns): what separates them is a change of speed, e.g. the start
from rest. So θ is a Kalman filter state, θ1 a random walk (the hover drifts with the battery)
and θ2 nearly constant (drag is a property of the airframe), so what a transient taught about
the drag is kept when the motion is steady again; a forgetting fit would lose it.

Time constant: with the measurement noise as a density ``accel_noise_density`` ((m/s^2)^2 s) and
θ1's random walk ``q1 = r / (tau_s^2 h0^2)``, the filter follows a hover change near ``h0`` with
time constant ``tau_s``, whatever the IMU rate. The first samples move it much faster (the seed is
uncertain, ``P0``). Samples are skipped when tilted more than ``max_tilt_deg`` (the rate loop's
transients and the body-z drag of horizontal flight are least like the model there), when ``x``
is below ``min_thrust`` or at 1 (saturated: the force is not ``x`` any more), when anything is
not finite or implausible, when the specific force changes faster than ``max_jerk_mps3``
between two samples (the motors in a transient, e.g. spinning up after a release: the thrust is
not yet what ``x`` says; a noisy IMU needs a higher value), when the setpoint changes faster than ``max_thrust_rate_per_s`` (the motors lag
it: 20 ms of lag at 0.2 /s is 0.4 % of hover), or when the sample's own hover ``g x / y`` (drag removed) is more than
``max_jump`` from the estimate (the motors spinning up, an impact). The estimate moves at most
``max_rate_per_s`` and stays in ``[h_min, h_max]``, θ2 in ``[0, max_drag_per_s]``; never NaN.

I/O-free and per-sample cheap (plain floats), so the bridge calls :meth:`HoverEstimator.update`
for every HIGHRES_IMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class HoverOptions:
    tau_s: float = 10.0  # time constant of following a slow change of the hover, s
    accel_noise_density: float = 0.005  # r, (m/s^2)^2 s: 0.5 m/s^2 rms at 50 Hz
    drag_walk: float = 1e-4  # θ2's random walk, (1/s)^2 / s
    max_tilt_deg: float = 20.0  # samples tilted more are skipped
    min_thrust: float = 0.05  # normalised: below this the thrust map is least linear (and the vehicle falling)
    h_min: float = 0.1  # the estimate stays in [h_min, h_max]
    h_max: float = 0.9
    max_drag_per_s: float = 5.0  # k/m bound, 1/s
    max_specific_force_mps2: float = 60.0  # |a| beyond this is garbage, not flight
    max_jump: float = 0.15  # a sample whose own hover is this far (relative) from the estimate is skipped
    max_jerk_mps3: float = 20.0  # specific force changing faster: motors in a transient, skipped (raise for a noisy IMU)
    max_thrust_rate_per_s: float = 0.2  # the setpoint changing faster than this: the motors lag it, skipped
    max_rate_per_s: float = 0.5  # the estimate moves at most this much (hover fraction) per second
    nominal_dt_s: float = 0.02  # the first sample's interval (no previous one to measure it from)


class HoverEstimator:
    """Fit of the true hover fraction ``h`` (see the module docstring), seeded at ``h0`` (the
    advertised MPC_THR_HOVER / MOT_THST_HOVER, or m g / max_thrust_N)."""

    def __init__(self, h0: float, gravity_mps2: float, opts: HoverOptions = HoverOptions()) -> None:
        if not (isinstance(h0, (int, float)) and math.isfinite(h0) and opts.h_min <= h0 <= opts.h_max):
            raise ValueError(f"hover seed {h0!r} outside [{opts.h_min}, {opts.h_max}]")
        self.g = gravity_mps2
        self.o = opts
        self._cos_max = math.cos(math.radians(opts.max_tilt_deg))
        self._th1_lo, self._th1_hi = gravity_mps2 / opts.h_max, gravity_mps2 / opts.h_min
        self.th1 = gravity_mps2 / h0  # m/s^2 per unit of normalised thrust
        self.th2 = 0.0  # k/m, 1/s
        self._h_out = float(h0)
        self._q1 = opts.accel_noise_density / (opts.tau_s * opts.tau_s * h0 * h0)
        # seed covariance: θ1 to ~20 % (hover 0.5 -> 0.4..0.6), θ2 to 2 /s; also the cap
        self._p0 = ((0.2 * self.th1) ** 2, 4.0)
        self.p11, self.p12, self.p22 = self._p0[0], 0.0, self._p0[1]
        self._t_last: float | None = None
        self.accepted = 0
        self.rejected_tilt = 0
        self.rejected_thrust = 0
        self.rejected_bad = 0
        self.rejected_jump = 0
        self.rejected_transient = 0
        self._last: tuple[float, float, float] | None = None  # (t, y, x) of the last finite sample

    @property
    def hover(self) -> float:
        """The published estimate of the true hover fraction (always finite, in [h_min, h_max]),
        at most ``max_rate_per_s`` behind the filter's."""
        return self._h_out

    @property
    def drag_per_s(self) -> float:
        """The filter's k/m (1/s), in [0, max_drag_per_s]."""
        return self.th2

    def update(self, t_s: float, accel_body: tuple[float, float, float], q_wxyz: tuple[float, float, float, float],
               v_ned: tuple[float, float, float], x: float) -> bool:  # fmt: skip
        """One accelerometer sample: ``t_s`` its time (s, any monotonic clock: only differences
        are used), ``accel_body`` specific force FRD (m/s^2), ``q_wxyz`` attitude FRD -> NED,
        ``v_ned`` velocity (m/s), ``x`` the normalised thrust commanded when it was measured.
        Returns whether the sample was used."""
        try:
            az = float(accel_body[2])
            w, qx, qy, qz = (float(c) for c in q_wxyz)
            vn, ve, vd = (float(c) for c in v_ned)
            x = float(x)
            t_s = float(t_s)
        except (TypeError, ValueError, IndexError):
            self.rejected_bad += 1
            return False
        if not all(map(math.isfinite, (az, w, qx, qy, qz, vn, ve, vd, x, t_s))) or abs(az) > self.o.max_specific_force_mps2:
            self.rejected_bad += 1
            return False
        nq = w * w + qx * qx + qy * qy + qz * qz
        if not 0.9 < nq < 1.1:
            self.rejected_bad += 1
            return False
        # third column of R_ned_from_frd (the body z axis in NED), normalised by |q|^2
        r13, r23, r33 = 2.0 * (qx * qz + w * qy) / nq, 2.0 * (qy * qz - w * qx) / nq, 1.0 - 2.0 * (qx * qx + qy * qy) / nq
        if r33 < self._cos_max:
            self.rejected_tilt += 1
            return False
        if not self.o.min_thrust <= x < 1.0:
            self.rejected_thrust += 1
            return False
        y = -az
        last, self._last = self._last, (t_s, y, x)
        gap = 0.0 if last is None else t_s - last[0]
        if last is None or not 0.0 < gap <= 0.1 or abs(y - last[1]) > self.o.max_jerk_mps3 * gap \
                or abs(x - last[2]) > self.o.max_thrust_rate_per_s * gap:  # fmt: skip
            self.rejected_transient += 1  # no steady pair yet, the motors spinning up, or the setpoint moving
            return False
        vb = r13 * vn + r23 * ve + r33 * vd
        h = self.g / self.th1
        if not (y > 0.0 and abs(self.g * (x - self.th2 * vb * h / self.g) / y - h) <= self.o.max_jump * h):
            self.rejected_jump += 1  # the sample's own hover (drag removed) is far from the estimate
            return False
        dt = self.o.nominal_dt_s if self._t_last is None else t_s - self._t_last
        self._t_last = t_s
        dt = min(max(dt, 1e-4), 0.1)  # a gap neither inflates P nor frees the rate limit at once
        # predict: random walk
        p11 = self.p11 + self._q1 * dt
        p12 = self.p12
        p22 = self.p22 + self.o.drag_walk * dt
        # update with H = (x, vb), R = r / dt
        ph1 = p11 * x + p12 * vb
        ph2 = p12 * x + p22 * vb
        s = x * ph1 + vb * ph2 + self.o.accel_noise_density / dt
        k1, k2 = ph1 / s, ph2 / s
        e = y - self.th1 * x - self.th2 * vb
        th1 = self.th1 + k1 * e
        th2 = self.th2 + k2 * e
        p11 -= k1 * ph1
        p12 -= k1 * ph2
        p22 -= k2 * ph2
        # capped at the seed (a long gated stretch cannot wind P up), kept positive definite
        p11 = min(max(p11, 1e-12), self._p0[0])
        p22 = min(max(p22, 1e-12), self._p0[1])
        lim = 0.999 * math.sqrt(p11 * p22)
        p12 = min(max(p12, -lim), lim)
        if not all(map(math.isfinite, (th1, th2, p11, p12, p22))):
            self.rejected_bad += 1
            return False
        self.th1 = min(max(th1, self._th1_lo), self._th1_hi)
        self.th2 = min(max(th2, 0.0), self.o.max_drag_per_s)
        self.p11, self.p12, self.p22 = p11, p12, p22
        # the published estimate slews toward the filter's (the filter itself is not held back: a
        # held-back state with a shrunk covariance would never catch up)
        step = self.o.max_rate_per_s * dt
        self._h_out = min(max(self.g / self.th1, self._h_out - step), self._h_out + step)
        self.accepted += 1
        return True

    def report(self) -> dict:
        return {"hover": self.hover, "drag_per_s": self.th2, "accepted": self.accepted,
                "rejected_tilt": self.rejected_tilt, "rejected_thrust": self.rejected_thrust,
                "rejected_bad": self.rejected_bad, "rejected_jump": self.rejected_jump,
                "rejected_transient": self.rejected_transient}  # fmt: skip
