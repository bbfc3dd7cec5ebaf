"""The bridge end to end: one bridge against the real SITL, and the whole swarm (SITL + 5 bridge
processes) over MAVLink UDP on 127.0.0.1, scored on the SITL's ground truth."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.mavlink.tlog import iter_tlog
from tests.bridge_harness import bridge_command, swarm, wait_for_line
from tests.sitl_harness import PAPER, ROOT, sitl
from tests.timing_checks import (
    assert_one_setpoint_per_run_tick,
    assert_scheduler_kept_its_grid,
    read_bridge_log,
    run_ticks,
)


def test_one_bridge_flies_and_sigterm_hands_over_to_the_failsafe(tmp_path):
    with sitl(tmp_path, "disturbances.enabled=false") as sp:
        out = tmp_path / "bridge1"
        cmd = bridge_command(PAPER, out, sp, "disturbances.enabled=false")
        b = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert wait_for_line(b, "OFFBOARD accepted", 20)
            time.sleep(2.0)
            b.send_signal(signal.SIGTERM)
            assert b.wait(10) == 0
            time.sleep(1.5)  # > COM_OF_LOSS_T
        finally:
            if b.poll() is None:
                b.kill()
            b.stderr.close()
            b.stdout.close()
        sp.stop()
    s = sp.summary()["vehicles"][0]
    assert s["released_at_s"] is not None and s["armed"]
    modes = [(mc["mode"], mc["why"]) for mc in s["mode_changes"]]
    assert modes[0] == ("OFFBOARD", "commanded") and modes[1][0] == "POSCTL" and modes[1][1].startswith("failsafe")
    bs = json.loads((out / "summary.json").read_text())
    t_off = bs["time_in_offboard_s"]  # on the autopilot's clock: ~2 s
    assert bs["phase"] == "run" and t_off > 1.8 and bs["guard"]["nonfinite_replaced_by_hover"] == 0
    # 250 Hz while in OFFBOARD: never more ticks than the period allows, and not far fewer (a
    # loaded machine loses a few to overruns; rdv-mav bench --suite timing measures the rate)
    ticks = bs["counters"]["ticks"]
    assert 0.75 * 250 * t_off <= ticks <= 250 * t_off + 25, (ticks, t_off)  # + the ticks after the SITL's last heartbeat
    # that slack lets a scheduler up to ~5 % fast through: the tick grid itself (tests/timing_checks.py) does not
    assert_scheduler_kept_its_grid(read_bridge_log(out / "bridge.tlog"), 0.004, bs["counters"]["overruns"])
    # the neighbour never came: its weight stays at zero on every tick, counted
    assert bs["neighbours"]["2"]["received"] == 0 and bs["neighbours"]["2"]["faded_out_ticks"] == ticks
    kinds = {msgid_v2(p) for _, p in iter_tlog(out / "bridge.tlog")}
    assert {0, 31, 32, 139, 44100, 44101} <= kinds  # heartbeat, telemetry, torque setpoints, neighbour, tick records


# The paper scenario at 100 Hz control, as tests/bridge/test_dropouts.py runs it (D233): a run to
# rendezvous is 2.5x fewer lockstep ticks than at the config's 250 Hz, whose tick grid, setpoint
# stream and bytes the short runs below and tests/test_golden.py check
RATE_HZ = 100
PAPER_SWARM = ("disturbances.enabled=false", "sitl.motor_time_constant_s=0", f"controller.control_rate_hz={RATE_HZ}")


@pytest.fixture(scope="module")
def paper_swarm(tmp_path_factory):
    """The paper scenario, torque mode, ideal actuators, no disturbances, lockstep (130 s)."""
    out = tmp_path_factory.mktemp("swarm") / "run"
    return out, swarm(out, *PAPER_SWARM, duration=130.0, timeout=600, plots=True)


def test_swarm_reaches_rendezvous_on_ground_truth(paper_swarm):
    out, s = paper_swarm
    assert s["max_pairwise_distance_m"] < 0.05, s
    assert s["lockstep_lost_setpoints"] == [0, 0, 0, 0, 0]
    assert all(rc == 0 for rc in s["exit_codes"].values())
    assert (out / "figure.png").stat().st_size > 20000
    for k, b in s["bridges"].items():
        assert b["phase"] == "run" and b["ticks"] >= 130 * RATE_HZ, k
        period_ms = 1000.0 / RATE_HZ
        assert b["loop_period_ms"]["p50"] == pytest.approx(period_ms) and b["loop_period_ms"]["max"] == pytest.approx(period_ms)


def test_swarm_matches_the_in_process_simulator(paper_swarm):
    out, s = paper_swarm
    from rdv_mav.scenarios.load import load_scenario
    from rdv_mav.simulation import FixedStepSimulator

    ref = FixedStepSimulator(load_scenario(PAPER, [f"controller.control_rate_hz={RATE_HZ}"]), disturbances=False).run(130.0).summary
    assert s["time_to_rendezvous_s"] == pytest.approx(ref["time_to_rendezvous_s"], rel=0.10)
    assert abs(s["group_speed_mps"] - ref["group_speed_mps"]) < 0.3


def _setpoints_after_release(tlog: Path) -> list[bytes]:
    return [p for _, p in iter_tlog(tlog) if msgid_v2(p) == 139
            and int.from_bytes(p[10:18].ljust(8, b"\0"), "little") >= 10_000_000]  # fmt: skip


def test_lockstep_runs_are_byte_identical(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    swarm(a, "disturbances.enabled=true", duration=3.0)
    swarm(b, "disturbances.enabled=true", duration=3.0)
    assert (a / "sitl" / "ground_truth.csv").read_bytes() == (b / "sitl" / "ground_truth.csv").read_bytes()
    for i in range(1, 6):
        sa, sb = _setpoints_after_release(a / f"bridge{i}" / "bridge.tlog"), _setpoints_after_release(b / f"bridge{i}" / "bridge.tlog")
        assert len(sa) >= 3 * 250 and sa == sb, f"bridge {i}"


def test_realtime_swarm_keeps_the_tick_grid_and_answers_every_tick(tmp_path):
    """Realtime, 250 Hz, every bridge: the setpoint path and the tick scheduler, in the ways that
    hold on a loaded machine (tests/timing_checks.py): one setpoint per tick in RUN and none
    otherwise, stamps never backwards, every setpoint sent accepted by the SITL, ticks never early
    or in bursts, on the 4 ms grid between the overruns the bridge counted, and a mean rate not
    far below 250 Hz. The wall-clock figures (rate within 2 %, period p50, jitter p99) are
    measured by ``rdv-mav bench --suite timing``, not asserted."""
    s = swarm(tmp_path / "rt", "disturbances.enabled=false", clock="realtime", duration=4.0)
    sitl_summary = json.loads((tmp_path / "rt" / "sitl" / "summary.json").read_text())
    for i in range(1, 6):
        b = json.loads((tmp_path / "rt" / f"bridge{i}" / "summary.json").read_text())
        log = read_bridge_log(tmp_path / "rt" / f"bridge{i}" / "bridge.tlog")
        assert_one_setpoint_per_run_tick(log, b["counters"].get("setpoints_withheld_after_stall", 0))
        assert len(run_ticks(log)) == b["counters"]["ticks"] == s["bridges"][str(i)]["ticks"], i
        assert len(log.setpoint_stamps_us) == b["counters"]["setpoints_sent"], i
        accepted = sitl_summary["vehicles"][i - 1]["counters"]["setpoints_accepted"]
        # every setpoint the bridge sent was accepted, less the last ones in flight when the SITL stopped
        # (its MAV_STATE_POWEROFF heartbeat stops the bridge's loop: autopilot_powered_off)
        assert 0 <= b["counters"]["setpoints_sent"] - accepted <= 2, \
            (i, b["counters"]["setpoints_sent"], accepted, "powered off seen:", b.get("autopilot_powered_off"))
        assert_scheduler_kept_its_grid(log, 0.004, b["counters"]["overruns"])
    # a realtime bridge re-executes bit-exactly from its log too (receive times are in the log)
    from rdv_mav.replay.reexec import reexecute

    rep = reexecute(tmp_path / "rt" / "bridge1" / "bridge.tlog")
    assert rep.ticks_compared > 500 and rep.mismatches == 0, rep.as_dict()


def test_each_bridge_sends_its_own_1hz_onboard_controller_heartbeat(paper_swarm):
    """Not a second vehicle: type ONBOARD_CONTROLLER (18), autopilot INVALID (8), component 191, the
    vehicle's system id; 1 Hz on simulated time once ticking (lockstep), from each bridge's tlog."""
    import struct

    out, s = paper_swarm
    for i in range(1, 6):
        hbs, first_tick = [], None
        for t, p in iter_tlog(out / f"bridge{i}" / "bridge.tlog"):
            mid = msgid_v2(p)
            if mid == 44101 and first_tick is None:
                first_tick = t
            elif mid == 0 and p[5] == i and p[6] == 191:
                hbs.append((t, p))
        assert hbs and first_tick is not None, i
        for _, p in hbs:
            custom_mode, typ, autopilot, base_mode, status = struct.unpack_from("<IBBBB", p, 10)
            assert (typ, autopilot, base_mode, status) == (18, 8, 0, 4), (i, typ, autopilot, base_mode, status)
        ticking = [t for t, _ in hbs if t >= first_tick]
        assert 128 <= len(ticking) <= 132, (i, len(ticking))  # 130 s of simulated flight
