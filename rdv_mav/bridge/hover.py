"""Online hover-thrust estimate: what normalised thrust really holds the vehicle up (D33e).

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
fit would learn ``h = x`` there and the climb would never stop.

``θ = (θ1, θ2)`` is fitted by exponentially weighted recursive least squares, forgetting time
constant ``tau_s`` (a sample's weight falls by e over ``tau_s`` of accepted samples), covariance
capped at its seed value so that an unexcited direction (θ2 while hovering still) cannot wind
up. Samples are skipped when tilted more than ``max_tilt_deg`` (the rate loop's transients and
the body-z drag of horizontal flight are what is least like the model there), when ``x`` is
below ``min_thrust`` or at 1 (saturated: the force is not ``x`` any more), or when anything is
not finite or implausible. θ1 is held to the hover range ``[h_min, h_max]`` and θ2 to
``[0, max_drag_per_s]``; the estimate is never NaN.

I/O-free and per-sample cheap (plain floats), so the bridge calls :meth:`HoverEstimator.update`
for every HIGHRES_IMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class HoverOptions:
    tau_s: float = 2.0  # forgetting time constant of the fit, s
    max_tilt_deg: float = 20.0  # samples tilted more are skipped
    min_thrust: float = 0.05  # normalised: below this the thrust map is least linear (and the vehicle falling)
    h_min: float = 0.1  # the estimate stays in [h_min, h_max]
    h_max: float = 0.9
    max_drag_per_s: float = 5.0  # k/m bound, 1/s
    max_specific_force_mps2: float = 60.0  # |a| beyond this is garbage, not flight


class HoverEstimator:
    """Fit of the true hover fraction ``h`` (see the module docstring), seeded at ``h0`` (the
    advertised MPC_THR_HOVER / MOT_THST_HOVER, or m g / max_thrust_N)."""

    def __init__(self, h0: float, gravity_mps2: float, opts: HoverOptions = HoverOptions()) -> None:
        if not (math.isfinite(h0) and opts.h_min <= h0 <= opts.h_max):
            raise ValueError(f"hover seed {h0!r} outside [{opts.h_min}, {opts.h_max}]")
        self.g = gravity_mps2
        self.o = opts
        self._cos_max = math.cos(math.radians(opts.max_tilt_deg))
        self._th1_lo, self._th1_hi = gravity_mps2 / opts.h_max, gravity_mps2 / opts.h_min
        self.th1 = gravity_mps2 / h0  # m/s^2 per unit of normalised thrust
        self.th2 = 0.0  # k/m, 1/s
        # seed covariance: θ1 to ~20 % (hover 0.5 -> 0.4..0.6), θ2 to ~1 /s; also the cap
        self._p0 = ((0.2 * self.th1) ** 2, 1.0)
        self.p11, self.p12, self.p22 = self._p0[0], 0.0, self._p0[1]
        self._t_last: float | None = None
        self.accepted = 0
        self.rejected_tilt = 0
        self.rejected_thrust = 0
        self.rejected_bad = 0

    @property
    def hover(self) -> float:
        """The current estimate of the true hover fraction (always finite, in [h_min, h_max])."""
        return self.g / self.th1

    @property
    def drag_per_s(self) -> float:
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
        dt = 0.0 if self._t_last is None else t_s - self._t_last
        self._t_last = t_s
        dt = min(max(dt, 0.0), self.o.tau_s)  # a gap does not forget everything at once
        lam = math.exp(-dt / self.o.tau_s)
        y = -az
        vb = r13 * vn + r23 * ve + r33 * vd
        # RLS with forgetting: P <- P / lam, K = P h / (1 + h' P h), θ += K (y - h'θ), P -= K h' P
        il = 1.0 / lam
        p11, p12, p22 = self.p11 * il, self.p12 * il, self.p22 * il
        ph1 = p11 * x + p12 * vb
        ph2 = p12 * x + p22 * vb
        s = 1.0 + x * ph1 + vb * ph2  # unit measurement noise: P is relative to it
        k1, k2 = ph1 / s, ph2 / s
        e = y - self.th1 * x - self.th2 * vb
        th1 = self.th1 + k1 * e
        th2 = self.th2 + k2 * e
        p11 -= k1 * ph1
        p12 -= k1 * ph2
        p22 -= k2 * ph2
        # cap the covariance at the seed (no wind-up of an unexcited direction), keep it positive
        p11 = min(max(p11, 1e-12), self._p0[0])
        p22 = min(max(p22, 1e-12), self._p0[1])
        lim = math.sqrt(p11 * p22)
        p12 = min(max(p12, -lim), lim)
        if not all(map(math.isfinite, (th1, th2, p11, p12, p22))):
            self.rejected_bad += 1
            return False
        self.th1 = min(max(th1, self._th1_lo), self._th1_hi)
        self.th2 = min(max(th2, 0.0), self.o.max_drag_per_s)
        self.p11, self.p12, self.p22 = p11, p12, p22
        self.accepted += 1
        return True

    def report(self) -> dict:
        return {"hover": self.hover, "drag_per_s": self.th2, "accepted": self.accepted,
                "rejected_tilt": self.rejected_tilt, "rejected_thrust": self.rejected_thrust,
                "rejected_bad": self.rejected_bad}  # fmt: skip
