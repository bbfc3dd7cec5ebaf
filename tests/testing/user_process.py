"""A user's own offboard process (run by the swarm test, one per vehicle): pymavlink on the
wall clock, setpoints at 20 Hz, arm and OFFBOARD after 1 s, until terminated."""

import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

url, sysid = sys.argv[1], int(sys.argv[2])
m = mavutil.mavlink_connection(url, source_system=200 + sysid, source_component=190)
t0 = time.monotonic()
asked = False
while True:
    while m.recv_match(blocking=False) is not None:
        pass
    now = time.monotonic() - t0
    m.mav.set_attitude_target_send(int(now * 1000), sysid, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.4845)
    if now > 1.0 and not asked:
        m.mav.command_long_send(sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        m.mav.command_long_send(sysid, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        asked = True
    time.sleep(0.05)
