"""A user's pymavlink offboard client, as the kit's tests write one: it streams body-rate +
thrust setpoints from a hook on simulated time and reads everything that reached it."""

from __future__ import annotations

from typing import Any

from pymavlink import mavutil

HOVER = 0.4845  # the built-in vehicle's true hover thrust (PX4 SIH, 1 kg)
PX4_OFFBOARD = 6  # PX4 main mode (custom_mode 393216)
ARDU_GUIDED = 4


class OffboardClient:
    """Streams setpoints at ``rate_hz`` while ``sending``; ``seen`` counts what it read."""

    def __init__(self, sim: Any, vehicle: int = 1, rate_hz: float = 50.0) -> None:
        self.sim = sim
        self.vehicle = vehicle
        self.m = sim.connect(vehicle)
        self.sysid = sim.endpoint(vehicle).sysid
        self.sending = True
        self.seen: dict[str, int] = {}
        self.hook = sim.every(1.0 / rate_hz, self.step)

    def read(self) -> None:
        while (msg := self.m.recv_match(blocking=False)) is not None:
            self.seen[msg.get_type()] = self.seen.get(msg.get_type(), 0) + 1

    def step(self, t: float) -> None:
        self.read()
        if self.sending:
            self.m.mav.set_attitude_target_send(int(t * 1000), self.sysid, 1, 128, [1, 0, 0, 0], 0, 0, 0, HOVER)

    def command(self, cmd: int, *p: float) -> None:
        args = list(p) + [0.0] * (7 - len(p))
        self.m.mav.command_long_send(self.sysid, 1, cmd, 0, *args)

    def take_off_px4(self) -> None:
        """Stream first (PX4 wants setpoints before OFFBOARD), then arm and switch."""
        self.sim.advance(1.0)
        self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD)
        self.sim.run_until(lambda: self.sim.mode(self.vehicle) == "OFFBOARD" and self.sim.armed(self.vehicle), 2.0,
                           what="armed in OFFBOARD")  # fmt: skip
