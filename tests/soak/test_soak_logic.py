"""The soak's pure parts (rdv_mav/soak/): fault schedules, invariants on synthetic missions, growth."""

from __future__ import annotations

import json

import pytest

from rdv_mav.config.scenario import apply_overrides
from rdv_mav.soak import invariants, resources, schedule
from tests.sitl_harness import ROOT


def test_a_schedule_is_a_function_of_its_seed_and_stays_in_its_window():
    a = schedule.mission_faults(7, 3, (2.0, 25.0))
    assert a == schedule.mission_faults(7, 3, (2.0, 25.0))
    many = [schedule.mission_faults(s, 3, (2.0, 25.0)) for s in range(400)]
    assert any(m != a for m in many)
    rows = [f for m in many for f in m]
    assert {len(m) for m in many} == {0, 1, 2, 3}
    assert all(2.0 <= f["time_s"] <= 25.0 and 1 <= f["vehicle"] <= 3 for f in rows)
    assert {f["kind"] for f in rows} == set(schedule.DEFAULT_KINDS)
    for m in many:  # sorted, and at most one process fault per vehicle
        assert [f["time_s"] for f in m] == sorted(f["time_s"] for f in m)
        proc = [f["vehicle"] for f in m if f["kind"] in schedule.PROCESS_KINDS]
        assert len(proc) == len(set(proc))
    with pytest.raises(ValueError, match="choose from"):
        schedule.mission_faults(1, 3, (2.0, 25.0), ["meteor"])


def test_the_schedule_reaches_the_scenario_as_a_faults_table():
    rows = [{"time_s": 3.5, "vehicle": 2, "kind": "bridge_kill", "duration_s": 0.0},
            {"time_s": 9.0, "vehicle": 1, "kind": "stream_off", "duration_s": 2.5, "stream": "LOCAL_POSITION_NED"}]  # fmt: skip
    raw, _ = apply_overrides({}, [schedule.as_set(rows)])
    assert raw["faults"] == rows
    assert json.loads(json.dumps(raw["faults"])) == rows


def test_every_drawn_schedule_is_a_valid_faults_table():
    """What the soak draws, the scenario parser takes (kinds, keys and ranges agree)."""
    from rdv_mav.config.faults import parse_faults
    from rdv_mav.scenarios.load import load_scenario

    for seed in range(60):
        rows = schedule.mission_faults(seed, 3, (2.0, 25.0), tuple(schedule.KIND_DRAWS))
        sc = load_scenario(str(ROOT / "configs" / "small_quad_mission.toml"), [schedule.as_set(rows)] if rows else [])
        got = parse_faults(sc.raw, sc.n, sc.source)
        assert [(f.kind, f.vehicle, f.time_s) for f in got] == [(r["kind"], r["vehicle"], r["time_s"]) for r in rows]


def _truth(frames):
    """{t: [(vehicle, x, y, z, armed, mode)]} -> what invariants.read_truth gives."""
    return {t: [{"vehicle": v, "x": x, "y": y, "z": z, "armed": a, "mode": m} for v, x, y, z, a, m in rows]
            for t, rows in frames.items()}  # fmt: skip


def test_separation_counts_only_pairs_under_control():
    truth = _truth({
        0.0: [(1, 0, 0, -10, True, "OFFBOARD"), (2, 3, 0, -10, True, "OFFBOARD")],
        1.0: [(1, 0, 0, -10, True, "OFFBOARD"), (2, 0.5, 0, -10, True, "AUTO.LAND")],  # 2 is the failsafe's now
        2.0: [(1, 0, 0, -10, True, "GUIDED"), (2, 0.9, 0, -10, True, "GUIDED")],
    })  # fmt: skip
    c = invariants.separation(truth, 1.0, 0.2)
    assert c.ok and c.figures["closest_m"] == pytest.approx(0.9) and c.figures["pair"] == (1, 2)
    truth[2.0][1]["x"] = 0.55
    c = invariants.separation(truth, 1.0, 0.2)
    assert not c.ok and "0.550 m" in c.detail and "bound 0.600 m" in c.detail


def test_fence_fails_on_a_breach_report_or_on_ground_truth_outside():
    gf = {"enabled": True, "radius_m": 25.0, "altitude_max_m": 25.0, "breach": None}
    inside = _truth({0.0: [(1, 20, 0, -10, True, "OFFBOARD")], 1.0: [(1, 40, 0, -30, False, "LAND")]})
    assert invariants.fence(inside, {"bridge1": {"geofence": gf}}, 0.2).ok
    out = _truth({0.0: [(1, 25.3, 0, -10, True, "OFFBOARD")]})
    assert not invariants.fence(out, {"bridge1": {"geofence": gf}}, 0.2).ok
    tripped = {"bridge1": {"geofence": {**gf, "breach": {"kind": "speed"}}}}
    c = invariants.fence(inside, tripped, 0.2)
    assert not c.ok and "breached" in c.detail


def test_landed_disarmed_and_exits():
    v = {"vehicle": 1, "armed": False, "crashed": False, "mode": "LAND",
         "final_state": {"velocity_ned_mps": [0.0, 0.0, 0.0]}}  # fmt: skip
    assert invariants.landed_and_disarmed({"vehicles": [v]}).ok
    assert not invariants.landed_and_disarmed({"vehicles": [{**v, "armed": True}]}).ok
    assert not invariants.landed_and_disarmed(None).ok
    launch = {"children": {"sitl": 0, "bridge1": 0, "bridge2": -9}, "faults": [{"killed": "bridge2"}], "stopped_by": None}
    assert invariants.exits(launch).ok
    launch["children"]["bridge1"] = 1
    assert not invariants.exits(launch).ok


def test_growth_is_judged_after_the_warm_up():
    s = resources.Series("bridge 1", [(t, 50_000 if t < 20 else 60_000, 12) for t in range(0, 60)])
    g = resources.growth(s, 20.0)
    assert g is not None and g["rss_growth"] == 0.0 and resources.flat(g)  # the warm-up jump is not judged
    s.samples = [(t, 60_000 + 200 * t, 12) for t in range(0, 60)]  # +200 kB/s: a leak
    g = resources.growth(s, 20.0)
    assert g["rss_growth"] > 0.10 and not resources.flat(g)
    s.samples = [(t, 60_000, 12 + (t > 40)) for t in range(0, 60)]  # one more socket: within the slack
    assert resources.flat(resources.growth(s, 20.0))
    assert resources.growth(resources.Series("short", [(t, 1, 1) for t in range(10)]), 20.0) is None


def test_a_bridge_that_never_ticked_has_nothing_to_replay_but_one_that_claims_ticks_must(tmp_path):
    """A restarted bridge that found the autopilot landing the vehicle ran no tick (summary ticks 0); one
    killed during its take-off left no summary and no tick record: neither is a replay violation. A
    bridge whose summary claims ticks while its tlog holds none is one."""
    for name, summary in (("bridge1-restart1", {"counters": {"ticks": 0}}), ("bridge2", None),
                          ("bridge3", {"counters": {"ticks": 250}})):  # fmt: skip
        d = tmp_path / name
        d.mkdir()
        (d / "bridge.tlog").write_bytes(b"")
        (d / "run_config.json").write_text("{}")
        if summary is not None:
            (d / "summary.json").write_text(json.dumps(summary))
    c = invariants.replays(tmp_path)
    assert not c.ok and c.detail.startswith("bridge3:"), c.detail
    assert c.figures["tlogs"] == {"bridge1-restart1": {"ticks": 0, "mismatches": 0}, "bridge2": {"ticks": 0, "mismatches": 0}}
