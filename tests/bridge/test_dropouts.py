"""Timing and dropout integration tests: the whole swarm (SITL + 5 bridge processes) over UDP on
127.0.0.1, lockstep where the assertion needs determinism. Scenarios are the paper's, noise-free
at 100 Hz control so that a run to rendezvous fits the CI budget (30-70 s wall each).

"Rendezvous" is judged as the summary does: the max pairwise distance below the scenario's
``rendezvous_tolerance_m`` (0.1 m) from ``time_to_rendezvous_s`` to the end of the run; each run is
long enough for that to hold for at least HOLD_S. Realtime runs assert only what holds on a loaded
machine (counts, orders, stamps on the SITL's clock, the tick scheduler's grid: tests/timing_checks.py);
the wall-clock rates and jitter are measured by ``rdv-mav bench --suite timing``."""

from __future__ import annotations

import json
import statistics

import numpy as np
import pytest

from rdv_mav.mavlink.fastcodec import msgid_v2
from tests.bridge_harness import swarm
from tests.timing_checks import assert_one_setpoint_per_run_tick, loss_runs, read_bridge_log, run_ticks

FAST = ("disturbances.enabled=false", "controller.control_rate_hz=100")
TOLERANCE_M = 0.1  # configs/paper_table1.toml: rendezvous_tolerance_m
HOLD_S = 10.0  # as montecarlo.min_hold_s: below the tolerance for at least this long at the end


def assert_rendezvous(s: dict, duration: float) -> None:
    """Below the metric's tolerance from time_to_rendezvous_s on, for at least HOLD_S before the end."""
    assert s["rendezvous_tolerance_m"] == TOLERANCE_M, s["rendezvous_tolerance_m"]
    ttr = s["time_to_rendezvous_s"]
    assert ttr is not None and ttr <= duration - HOLD_S, (ttr, s["max_pairwise_distance_m"])
    assert s["max_pairwise_distance_m"] < TOLERANCE_M, s["max_pairwise_distance_m"]


def test_a_bridge_killed_and_restarted_mid_run_rejoins(tmp_path):
    out = tmp_path / "kill"
    # The restart comes 2 s of WALL time after the kill, and in lockstep the SITL stops waiting for a
    # dead bridge after three timeouts (D14), so how much simulated time vehicle 3 spends in PX4's
    # failsafe grows with the machine's speed: rendezvous came at 93 s on a loaded machine and at
    # 108 s on a quiet one. 180 s leaves room for a machine twice as fast again.
    s = swarm(out, *FAST, duration=180.0, timeout=600, extra=("--kill-bridge", "3@20:2"))
    assert s["exit_codes"]["bridge3"] == -9 and s["exit_codes"]["bridge3-restart1"] == 0, s["exit_codes"]
    assert [f.get("killed") or f.get("restarted") for f in s["faults"]] == ["bridge3", "bridge3-restart1"]
    assert s["bridges"]["3-restart1"]["phase"] == "run" and s["bridges"]["3-restart1"]["time_in_offboard_s"] > 50
    v3 = json.loads((out / "sitl" / "summary.json").read_text())["vehicles"][2]
    modes = [m["mode"] for m in v3["mode_changes"]]
    assert modes[0] == "OFFBOARD" and "POSCTL" in modes and modes[-1] == "OFFBOARD", modes  # PX4 failsafe, then back
    for j in ("2", "4"):  # its neighbours saw it go, and come back with a fresh sequence
        nb = json.loads((out / f"bridge{j}" / "summary.json").read_text())["neighbours"]["3"]
        assert nb["sender_restarts"] == 1 and nb["faded_out_ticks"] > 100 and nb["out_of_order"] == 0, nb
    assert_rendezvous(s, 180.0)


def _rates(tlog, kinds: dict[str, tuple[int, int | None]], t_from_s: float) -> dict[str, float]:
    """Messages per second in the log after ``t_from_s`` (log clock), by (msgid, sender sysid)."""
    from rdv_mav.mavlink.tlog import iter_tlog

    ts: dict[str, list[float]] = {k: [] for k in kinds}
    t0 = None
    for t_us, p in iter_tlog(tlog):
        t0 = t_us if t0 is None else t0
        if (t_us - t0) * 1e-6 < t_from_s or p[0] != 0xFD:
            continue
        mid, src = msgid_v2(p), p[5]
        for k, (m, s) in kinds.items():
            if mid == m and (s is None or src == s):
                ts[k].append(t_us * 1e-6)
    return {k: (len(v) - 1) / (v[-1] - v[0]) if len(v) > 1 else 0.0 for k, v in ts.items()}


KINDS = {"setpoint": (139, 3), "attitude": (31, 3), "position": (32, 3), "neighbour 2": (44100, 2), "neighbour 4": (44100, 4)}


def test_message_timing_realtime(tmp_path):
    """Realtime, 250 Hz, the telemetry and neighbour paths (the setpoint path and the tick
    scheduler: tests/bridge/test_bridge_e2e.py). What holds under any load: the SITL stamps its telemetry
    on its own clock, so after the bridge's SET_MESSAGE_INTERVAL every ATTITUDE_QUATERNION and
    LOCAL_POSITION_NED stamp is exactly 4 ms after the one before (none lost, none repeated);
    every neighbour message sent arrives (loopback, no impairment), in order; the controller uses the
    newest attitude (its age at use is under one period at the median) and no neighbour's data
    ages past bridge.fade_start_s (p99). Wall-clock rates and ages: rdv-mav bench --suite timing."""
    out = tmp_path / "rt"
    s = swarm(out, "disturbances.enabled=false", clock="realtime", duration=6.0)
    period_ms = 4.0
    sent_nb = {i: json.loads((out / f"bridge{i}" / "summary.json").read_text())["counters"]["neighbour_sent"] for i in range(1, 6)}
    for i in range(1, 6):
        log = read_bridge_log(out / f"bridge{i}" / "bridge.tlog")
        b = json.loads((out / f"bridge{i}" / "summary.json").read_text())
        t_first_ms = log.tick_att_ms[run_ticks(log)[0]]
        for name, st in (("attitude", log.attitude_stamps_ms), ("position", log.position_stamps_ms)):
            steps = np.diff(st[st >= t_first_ms])
            assert len(steps) > 1000 and (steps == period_ms).all(), (i, name, np.unique(steps, return_counts=True))
        used = log.tick_att_ms[run_ticks(log)]
        assert (np.diff(used) >= 0).all() and (np.diff(used) > 0).mean() > 0.5, i  # newest sample, never an older one
        assert b["telemetry_age_ms"]["p50"] < period_ms, (i, b["telemetry_age_ms"])
        for j, seqs in log.neighbour_seqs.items():
            nb = b["neighbours"][str(j)]
            n, got, gaps = loss_runs(seqs)
            assert got == len(seqs) == nb["received"] and not gaps and nb["lost"] == nb["out_of_order"] == 0, \
                f"bridge {i}, neighbour {j}: {len(seqs)} in its log, {got} distinct; {json.dumps(nb)}"
            assert 0 <= sent_nb[j] - got <= 2, (i, j, sent_nb[j], got)  # at most the last ones in flight at the end
            assert nb["age_ms"]["p99"] < 100.0, (i, j, nb["age_ms"])  # bridge.fade_start_s = 0.1 s
        assert s["bridges"][str(i)]["guard"]["nonfinite_replaced_by_hover"] == 0


def test_message_timing_lockstep_is_exact(tmp_path):
    """Lockstep, 100 Hz: rates on the simulated clock are exact, telemetry is used at age 0 and a
    neighbour's state at age one tick (the radio's latency); one setpoint per tick, stamped with
    the tick, every neighbour message delivered."""
    swarm(tmp_path / "ls", *FAST, duration=5.0)
    rates = _rates(tmp_path / "ls" / "bridge3" / "bridge.tlog", KINDS, t_from_s=12.0)  # after the release
    for k, r in rates.items():
        assert abs(r - 100.0) < 1e-6, (k, rates)
    b3 = json.loads((tmp_path / "ls" / "bridge3" / "summary.json").read_text())
    assert b3["telemetry_age_ms"]["max"] == 0.0, b3["telemetry_age_ms"]
    for j in ("2", "4"):
        a = b3["neighbours"][j]["age_ms"]
        assert abs(a["p50"] - 10.0) < 1e-9 and abs(a["max"] - 10.0) < 1e-9, a
    for i in range(1, 6):
        log = read_bridge_log(tmp_path / "ls" / f"bridge{i}" / "bridge.tlog")
        assert_one_setpoint_per_run_tick(log)
        run = run_ticks(log)
        assert len(run) == len(log.tick_us) == 500, (i, len(run), len(log.tick_us))  # 5 s at 100 Hz, all in RUN
        assert (np.diff(log.tick_us) == 10_000).all(), i
        assert (log.setpoint_stamps_us[log.setpoints_before_first_tick:] == log.tick_us[run]).all(), i
        for j, seqs in log.neighbour_seqs.items():
            n, got, gaps = loss_runs(seqs)
            assert n == got == len(seqs) >= 499 and not gaps, (i, j, n, got)


def _nb(out, i):
    return json.loads((out / f"bridge{i}" / "summary.json").read_text())


def _radio(out):
    return [v["radio"] for v in json.loads((out / "sitl" / "summary.json").read_text())["vehicles"]]


def _links(out) -> dict:
    """Every directed neighbour link of a radio run, measured twice: by the SITL's channel counters
    (``radio.links_in``, since the release) and at the receiving bridge from the sequence numbers
    in its log (every RDV_NEIGHBOUR_STATE it received, late ones included). Returns the pooled
    counts, the runs of consecutive missing messages, and the SITL's totals."""
    radio = _radio(out)
    tot = {k: sum(r["in"][k] for r in radio) for k in ("sent", "delivered", "lost_random", "lost_burst",
                                                       "lost_partition", "lost_queue", "duplicated")}  # fmt: skip
    span = got = 0
    runs: list[int] = []
    for i in range(1, 6):
        log = read_bridge_log(out / f"bridge{i}" / "bridge.tlog")
        r = radio[i - 1]
        assert r["impaired"] and set(r["links_in"]) == {str(j) for j in log.neighbour_seqs}, (i, r)
        got_i = 0
        for seqs in log.neighbour_seqs.values():
            n_j, g_j, runs_j = loss_runs(seqs)
            span, got, got_i = span + n_j, got + g_j, got_i + g_j
            runs += runs_j
        delivered = sum(c["delivered"] for c in r["links_in"].values())
        # what the radio delivered reached the bridge, less what was still in the radio at the end
        assert 0 <= delivered - r["pending"] - got_i <= 2, (i, delivered, r["pending"], got_i)
    assert tot["sent"] == sum(r["out"]["sent"] for r in radio) > 0, tot
    return {"span": span, "received": got, "runs": runs, "sitl": tot}


def test_delay_jitter_and_random_loss_on_every_neighbour_link(tmp_path):
    out = tmp_path / "lossy"
    s = swarm(out, *FAST, "sitl.radio.delay_ms=100", "sitl.radio.jitter_ms=30", "sitl.radio.loss=0.2",
              duration=120.0, timeout=500)  # fmt: skip  # rendezvous at 94 s
    assert_rendezvous(s, 120.0)
    nb = _nb(out, 3)["neighbours"]
    for j in ("2", "4"):
        rec, late = nb[j]["received"], nb[j]["out_of_order"]
        assert late > 0.2 * rec, nb[j]  # 100 +- 30 ms jitter at 100 Hz reorders a lot
        assert 90.0 < nb[j]["age_ms"]["p50"] < 140.0, nb[j]["age_ms"]  # 100 ms delay (+ tick grid, + losses)
    L = _links(out)
    c = L["sitl"]
    # 8 directed links x 12,000 messages: binomial sigma of the loss fraction 0.0013; 5 sigma
    assert c["lost_burst"] == c["lost_partition"] == c["lost_queue"] == c["duplicated"] == 0, c
    assert abs(c["lost_random"] / c["sent"] - 0.2) < 5 * (0.16 / c["sent"]) ** 0.5, c
    loss = 1 - L["received"] / L["span"]
    assert abs(loss - 0.2) < 5 * (0.16 / L["span"]) ** 0.5, loss
    # i.i.d.: runs of missing messages are geometric, mean 1 / (1 - 0.2) = 1.25
    assert statistics.fmean(L["runs"]) == pytest.approx(1.25, abs=0.05), statistics.fmean(L["runs"])


def test_bursty_loss_of_the_same_mean(tmp_path):
    """Gilbert-Elliott loss of mean 0.2 in bursts of mean length 10: the same loss rate as the
    i.i.d. test, in ~1/8 as many events; slower (rendezvous at 155 s), still reached."""
    out = tmp_path / "bursty"
    s = swarm(out, *FAST, "sitl.radio.delay_ms=100", "sitl.radio.jitter_ms=30", "sitl.radio.burst_loss=0.2",
              "sitl.radio.burst_length=10", duration=175.0, timeout=700)  # fmt: skip
    assert_rendezvous(s, 175.0)
    nb = _nb(out, 3)["neighbours"]["2"]
    assert nb["stale_ticks"] > 0, nb  # bursts of ~10 lost messages age the data visibly
    L = _links(out)
    c = L["sitl"]
    assert c["lost_random"] == c["lost_partition"] == c["lost_queue"] == 0 and c["lost_burst"] > 0, c
    # a Gilbert-Elliott chain with burst length 10: the loss fraction's variance is ~15x the
    # binomial one ((1 + rho) / (1 - rho), rho = 0.875); 5 of those sigmas
    sigma = (0.16 * 15 / c["sent"]) ** 0.5
    assert abs(c["lost_burst"] / c["sent"] - 0.2) < 5 * sigma, (c, sigma)
    assert abs((1 - L["received"] / L["span"]) - 0.2) < 5 * sigma, L["received"] / L["span"]
    # bursty: runs of missing messages are the bad state's stays, geometric with mean 10
    # (~3,000 runs: standard error 0.17)
    assert statistics.fmean(L["runs"]) == pytest.approx(10.0, abs=1.0), (statistics.fmean(L["runs"]), len(L["runs"]))


def test_a_partition_that_splits_the_graph_then_heals(tmp_path):
    """Edge 2-3 (both directions) down for 5 s: {1, 2} and {3, 4, 5} are cut apart; the weights of
    the cut edge fade out and back in, and the swarm reaches rendezvous after the heal."""
    out = tmp_path / "partition"
    rule = "[{src = [2, 3], dst = [2, 3], partitions_s = [[20.0, 25.0]]}]"
    s = swarm(out, *FAST, f"sitl.radio.links={rule}", duration=120.0, timeout=500)  # rendezvous at 101 s
    assert_rendezvous(s, 120.0)
    b2, b3 = _nb(out, 2)["neighbours"], _nb(out, 3)["neighbours"]
    for nb in (b2["3"], b3["2"]):
        # 5 s at 100 Hz: ~0.5 s until faded out (fade_end_s), then ~450 ticks at weight 0
        assert 400 < nb["faded_out_ticks"] < 520, nb
        assert nb["lost"] > 450, nb
    # the other edges were fine (the first tick, before any message, counts as faded out)
    assert b2["1"]["faded_out_ticks"] <= 1 and b3["4"]["faded_out_ticks"] <= 1, (b2["1"], b3["4"])
    # the radio dropped exactly what crossed the cut while it was down: 5 s at 100 Hz each way
    radio = _radio(out)  # radio[i - 1]["links_in"][str(j)]: the link j -> i
    for i, j in ((3, 2), (2, 3)):
        c = radio[i - 1]["links_in"][str(j)]
        assert abs(c["lost_partition"] - 500) <= 2 and c["lost_random"] == c["lost_burst"] == 0, (i, j, c)
    others = {(i, j): c["lost_partition"] for i in range(1, 6) for j, c in radio[i - 1]["links_in"].items()
              if {i, int(j)} != {2, 3}}  # fmt: skip
    assert len(others) == 6 and not any(others.values()), others


def test_corrupted_and_duplicated_packets_are_rejected_and_counted(tmp_path):
    out = tmp_path / "dirty"
    s = swarm(out, *FAST, "sitl.radio.corrupt=0.05", "sitl.radio.duplicate=0.05", duration=10.0)
    b3 = _nb(out, 3)
    dup = sum(b3["neighbours"][j]["duplicates"] for j in ("2", "4"))
    n = sum(b3["neighbours"][j]["received"] for j in ("2", "4"))
    assert 0.03 < dup / n < 0.07, (dup, n)
    bad = b3["counters"]["rx_malformed"]  # CRC failures: dropped before the measurement layer
    assert 0.03 < bad / n < 0.07, (bad, n)
    assert b3["guard"]["nonfinite_replaced_by_hover"] == 0
    assert s["bridges"]["3"]["phase"] == "run"
