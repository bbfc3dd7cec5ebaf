"""One simulated quadrotor: rigid body (shared with the in-process simulator), actuators, the
autopilot's inner rate loop and its HOLD/LAND position controller, sensors, ground contact.

Never imports :mod:`rdv_mav.control`: the SITL is the vehicle, not the product's controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rdv_mav.config.scenario import Scenario, VehicleSpec
from rdv_mav.dynamics import DisturbanceModel, DisturbanceSample, RigidBody, RigidBodyParams, make_state
from rdv_mav.dynamics.rate_loop import rate_loop_torque
from rdv_mav.dynamics.rigid_body import fast_kernels
from rdv_mav.geometry import Mat3, Quat, Vec3, mat_t_vec, quat_mul, quat_to_rot
from sim.autopilot import Autopilot, FlightTask
from sim.config import SitlConfig
from sim.failures import Failures, QuadMixer

ZERO3: Vec3 = (0.0, 0.0, 0.0)
CLIMB_KP_PER_S = 2.0  # take-off: altitude error -> climb-rate command
CLIMB_KV_PER_S = 4.0  # take-off: climb-rate error -> vertical acceleration


@dataclass(slots=True)
class Setpoint:
    """The last valid offboard setpoint. ``kind``: "rate" (SET_ATTITUDE_TARGET) or "torque"
    (SET_ACTUATOR_CONTROL_TARGET group 0)."""

    kind: str
    rates: Vec3 = ZERO3  # rad/s, FRD
    torque: Vec3 = ZERO3  # N m, FRD
    thrust: float = 0.0  # normalised 0..1
    stamp_ms: int = -1  # time_boot_ms (rate) or time_usec // 1000 (torque) the sender put on it


@dataclass(slots=True)
class Sensors:
    q: Quat  # measured attitude (noisy)
    gyro: Vec3  # measured body rate (noise + bias)
    accel: Vec3  # specific force, FRD, m/s^2


class SimVehicle:
    def __init__(self, index: int, spec: VehicleSpec, scenario: Scenario, cfg: SitlConfig, dist: DisturbanceModel) -> None:
        self.index = index
        self.spec = spec
        self.cfg = cfg
        self.m = scenario.vehicle.mass_kg
        self.g = scenario.gravity_mps2
        self.J = scenario.vehicle.inertia_kgm2
        th = cfg.thrust
        self._curve = th.curve
        if th.exact_linear:
            self.max_thrust = scenario.vehicle.max_thrust_N  # bit-for-bit today's vehicle
        else:
            h = th.hover_of(index)  # None without hover_true: the fraction the vehicle's max thrust gives
            if h is None:
                h = self.m * self.g / scenario.vehicle.max_thrust_N
            self.max_thrust = self.m * self.g / (self._curve * h * h + (1.0 - self._curve) * h)  # T(hover_true) = m g
        self._drag = th.drag_N_per_mps if th.has_drag else None
        self.body = RigidBody(RigidBodyParams(self.m, self.J, self.g))
        self.dist = dist
        self.on_ground_start = cfg.start_on_ground[index]
        if self.on_ground_start:
            # on the ground, level, at rest, live from boot (take-off and landing: docs/sitl.md)
            p = spec.position_m
            self.state = make_state((p[0], p[1], cfg.ground_z_m), ZERO3, (1.0, 0.0, 0.0, 0.0), ZERO3)
        else:
            self.state = make_state(spec.position_m, spec.velocity_mps, spec.quaternion_wxyz, spec.omega_radps)
        self.home_z_m = self.state[2]  # NED z of home: take-off altitudes are relative to it
        self.frozen = not self.on_ground_start  # held at the scenario's initial state until released
        self.released_at: float | None = 0.0 if self.on_ground_start else None
        self.u_act = 0.0
        self.tau_act = ZERO3
        self.u_cmd = 0.0
        self.setpoint: Setpoint | None = None
        self.hold_target: Vec3 | None = None
        self.force_ext: Vec3 = ZERO3  # disturbance force of the last step (for the IMU)
        self.landed = self.on_ground_start
        self.crashed = False
        self.touchdowns: list[dict] = []
        self.nan_rejected = 0
        self._lag = 0.0  # motor lag blend factor for the current step length
        self._lag_h = -1.0
        # accelerometer noise: its own seeded stream (the paper's disturbance streams stay as
        # rdv-mav simulate draws them), redrawn every disturbance sample period
        self._acc_rng = np.random.default_rng([dist.seed, 0xACC, index])
        self._acc_k = -1
        self._acc_noise: Vec3 = ZERO3
        self.fail = Failures(cfg.fault_entries_of(index))  # injected failures (sim/failures.py)
        self._mixer: QuadMixer | None = None  # per-rotor allocation, once a motor is cut

    # --- sensors ---------------------------------------------------------------------------
    def disturbance(self, t_scn: float) -> DisturbanceSample:
        return self.dist.at_time(self.index, max(t_scn, 0.0))

    def sensors(self, t_scn: float) -> Sensors:
        s = self.state
        d = self.disturbance(t_scn)
        q = quat_mul((s[6], s[7], s[8], s[9]), d.attitude_noise)
        R = quat_to_rot((s[6], s[7], s[8], s[9]))
        if self.frozen or self.landed or self.crashed:
            f = mat_t_vec(R, (0.0, 0.0, -self.g))  # held still: the support's reaction
        else:
            fb = mat_t_vec(R, self.force_ext)
            im = 1.0 / self.m
            f = (fb[0] * im, fb[1] * im, (fb[2] - self.u_act) * im)  # specific force, body
        an = self.cfg.accel_noise_max_mps2
        if an > 0.0:
            k = int(max(t_scn, 0.0) / self.dist.params.sample_period_s + 1e-9)
            if k != self._acc_k:
                nd = self._acc_rng.standard_normal(3)
                nd *= an * float(np.cbrt(self._acc_rng.random())) / float(np.linalg.norm(nd))
                self._acc_noise = (float(nd[0]), float(nd[1]), float(nd[2]))
                self._acc_k = k
            f = (f[0] + self._acc_noise[0], f[1] + self._acc_noise[1], f[2] + self._acc_noise[2])
        if self.fail.accel_stuck is not None:
            f = self.fail.accel_stuck  # a stuck accelerometer reports its last value
        return Sensors(q, self.gyro(t_scn), f)

    def gyro(self, t_scn: float) -> Vec3:
        """The gyro the autopilot's rate loop and the telemetry read (stuck: frozen, for both)."""
        if self.fail.gyro_stuck is not None:
            return self.fail.gyro_stuck
        s = self.state
        rn = self.disturbance(t_scn).rate_noise_radps
        return (s[10] + rn[0], s[11] + rn[1], s[12] + rn[2])

    # --- actuators -------------------------------------------------------------------------------
    def thrust_N(self, x: float) -> float:
        """Force (N) for the normalised thrust setpoint ``x``: ``T_max (c x^2 + (1 - c) x)``
        ([sitl.thrust], D44); exactly ``x T_max`` when the curve is off."""
        c = self._curve
        if c == 0.0:
            return x * self.max_thrust
        x = min(max(x, 0.0), 1.0)
        return self.max_thrust * (c * x * x + (1.0 - c) * x)

    def thrust_fraction(self, u: float) -> float:
        """The setpoint that gives ``u`` N (the inverse of :meth:`thrust_N`), what an autopilot's
        hover learning sees as its throttle."""
        y = u / self.max_thrust
        c = self._curve
        if c == 0.0:
            return y
        y = min(max(y, 0.0), 1.0)
        b = 1.0 - c
        return 2.0 * y / (b + math.sqrt(b * b + 4.0 * c * y))  # the stable root of c x^2 + b x - y = 0

    # --- control inside the autopilot --------------------------------------------------------
    def _rate_loop(self, w_cmd: Vec3, gyro: Vec3) -> Vec3:
        """First-order rate tracking with time constant ``rate_time_constant_s`` (PX4's rate loop,
        idealised), on the autopilot's own gyro."""
        return rate_loop_torque(self.J, 1.0 / self.cfg.rate_time_constant_s, w_cmd, gyro)

    def _position_controller(self, task: FlightTask, sens: Sensors) -> tuple[float, Vec3]:
        """The autopilot's own flight task (:class:`sim.autopilot.FlightTask`): "hold" PD on position
        to the captured target, "descend" holds x/y and descends at the task's speed, "climb" holds
        x/y and climbs at up to its speed to its altitude, "level" levels and holds the captured
        altitude. Thrust direction through body rates (like PX4's attitude loop), then the rate loop."""
        s = self.state
        if self.hold_target is None:
            self.hold_target = (s[0], s[1], s[2])
        c = self.cfg
        tx, ty, tz = self.hold_target
        kind = task.kind
        if kind == "level":
            ax = ay = 0.0
        else:
            ax = c.hold_kp_per_s2 * (tx - s[0]) - c.hold_kd_per_s * s[3]
            ay = c.hold_kp_per_s2 * (ty - s[1]) - c.hold_kd_per_s * s[4]
        if kind == "descend":
            az = c.hold_kd_per_s * (task.speed_mps - s[5])
        elif kind == "climb":
            # a velocity loop at the take-off speed, slowing over the last speed / CLIMB_KP metres
            v = task.speed_mps
            assert task.z_m is not None  # a climb always has its altitude
            vz_cmd = min(max((task.z_m - s[2]) * CLIMB_KP_PER_S, -v), v)
            az = CLIMB_KV_PER_S * (vz_cmd - s[5])
        else:
            if task.z_m is not None:
                tz = task.z_m
            az = c.hold_kp_per_s2 * (tz - s[2]) - c.hold_kd_per_s * s[5]
        a = math.sqrt(ax * ax + ay * ay + az * az)
        if a > 5.0:
            ax, ay, az = ax * 5.0 / a, ay * 5.0 / a, az * 5.0 / a
        F = (self.m * ax, self.m * ay, self.m * (az - self.g))  # desired force, NED
        Fn = math.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
        R = quat_to_rot(sens.q)
        qd = mat_t_vec(R, (-F[0] / Fn, -F[1] / Fn, -F[2] / Fn))  # desired thrust axis b3, body frame
        sx, sy = -qd[1], qd[0]  # e3 × qd
        sn = math.hypot(sx, sy)
        angle = math.atan2(sn, qd[2])
        if sn < 1e-9:
            sx, sy, sn = (1.0, 0.0, 1.0) if qd[2] < 0 else (0.0, 0.0, 1.0)
        k = c.hold_attitude_gain_per_s * angle / sn
        w_cmd = (k * sx, k * sy, 0.0)
        return max(0.0, Fn * qd[2]), self._rate_loop(w_cmd, sens.gyro)

    def command(self, ap: Autopilot, t_scn: float) -> tuple[float, Vec3]:
        """Thrust (N) and torque (N m) the autopilot commands now."""
        if not ap.armed:
            return 0.0, ZERO3
        sp = self.setpoint
        if sp is not None and ap.offboard_active():
            if sp.kind == "torque":
                return self.thrust_N(sp.thrust), sp.torque
            return self.thrust_N(sp.thrust), self._rate_loop(sp.rates, self.gyro(t_scn))
        ap.z_m = self.state[2]
        return self._position_controller(ap.flight_task(), self.sensors(t_scn))

    # --- physics -------------------------------------------------------------------------------
    def advance(self, ap: Autopilot, t_scn: float, h: float, n: int) -> None:
        """``n`` physics steps of ``h`` from scenario time ``t_scn``; same result as ``n`` calls of
        :meth:`step`. With an offboard setpoint held, the C kernel integrates each run of steps
        that share one disturbance sample in one call (bit-identical)."""
        if ap.armed and not (self.frozen or self.landed or self.crashed):
            ap.hover_learn(h * n, self.thrust_fraction(self.u_act), self.state[5])  # ArduPilot's MOT_THST_HOVER
        sp = self.setpoint
        if not (
            fast_kernels is not None
            and not (self.frozen or self.crashed or self.landed or self.cfg.ground_enabled)
            and self._drag is None  # drag needs the velocity of every step: the Python path
            and ap.armed
            and sp is not None
            and ap.offboard_active()
            and not self.fail.dynamics  # a motor out or a stuck gyro: the Python path
        ):
            for j in range(n):
                self.step(ap, t_scn + j * h, h)
            return
        self.hold_target = None
        T = self.cfg.motor_time_constant_s
        if T > 0.0:
            if h != self._lag_h:
                self._lag = 1.0 - math.exp(-h / T)
                self._lag_h = h
            lag = self._lag
        else:
            lag = -1.0
        torque = sp.kind == "torque"
        u_sp = self.thrust_N(sp.thrust)
        index_at = self.dist.index_at
        j = 0
        while j < n:
            t0 = t_scn + j * h
            k0 = index_at(t0)
            m = 1
            while j + m < n and index_at(t_scn + (j + m) * h) == k0:
                m += 1
            d = self.disturbance(t0)
            state, u_act, tau_act, ok = fast_kernels.rate_substeps(
                self.state, m, h, u_sp, sp.rates, d.rate_noise_radps,
                1.0 / self.cfg.rate_time_constant_s, torque, sp.torque, lag, self.u_act, self.tau_act,
                d.force_N, d.torque_Nm, self.max_thrust, self.cfg.max_torque_Nm, self.body.kernel_params,
            )  # fmt: skip
            self.state, self.u_act, self.tau_act = state, u_act, tau_act
            self.u_cmd = min(max(u_sp, 0.0), self.max_thrust)
            self.force_ext = d.force_N
            if not ok:
                self.nan_rejected += 1
                return
            j += m

    def step(self, ap: Autopilot, t_scn: float, h: float) -> None:
        """Advance ``h`` seconds from scenario time ``t_scn`` (frozen, landed-disarmed and crashed
        vehicles stay put)."""
        if self.frozen or self.crashed:
            return
        if self.setpoint is not None and ap.offboard_active():
            self.hold_target = None  # re-captured on the next HOLD/LAND entry
        u, tau = self.command(ap, t_scn)
        u = min(max(u, 0.0), self.max_thrust)
        mt = self.cfg.max_torque_Nm
        tau = (min(max(tau[0], -mt), mt), min(max(tau[1], -mt), mt), min(max(tau[2], -mt), mt))
        if self.fail.motors_off:  # the rotors left give what they can (sim/failures.py)
            if self._mixer is None:
                self._mixer = QuadMixer(self.max_thrust, mt)
            u, tau = self._mixer.cut(u, tau, self.fail.motors_off)
        self.u_cmd = u
        if self.cfg.motor_time_constant_s > 0.0:
            if h != self._lag_h:
                self._lag = 1.0 - math.exp(-h / self.cfg.motor_time_constant_s)
                self._lag_h = h
            b = self._lag
            self.u_act += b * (u - self.u_act)
            ta = self.tau_act
            self.tau_act = (ta[0] + b * (tau[0] - ta[0]), ta[1] + b * (tau[1] - ta[1]), ta[2] + b * (tau[2] - ta[2]))
        else:
            self.u_act, self.tau_act = u, tau
        if self.landed:
            if self.u_act <= self.m * self.g * 1.02:
                return  # resting on the ground
            self.landed = False
            ap.on_liftoff()
        d = self.disturbance(t_scn)
        f_ext = d.force_N
        if self._drag is not None:
            s, k = self.state, self._drag  # linear drag -k v, NED, on this step's starting velocity
            f_ext = (f_ext[0] - k[0] * s[3], f_ext[1] - k[1] * s[4], f_ext[2] - k[2] * s[5])
        new = self.body.step(self.state, self.u_act, self.tau_act, h, f_ext, d.torque_Nm)
        if not math.isfinite(sum(new)):
            self.nan_rejected += 1  # never integrate a NaN: keep the last finite state
            return
        self.state = new
        self.force_ext = f_ext
        if self.cfg.ground_enabled and new[2] >= self.cfg.ground_z_m:
            self._touch_ground(ap, t_scn + h, quat_to_rot((new[6], new[7], new[8], new[9])))

    def _touch_ground(self, ap: Autopilot, t: float, R: Mat3) -> None:
        s = self.state
        speed = math.sqrt(s[3] * s[3] + s[4] * s[4] + s[5] * s[5])
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, R[8]))))
        crash = speed > self.cfg.crash_speed_mps or tilt > 60.0
        self.touchdowns.append({"t_s": t, "speed_mps": speed, "tilt_deg": tilt, "crash": crash})
        yaw = math.atan2(R[3], R[0])
        q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)) if not crash else (s[6], s[7], s[8], s[9])
        self.state = (s[0], s[1], self.cfg.ground_z_m, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0)
        ap.on_touchdown(crash)
        if crash:
            self.crashed = True
        else:
            self.landed = True
