"""Copy me: a MAVSDK-Python offboard client whose offboard-loss failsafe is tested by a partition.

Needs only ``pip install rdv-mav mavsdk``. MAVSDK runs its own threads on the wall clock, so this
run uses ``clock="realtime"``: the test waits on the wall clock while simulated time follows it.
Only behaviour is checked (which modes, in which order), with generous timeouts, so it holds on a
loaded machine. Walkthrough: docs/testing-your-code.md.
"""

import asyncio

import pytest

from rdv_mav.testing import EventKind, assert_event

mavsdk = pytest.importorskip("mavsdk")

HOVER = 0.4845  # normalised thrust that holds the built-in 1 kg vehicle


async def fly_offboard(url, until):
    """Your client: discover, arm, OFFBOARD with a body-rate setpoint (MAVSDK re-sends it at 20 Hz
    by itself), keep it up until ``until()`` is true (polled on the wall clock)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import AttitudeRate, OffboardAsync

    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    plugins = []
    try:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=60.0)
        assert system is not None, f"no autopilot on {url}"
        action, offboard = ActionAsync(system), OffboardAsync(system)
        plugins += [offboard, action]
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, HOVER))
        await action.arm()
        await offboard.start()
        while not until():
            await asyncio.sleep(0.1)
    finally:
        for p in plugins:
            p.destroy()
        m.destroy()


def test_offboard_failsafe_on_a_partition_and_back(rdv_sim):
    sim = rdv_sim(personality="px4", clock="realtime", seed=1)
    state = {"t_cut": None, "asked": False}

    def cut(t):  # runs inside the sim's tick (its clock thread), where the link may be changed
        state["t_cut"] = t
        sim.link(1).partition(3.0, direction="up")  # setpoints stop reaching the vehicle

    def cut_when_offboard():
        # polled by the client's loop: once OFFBOARD, cut the uplink for 3 s at the next tick; stop
        # 4 s after it healed
        if not state["asked"] and sim.mode(1) == "OFFBOARD" and sim.armed(1):
            state["asked"] = True
            sim.at(0.0, cut)  # "at or after 0 s": the next tick
        return state["t_cut"] is not None and sim.t > state["t_cut"] + 7.0

    asyncio.run(asyncio.wait_for(fly_offboard(sim.endpoint(1).mavsdk_url, cut_when_offboard), timeout=180.0))
    t_cut = state["t_cut"]
    fs = assert_event(sim, EventKind.MODE, vehicle=1, value="POSCTL", after_s=t_cut, before_s=t_cut + 3.0)
    assert fs.t_s - t_cut > 1.0  # COM_OF_LOSS_T: not before a second without setpoints
    assert_event(sim, EventKind.FAILSAFE, vehicle=1, after_s=t_cut)
    # the partition heals, MAVSDK's 20 Hz stream resumes, PX4 goes back to OFFBOARD by itself
    assert_event(sim, EventKind.MODE, vehicle=1, value="OFFBOARD", after_s=t_cut + 3.0)
    assert sim.armed(1)
