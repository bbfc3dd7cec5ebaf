"""Timing and dropout integration tests: the whole swarm (SITL + 5 bridge processes) over UDP on
127.0.0.1, lockstep where the assertion needs determinism. Scenarios are the paper's, noise-free
at 100 Hz control so that a run to rendezvous fits the CI budget (about 30 s wall each)."""

from __future__ import annotations

import json

from tests.test_bridge_e2e import swarm

FAST = ("disturbances.enabled=false", "controller.control_rate_hz=100")


def test_a_bridge_killed_and_restarted_mid_run_rejoins(tmp_path):
    out = tmp_path / "kill"
    s = swarm(out, *FAST, duration=110.0, timeout=400, extra=("--kill-bridge", "3@20:2"))
    assert s["exit_codes"]["bridge3"] == -9 and s["exit_codes"]["bridge3-restart1"] == 0, s["exit_codes"]
    assert [f.get("killed") or f.get("restarted") for f in s["faults"]] == ["bridge3", "bridge3-restart1"]
    assert s["bridges"]["3-restart1"]["phase"] == "run" and s["bridges"]["3-restart1"]["time_in_offboard_s"] > 50
    v3 = json.loads((out / "sitl" / "summary.json").read_text())["vehicles"][2]
    modes = [m["mode"] for m in v3["mode_changes"]]
    assert modes[0] == "OFFBOARD" and "HOLD" in modes and modes[-1] == "OFFBOARD", modes  # failsafe, then back
    for j in ("2", "4"):  # its neighbours saw it go, and come back with a fresh sequence
        nb = json.loads((out / f"bridge{j}" / "summary.json").read_text())["neighbours"]["3"]
        assert nb["sender_restarts"] == 1 and nb["faded_out_ticks"] > 100 and nb["out_of_order"] == 0, nb
    assert s["max_pairwise_distance_m"] < 0.5, s["max_pairwise_distance_m"]


def _rates(tlog, kinds: dict[str, tuple[int, int | None]], t_from_s: float) -> dict[str, float]:
    """Messages per second in the log after ``t_from_s`` (log clock), by (msgid, sender sysid)."""
    from rdv_mav.mavlink.tlog import iter_tlog

    ts: dict[str, list[float]] = {k: [] for k in kinds}
    t0 = None
    for t_us, p in iter_tlog(tlog):
        t0 = t_us if t0 is None else t0
        if (t_us - t0) * 1e-6 < t_from_s or p[0] != 0xFD:
            continue
        mid, src = p[7] | p[8] << 8 | p[9] << 16, p[5]
        for k, (m, s) in kinds.items():
            if mid == m and (s is None or src == s):
                ts[k].append(t_us * 1e-6)
    return {k: (len(v) - 1) / (v[-1] - v[0]) if len(v) > 1 else 0.0 for k, v in ts.items()}


KINDS = {"setpoint": (139, 3), "attitude": (31, 3), "position": (32, 3), "neighbour 2": (44100, 2), "neighbour 4": (44100, 4)}


def test_message_timing_realtime(tmp_path):
    """Realtime, 250 Hz: setpoint, telemetry and neighbour rates within 2 % of configured, data ages
    at use within the configured bounds (no neighbour ever reached bridge.fade_start_s)."""
    s = swarm(tmp_path / "rt", "disturbances.enabled=false", clock="realtime", duration=6.0)
    rates = _rates(tmp_path / "rt" / "bridge3" / "bridge.tlog", KINDS, t_from_s=4.0)
    for k, r in rates.items():
        assert abs(r - 250.0) / 250.0 < 0.02, (k, rates)
    b3 = json.loads((tmp_path / "rt" / "bridge3" / "summary.json").read_text())
    assert b3["telemetry_age_ms"]["p99"] < 20.0, b3["telemetry_age_ms"]
    for j in ("2", "4"):
        nb = b3["neighbours"][j]
        assert nb["age_ms"]["max"] < 100.0 and nb["lost"] == 0, nb  # fade_start_s = 0.1 s
    assert s["bridges"]["3"]["guard"]["nonfinite_replaced_by_hover"] == 0


def test_message_timing_lockstep_is_exact(tmp_path):
    """Lockstep, 100 Hz: rates on the simulated clock are exact, telemetry is used at age 0 and a
    neighbour's state at age one tick (the radio's latency)."""
    swarm(tmp_path / "ls", *FAST, duration=5.0)
    rates = _rates(tmp_path / "ls" / "bridge3" / "bridge.tlog", KINDS, t_from_s=12.0)  # after the release
    for k, r in rates.items():
        assert abs(r - 100.0) < 1e-6, (k, rates)
    b3 = json.loads((tmp_path / "ls" / "bridge3" / "summary.json").read_text())
    assert b3["telemetry_age_ms"]["max"] == 0.0, b3["telemetry_age_ms"]
    for j in ("2", "4"):
        a = b3["neighbours"][j]["age_ms"]
        assert abs(a["p50"] - 10.0) < 1e-9 and abs(a["max"] - 10.0) < 1e-9, a


def _nb(out, i):
    return json.loads((out / f"bridge{i}" / "summary.json").read_text())


def _radio(out):
    return [v["radio"] for v in json.loads((out / "sitl" / "summary.json").read_text())["vehicles"]]


def test_delay_jitter_and_random_loss_on_every_neighbour_link(tmp_path):
    out = tmp_path / "lossy"
    s = swarm(out, *FAST, "sitl.radio.delay_ms=100", "sitl.radio.jitter_ms=30", "sitl.radio.loss=0.2",
              duration=120.0, timeout=400)  # fmt: skip
    assert s["max_pairwise_distance_m"] < 0.5, s["max_pairwise_distance_m"]
    nb = _nb(out, 3)["neighbours"]
    for j in ("2", "4"):
        rec, gaps, late = nb[j]["received"], nb[j]["lost"], nb[j]["out_of_order"]
        # sequence gaps count the lost messages and the ones overtaken by jitter (they arrive
        # later, older than the newest held, and are dropped as out of order): sent = rec + gaps
        assert 0.17 < (gaps - late) / (rec + gaps) < 0.23, nb[j]
        assert late > 0.2 * rec, nb[j]  # 100 +- 30 ms jitter at 100 Hz reorders a lot
        assert 90.0 < nb[j]["age_ms"]["p50"] < 140.0, nb[j]["age_ms"]  # 100 ms delay (+ tick grid, + losses)


def test_bursty_loss_of_the_same_mean(tmp_path):
    out = tmp_path / "bursty"
    s = swarm(out, *FAST, "sitl.radio.delay_ms=100", "sitl.radio.jitter_ms=30", "sitl.radio.burst_loss=0.2",
              "sitl.radio.burst_length=10", duration=120.0, timeout=400)  # fmt: skip
    assert s["max_pairwise_distance_m"] < 0.5, s["max_pairwise_distance_m"]
    radio = _radio(out)
    sent = sum(sum(ch["sent"] for ch in r["channels"].values()) for r in radio) if "channels" in radio[0] else None
    nb = _nb(out, 3)["neighbours"]["2"]
    assert nb["stale_ticks"] > 0, nb  # bursts of ~10 lost messages age the data visibly
    assert sent is None or sent > 0


def test_a_partition_that_splits_the_graph_then_heals(tmp_path):
    """Edge 2-3 (both directions) down for 5 s: {1, 2} and {3, 4, 5} are cut apart; the weights of
    the cut edge fade out and back in, and the swarm reaches rendezvous after the heal."""
    out = tmp_path / "partition"
    rule = "[{src = [2, 3], dst = [2, 3], partitions_s = [[20.0, 25.0]]}]"
    s = swarm(out, *FAST, f"sitl.radio.links={rule}", duration=120.0, timeout=400)
    assert s["max_pairwise_distance_m"] < 0.5, s["max_pairwise_distance_m"]
    b2, b3 = _nb(out, 2)["neighbours"], _nb(out, 3)["neighbours"]
    for nb in (b2["3"], b3["2"]):
        # 5 s at 100 Hz: ~0.5 s until faded out (fade_end_s), then ~450 ticks at weight 0
        assert 400 < nb["faded_out_ticks"] < 520, nb
        assert nb["lost"] > 450, nb
    # the other edges were fine (the first tick, before any message, counts as faded out)
    assert b2["1"]["faded_out_ticks"] <= 1 and b3["4"]["faded_out_ticks"] <= 1, (b2["1"], b3["4"])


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
