"""Bridge pure logic: fading, extrapolation, the neighbour table's sequence rules, the guard."""

from __future__ import annotations

import math

import pytest

from rdv_mav.bridge.guard import (
    FLAG_CLIPPED,
    FLAG_NONFINITE,
    GuardLimits,
    GuardStats,
    guard_rate,
    guard_torque,
)
from rdv_mav.bridge.measurement import (
    BridgeMeasurement,
    NeighbourSample,
    NeighbourTable,
    extrapolate,
    fade_weight,
)
from rdv_mav.geometry import quat_to_rot

G = 9.80665


def test_fade_is_smooth_and_monotone():
    ws = [fade_weight(a / 1000, 0.1, 0.5) for a in range(0, 700)]
    assert ws[:101] == [1.0] * 101 and ws[500:] == [0.0] * 200
    assert all(b <= a for a, b in zip(ws, ws[1:]))
    # C1: the slope goes to zero at both ends of the fade
    assert abs(fade_weight(0.1001, 0.1, 0.5) - 1.0) < 1e-6 and fade_weight(0.4999, 0.1, 0.5) < 1e-6
    assert fade_weight(0.3, 0.1, 0.5) == pytest.approx(0.5)


def test_extrapolation_matches_the_point_mass_model():
    q = (math.cos(0.2), math.sin(0.2), 0.0, 0.0)
    nb = NeighbourSample(2, 1_000_000, 7, (1.0, 2.0, -3.0), (0.5, 0.0, -1.0), q, (0.0, 0.0, 0.0), 19.0, 0.0)
    m = extrapolate(nb, 1_010_000, 2.0, G, 0.2)
    R = quat_to_rot(q)
    a = (-19.0 / 2.0 * R[2], -19.0 / 2.0 * R[5], G - 19.0 / 2.0 * R[8])
    dt = 0.01
    for k in range(3):
        assert m.position_m[k] == pytest.approx(nb.position_m[k] + nb.velocity_mps[k] * dt + 0.5 * a[k] * dt * dt, abs=1e-12)
        assert m.velocity_mps[k] == pytest.approx(nb.velocity_mps[k] + a[k] * dt, abs=1e-12)
    # never beyond max_extrapolation_s, never backwards
    assert extrapolate(nb, 9_000_000, 2.0, G, 0.2).velocity_mps[0] == pytest.approx(0.5 + a[0] * 0.2)
    assert extrapolate(nb, 900_000, 2.0, G, 0.2).position_m == nb.position_m


def _s(vid, seq, t=0, x=0.0):
    return NeighbourSample(vid, t, seq, (x, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 19.6, 0.0)


def test_neighbour_table_rejects_duplicates_old_unknown_and_nonfinite():
    t = NeighbourTable([2, 4])
    T = 4000  # one message per 4 ms tick, stamped on the shared clock
    assert t.offer(_s(2, 10, 10 * T)) and not t.offer(_s(2, 10, 10 * T)) and not t.offer(_s(2, 9, 9 * T))
    assert t.offer(_s(2, 13, 13 * T)) and t.stats[2].lost == 2
    assert not t.offer(_s(2, 14, 13 * T))  # a stamp not newer than the held one is not news
    assert not t.offer(_s(3, 1, T)) and t.unknown_sender == 1
    assert not t.offer(_s(4, 1, T, x=float("nan"))) and t.stats[4].malformed == 1
    assert t.offer(_s(4, 2**32 - 1, T)) and t.offer(_s(4, 0, 2 * T))  # sequence wraps
    assert t.stats[4].lost == 0 and t.stats[4].sender_restarts == 0
    st = t.stats[2]
    assert (st.received, st.duplicates, st.out_of_order) == (2, 1, 2)


def test_a_restarted_neighbour_is_accepted_again_and_counted():
    t = NeighbourTable([2])
    assert t.offer(_s(2, 5000, 20_000_000))
    assert t.offer(_s(2, 0, 25_000_000))  # its bridge restarted: seq from 0, later stamp
    assert t.offer(_s(2, 1, 25_004_000))
    st = t.stats[2]
    assert (st.received, st.sender_restarts, st.lost, st.out_of_order) == (3, 1, 0, 0)


def test_stale_neighbour_fades_out_and_back():
    bm = BridgeMeasurement(1, [2], mass_kg=2.0, gravity_mps2=G, fade_start_s=0.1, fade_end_s=0.5,
                           max_extrapolation_s=0.2, with_own_velocity=False)  # fmt: skip
    bm.own.t_att_us = bm.own.t_pos_us = 0
    bm.table.offer(_s(2, 1, t=0, x=3.0))
    fades = []
    for t_ms in (0, 100, 300, 500, 800):
        inp, used = bm.build(t_ms * 1000)
        fades.append(used[0][2])
        assert len(inp.neighbours) == (1 if used[0][2] > 0 else 0)
    assert fades == [1.0, 1.0, pytest.approx(0.5), 0.0, 0.0]
    bm.table.offer(_s(2, 2, t=800_000, x=3.0))
    inp, used = bm.build(810_000)
    assert used[0][2] == 1.0 and inp.neighbours[0].fade == 1.0
    assert bm.table.stats[2].faded_out_ticks == 2 and bm.table.stats[2].stale_ticks == 3


LIM = GuardLimits(max_rate_radps=5.0, thrust_min=0.05, thrust_max=0.95, max_torque_Nm=20.0, hover_thrust=0.49)


def test_guard_clips_and_replaces_nonfinite_with_hover():
    st = GuardStats()
    assert guard_rate((1.0, -2.0, 0.5), 0.5, LIM, st) == ((1.0, -2.0, 0.5), 0.5, 0)
    r, t, f = guard_rate((9.0, -9.0, 0.0), 1.2, LIM, st)
    assert r == (5.0, -5.0, 0.0) and t == 0.95 and f == FLAG_CLIPPED
    for bad in (float("nan"), float("inf"), -float("inf")):
        assert guard_rate((bad, 0.0, 0.0), 0.5, LIM, st) == ((0.0, 0.0, 0.0), 0.49, FLAG_NONFINITE)
        assert guard_rate((0.0, 0.0, 0.0), bad, LIM, st)[2] == FLAG_NONFINITE
        assert guard_torque((0.0, bad, 0.0), 0.5, LIM, st) == ((0.0, 0.0, 0.0), 0.49, FLAG_NONFINITE)
    assert guard_torque((30.0, -30.0, 1.0), 0.0, LIM, st) == ((20.0, -20.0, 1.0), 0.05, FLAG_CLIPPED)
    assert st.nonfinite == 9 and st.clipped == 2
