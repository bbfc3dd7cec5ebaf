"""The ArduCopter personality's source-derived fidelity (issue 23; docs/autopilot-facts.md §3.18-§3.23):
parameter types as declared (AP_Int8/16/32 on the wire), the take-off as ArduCopter flies it (spool-up,
then a jerk-limited climb: :class:`TakeoffProfile`), the landing's disarm after the land detector and the
spool-down, and ArduCopter's arming/disarming STATUSTEXT (:class:`ArduSourceFidelity`, the base of
``ArduCopterAutopilot``). Owns these behaviours and their constants; the rest of the personality is
sim/personality/ardupilot.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.autopilot import SEV_INFO, Autopilot, Param
from sim.personality.ardu_modes import LANDING_MODES, CopterMode

# --- source fidelity (issue 23; autopilot-facts §3.18-§3.23) -----------------------------------------
# Kept apart from the mode logic above: the GCS-failsafe parameters (FS_GCS_*) are added elsewhere.

MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 2, 4, 6, 9
# How ArduCopter declares each parameter this personality has (AP_Int8 -> INT8, AP_Int16 -> INT16,
# AP_Int32 -> INT32, AP_Float -> REAL32: GCS_MAVLINK::mav_param_type, §3.18)
ARDU_PARAM_TYPES = {
    "MAV_SYSID": MAV_PARAM_TYPE_INT16,  # Parameters.h AP_Int16 sysid_this_mav
    "FRAME_CLASS": MAV_PARAM_TYPE_INT8,  # Parameters.h AP_Int8 frame_class
    "GUID_OPTIONS": MAV_PARAM_TYPE_INT32,  # Parameters.h AP_Int32 guided_options
    "GUID_TIMEOUT": MAV_PARAM_TYPE_REAL32,  # AP_Float
    "ATC_ANGLE_BOOST": MAV_PARAM_TYPE_INT8,  # AC_AttitudeControl.h AP_Int8 _angle_boost_enabled
    "MOT_THST_HOVER": MAV_PARAM_TYPE_REAL32,  # AP_MotorsMulticopter.h AP_Float _throttle_hover
    "MOT_HOVER_LEARN": MAV_PARAM_TYPE_INT8,  # AP_MotorsMulticopter.h AP_Int8 _throttle_hover_learn
    "MOT_SPOOL_TIME": MAV_PARAM_TYPE_REAL32,  # AP_Float _spool_up_time
    "DISARM_DELAY": MAV_PARAM_TYPE_INT8,  # Parameters.h AP_Int8 disarm_delay
    "LAND_SPEED": MAV_PARAM_TYPE_INT16,  # Parameters.h AP_Int16 land_speed
    "WPNAV_SPEED_UP": MAV_PARAM_TYPE_REAL32,  # AC_WPNav.h AP_Float _wp_speed_up_cms
    "WPNAV_ACCEL_Z": MAV_PARAM_TYPE_REAL32,  # AC_WPNav.h AP_Float _wp_accel_z_cmss
    "PSC_JERK_Z": MAV_PARAM_TYPE_REAL32,  # AC_PosControl AP_Float _shaping_jerk_z
    "FENCE_ENABLE": MAV_PARAM_TYPE_INT8,  # AC_Fence.h (assumed: not read)
    "FENCE_TYPE": MAV_PARAM_TYPE_INT8,
    "FENCE_ACTION": MAV_PARAM_TYPE_INT8,
    "FENCE_ALT_MAX": MAV_PARAM_TYPE_REAL32,
    "FENCE_ALT_MIN": MAV_PARAM_TYPE_REAL32,
    "FENCE_RADIUS": MAV_PARAM_TYPE_REAL32,
}
LAND_DETECTOR_TRIGGER_S = 1.0  # ArduCopter/config.h LAND_DETECTOR_TRIGGER_SEC (§3.21)
WPNAV_ACCEL_Z_DEFAULT_CMSS = 100.0  # AC_WPNav.cpp WPNAV_WP_ACCEL_Z_DEFAULT (§3.20)
PSC_JERK_Z_DEFAULT = 5.0  # AC_PosControl.cpp POSCONTROL_JERK_Z, m/s^3 (§3.20)
MOT_SPOOL_TIME_DEFAULT_S = 0.5  # AP_MotorsMulticopter.h AP_MOTORS_SPOOL_UP_TIME_DEFAULT (§3.20, §3.21)


def with_declared_types(params: list[Param]) -> list[Param]:
    """Each parameter with the MAV_PARAM_TYPE ArduCopter declares for it (§3.18); unknown: as before."""
    for p in params:
        p.wire_type = ARDU_PARAM_TYPES.get(p.name, p.wire_type)
    return params


def takeoff_params() -> list[Param]:
    """The take-off profile's parameters with ArduCopter's defaults (§3.20)."""
    return [
        Param("WPNAV_ACCEL_Z", WPNAV_ACCEL_Z_DEFAULT_CMSS, False, "vertical acceleration, cm/s/s", positive=True),
        Param("PSC_JERK_Z", PSC_JERK_Z_DEFAULT, False, "vertical jerk, m/s/s/s", positive=True),
        Param("MOT_SPOOL_TIME", MOT_SPOOL_TIME_DEFAULT_S, False, "motor spool-up (and spool-down) time, s"),
    ]


@dataclass(frozen=True)
class TakeoffProfile:
    """A jerk-limited climb of ``dist_m`` (jerk ``jerk``, acceleration ``accel``, speed ``speed``,
    all > 0): the climb-rate limit the vehicle's controller flies, as a function of the time since
    the climb began (an S-curve up to the peak speed, cruise, the mirror image down)."""

    dist_m: float
    speed: float
    accel: float
    jerk: float

    def _ramp_time(self, v: float) -> float:
        """Time to go from 0 to ``v`` (and its distance is v * time / 2: the ramp is symmetric)."""
        if v * self.jerk <= self.accel * self.accel:
            return 2.0 * math.sqrt(v / self.jerk)
        return v / self.accel + self.accel / self.jerk

    def peak(self) -> float:
        """The top speed: ``speed``, or lower when the climb is too short to reach it."""
        v = self.speed
        if v * self._ramp_time(v) <= self.dist_m:
            return v
        lo, hi = 0.0, v
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mid * self._ramp_time(mid) <= self.dist_m else (lo, mid)
        return lo

    def _ramp(self, v: float, t: float) -> float:
        """The speed ``t`` s into the jerk-limited ramp from 0 to ``v``."""
        big_t = self._ramp_time(v)
        if t <= 0.0:
            return 0.0
        if t >= big_t:
            return v
        tj = min(self.accel / self.jerk, 0.5 * big_t)
        if t < tj:
            return 0.5 * self.jerk * t * t
        if t > big_t - tj:
            return v - 0.5 * self.jerk * (big_t - t) ** 2
        return 0.5 * self.jerk * tj * tj + self.accel * (t - tj)

    def duration(self) -> float:
        v = self.peak()
        return 2.0 * self._ramp_time(v) + max(self.dist_m - v * self._ramp_time(v), 0.0) / max(v, 1e-9)

    def speed_at(self, t: float) -> float:
        v = self.peak()
        total = self.duration()
        if t >= total:
            return 0.0
        return min(self._ramp(v, t), self._ramp(v, total - t))


class ArduSourceFidelity(Autopilot):
    """The take-off, landing and STATUSTEXT behaviour from ArduCopter's source (§3.20-§3.22), a
    mixin of :class:`ArduCopterAutopilot` (which owns the state it reads)."""

    param_echo_all_links = True  # PARAM_VALUE after a PARAM_SET to every link (§3.19)
    mode: CopterMode
    takeoff_z_m: float | None
    takeoff_started_t: float
    takeoff_profile: TakeoffProfile | None

    def _start_takeoff(self, t: float) -> None:
        """NAV_TAKEOFF accepted: spool up for MOT_SPOOL_TIME, then a jerk-limited climb (§3.20)."""
        assert self.takeoff_z_m is not None
        self.takeoff_started_t = t
        self.takeoff_profile = TakeoffProfile(max(self.z_m - self.takeoff_z_m, 0.0), self.pval("WPNAV_SPEED_UP") / 100.0,
                                              self.pval("WPNAV_ACCEL_Z") / 100.0, self.pval("PSC_JERK_Z"))  # fmt: skip

    def _takeoff_speed(self, t: float) -> float:
        """The climb-rate limit of the take-off now: 0 while the motors spool up, then the profile's
        speed; once the profile is flown, WPNAV_SPEED_UP (the controller settles the last centimetres)."""
        prof = self.takeoff_profile
        top = self.pval("WPNAV_SPEED_UP") / 100.0
        if prof is None:
            return top
        into = t - self.takeoff_started_t - max(self.pval("MOT_SPOOL_TIME"), 0.0)
        if into < 0.0:
            return 0.0  # "aircraft stays in landed state until rotor speed runup has finished" (takeoff.cpp)
        if into >= prof.duration():
            return top
        return max(prof.speed_at(into), 0.05)  # not 0 mid-profile: the controller's lag is caught up at the end

    def _landing_disarm(self, t: float) -> None:
        """LAND (and RTL, flown as a landing here) disarms once the land detector has seen the vehicle
        still for LAND_DETECTOR_TRIGGER_SEC and the motors have spooled down to ground idle (§3.21)."""
        if not (self.armed and self.mode in LANDING_MODES and self.landed_at is not None):
            return
        if t - self.landed_at >= LAND_DETECTOR_TRIGGER_S + max(self.pval("MOT_SPOOL_TIME"), 0.0):
            self._do_disarm(t, "landing")

    def _do_arm(self, t: float) -> None:
        super()._do_arm(t)
        self.say(SEV_INFO, "Arming motors")  # AP_Arming_Copter::arm (SITL builds), severity INFO (§3.22)

    def _do_disarm(self, t: float, why: str) -> None:
        if not self.armed:
            return
        n = len(self.statustext)
        super()._do_disarm(t, why)
        del self.statustext[n:]  # not the base class's text: ArduCopter's own (§3.22)
        self.say(SEV_INFO, "Disarming motors")  # AP_Arming_Copter::disarm (SITL builds)


# --- end of the source fidelity section ----------------------------------------------------------------
