"""The SITL's onboard relative sensors (``sensing.mode = "relative"``, docs/sensing.md): per vehicle,
the same :mod:`rdv_mav.sensing` models (``ideal`` or ``camera``) the in-process simulator runs, on the SITL's ground truth,
each observation one RDV_RELATIVE_POSE from the observer's sensor component (MAV_COMP_ID_CAMERA 100,
the observer's system id), sent to its bridge on the offboard link like telemetry.

Owns the sensor array (its schedule, delivery queues and seeded noise streams), one encoder per vehicle
(the sensor component's sequence numbers) and the counts. Samples the true states only from the
release on (frozen vehicles are not observed), at the instants the server asks (every control tick in
lockstep, every physics step in realtime), on the simulated clock since boot, which the exposure
stamps carry (the autopilot's clock: ATTITUDE_QUATERNION.time_boot_ms). Deterministic in lockstep: the
same ticks, truth and seed give the same bytes. Returns packets; sends nothing, reads no wall clock.
"""

from __future__ import annotations

from collections.abc import Sequence

from rdv_mav.config.scenario import Scenario
from rdv_mav.geometry import quat_to_rot
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.relative_pose import SENSOR_COMPONENT_ID, pack
from rdv_mav.sensing import CameraSensorArray, TruthState, sensor_array
from sim.slot import Slot

NAME = "RDV_RELATIVE_POSE"


class SitlSensing:
    """Every vehicle's sensor (``sensing.model``: ``ideal`` or ``camera``). ``sample_period_s``: the server's finest sampling period (the
    control tick in lockstep, the physics step in realtime): the rate when ``sensing.ideal.rate_hz`` is
    unset."""

    def __init__(self, scenario: Scenario, sysids: Sequence[int], sample_period_s: float) -> None:
        spec = scenario.sensing
        self.neighbours = [scenario.neighbours(i) for i in range(scenario.n)]
        self.array = sensor_array(spec, self.neighbours, sample_period_s)
        self.encoders = [mavlink.MAVLink(None, srcSystem=s, srcComponent=SENSOR_COMPONENT_ID) for s in sysids]
        self.sent = [0] * scenario.n
        self.model = spec.model
        self.enabled = spec.sitl_sensor  # false: a camera pipeline of the user's own sends (bridge.sensing_port_base)

    def due(self, t: float, slots: Sequence[Slot], released: bool) -> list[tuple[Slot, bytes]]:
        """Sample the truth at simulated time ``t`` if due (``released``: the vehicles move) and return
        every observation delivered by ``t``, per observer, oldest first."""
        arr = self.array
        if not self.enabled:
            return []
        if released:
            arr.sample(t, [_truth(s) for s in slots])
        out = []
        for s in slots:
            for obs in arr.delivered(s.index, t):
                out.append((s, pack(self.encoders[s.index], obs, int(round(obs.t_exposure_s * 1e6)))))
                self.sent[s.index] += 1
        return out

    def summary(self) -> dict:
        out = {"mode": "relative", "model": self.model, "sitl_sensor": self.enabled, "component_id": SENSOR_COMPONENT_ID,
               "observations_sent": list(self.sent)}  # fmt: skip
        if isinstance(self.array, CameraSensorArray):
            out["camera"] = self.array.summary()
        return out


def _truth(slot: Slot) -> TruthState:
    st = slot.vehicle.state
    return TruthState((st[0], st[1], st[2]), (st[3], st[4], st[5]), quat_to_rot((st[6], st[7], st[8], st[9])),
                      (st[10], st[11], st[12]))  # fmt: skip
