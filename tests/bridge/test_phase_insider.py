"""The start agreement and the land requests against one insider key (issue 19, attacks 1, 3, 4, 5)
as pure logic: RDV_PHASE frames built with pymavlink and signed with the project's own Signer,
fed to a bridge's PhaseLink (signature, checks, agreement) and its FlightPlan."""

from __future__ import annotations

from rdv_mav.bridge.autopilot import Px4Adapter
from rdv_mav.bridge.supervisor.agreement import FlightPhase, PhaseLink, StartAgreement
from rdv_mav.bridge.supervisor.facts import Facts
from rdv_mav.bridge.supervisor.flight import FlightPlan, PhaseConfig
from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.signing import Signer, Verifier

S = 1_000_000
T0 = 1_800_000_000 * S  # Unix µs: realtime, the shared clock is the signing clock
SYSIDS = (11, 12, 13)
OP = 250
KEYS = {11: bytes(range(32)), 12: bytes(range(1, 33)), 13: bytes(range(2, 34)), OP: bytes(range(3, 35))}


def _frame(sysid, t_us, start_us=0, ready=0, confirmed=0, land_seq=0, vid=None, phase=4, run_id=0, land_origin=0,
           flags=None):  # fmt: skip
    vid = SYSIDS.index(sysid) + 1 if vid is None and sysid in SYSIDS else (0 if vid is None else vid)
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=191)
    fl = (ready >> (vid - 1) & 1) | ((confirmed >> (vid - 1) & 1) << 1) if flags is None and vid else (flags or 0)
    data = mav.rdv_phase_encode(t_us, start_us, ready, confirmed, land_seq, vid, phase, fl, run_id, land_origin).pack(mav)
    data = Signer(KEYS[sysid], 0, lambda: t_us).sign(data)
    return data, mavlink.MAVLink(None).parse_buffer(data)[0]


def _bridge(vid, n=3, neighbours=None, **cfg):
    """Bridge ``vid``'s agreement, phase link (signed, keys of its neighbours and the operator) and plan."""
    a = StartAgreement(n, vid, neighbours)
    keys = {SYSIDS[j - 1]: KEYS[SYSIDS[j - 1]] for j in a.neighbours} | {OP: KEYS[OP]}
    pc = PhaseConfig(enabled=True, start_lead_s=3.0, **cfg)
    link = PhaseLink(a, SYSIDS[:n], OP, verifier=Verifier(keys), run_id=pc.run_id, max_message_age_s=pc.max_message_age_s,
                     max_start_ahead_s=pc.max_start_ahead_s)
    plan = FlightPlan(pc, Px4Adapter(), a)
    return a, link, plan


def _hovering(plan, now_s):
    """The plan flown to WAIT_START (ready) at ``now_s``."""
    f = Facts()
    f.system_status = 3
    f.sys_status(0xFFFF | (1 << 28), 0xFFFF | (1 << 28))
    f.home_alt_m, f.z_m, f.custom_mode = 150.0, 0.0, 0
    plan.step(now_s - 2, f)
    f.armed = True
    plan.step(now_s - 1, f)
    f.z_m = -5.0
    plan.step(now_s, f)
    assert plan.phase == FlightPhase.WAIT_START
    return f


def test_a_forged_all_ready_all_confirmed_mask_from_one_key_starts_nobody():
    """Attack 1: vehicle 2's key says every vehicle is ready and confirmed while 3 is still climbing.
    Before: 1 and 2 handed over at the forged start and 3's own confirmed bit was set."""
    now = T0 + 100 * S
    a1, l1, p1 = _bridge(1)
    f1 = _hovering(p1, now / S)
    a3, l3, _ = _bridge(3)
    start = now + 3_500_000
    forged = _frame(12, now + 1000, start, 0b111, 0b111)
    assert l1.message(*forged, now + 2000) and l3.message(*_frame(12, now + 1000, start, 0b111, 0b111), now + 2000)
    # bridge 3: a claim about itself is never taken; counted against vehicle 2
    assert not a3.ready and not a3.own_confirmed and a3.ready_mask == 0b010 and a3.false_claims == {2: 1}
    # bridge 1: vehicle 3's bits from vehicle 2 are hearsay about a direct neighbour: not counted (2 may
    # speak for itself only: its own confirmation of the forged start counts, nothing else)
    assert a1.ready_mask == 0b011 and not a1.confirmed and a1.missing() == ([3], [1, 3])
    for k in range(1, 100):
        t = now / S + 0.1 * k
        acts = p1.step(t, f1)
        assert all(x.kind not in ("handover", "stream") for x in acts), (t, acts)
    assert p1.phase == FlightPhase.WAIT_START and p1.handover_s is None
    assert a1.report()["said"]["2"]["ready_mask"] == 0b111  # carried, attributed to vehicle 2


def test_the_start_needs_every_direct_neighbours_own_word_and_comes_at_once_when_given():
    now = T0 + 100 * S
    a1, l1, p1 = _bridge(1)
    f1 = _hovering(p1, now / S)
    start = a1.start_us  # now + 3 s
    t = now + 10_000
    assert l1.message(*_frame(12, t, start, 0b011, 0), t)
    assert not a1.confirmed
    assert l1.message(*_frame(13, t + 1000, start, 0b111, 0b100), t + 1000)  # 3 ready: 1 confirms, 3 confirmed
    assert a1.own_confirmed and a1.confirmed_mask == 0b101
    assert l1.message(*_frame(12, t + 2000, start, 0b111, 0b111), t + 2000)
    assert a1.confirmed and not a1.due(start - 1) and a1.due(start)
    assert any(x.kind == "handover" for x in p1.step(start / S, f1)) and p1.phase == FlightPhase.RUN


def test_on_a_line_graph_hearsay_about_a_far_vehicle_can_only_confirm_early_never_start():
    """1 - 2 - 3: 1 hears of 3 only through 2. A lying 2 can make 1 confirm; 1 still hands over only
    when 2 (its one neighbour) has confirmed itself, and an honest 2 confirms only on 3's own word."""
    now = T0 + 100 * S
    a1, l1, p1 = _bridge(1, neighbours=(2,))
    _hovering(p1, now / S)
    a2 = StartAgreement(3, 2, (1, 3))
    a2.propose(now, 3 * S)
    a2.merge(1, a1.start_us, a1.ready_mask, a1.confirmed_mask)
    assert not a2.own_confirmed  # 3 not heard: the honest 2 does not confirm
    assert l1.message(*_frame(12, now + 10, a2.start_us, a2.ready_mask, a2.confirmed_mask), now + 10)
    assert not a1.confirmed and a1.missing()[0] == [3]
    lie = _frame(12, now + 20, a2.start_us, 0b111, 0b101)  # 2 claims 3 ready (hearsay), does not confirm itself
    assert l1.message(*lie, now + 20) and a1.own_confirmed and not a1.due(a1.start_us + 10 * S)


def test_a_start_beyond_the_configured_lead_or_in_the_past_is_refused_with_its_reason(caplog):
    """Attack 4: a start an hour ahead was taken (the group hovered and landed with a misleading reason)."""
    now = T0 + 100 * S
    a1, l1, p1 = _bridge(1, max_start_ahead_s=8.0)
    f1 = _hovering(p1, now / S)
    assert not l1.message(*_frame(12, now + 1, now + 3600 * S, 0b010, 0), now + 1)
    assert l1.drops["start_ahead"] == 1 and a1.start_us == now + 3 * S
    assert l1.message(*_frame(12, now + 2000, now - 1, 0b010, 0), now + 2000)  # earlier than ours: not adopted
    late = now + 5 * S  # our start (now + 3 s) has passed: a later one that has passed too is refused
    assert not l1.message(*_frame(12, late, now + 4 * S, 0b010, 0), late) and l1.drops["start_past"] == 1
    assert "start_ahead" in caplog.text and "max_start_ahead_s" in caplog.text
    assert l1.message(*_frame(12, late + 1000, late + 8 * S, 0b010, 0), late + 1000)  # within the bound: taken
    assert a1.start_us == late + 8 * S
    # the agreement timeout names what was missing
    p1.step(now / S + 61, f1)  # (agree_timeout_s 60)
    assert p1.phase == FlightPhase.LAND and "not ready: [3]" in p1.timeline[-1]["why"]


def test_a_start_heard_after_the_hand_over_changes_nothing_and_is_counted():
    now = T0 + 100 * S
    a1, l1, p1 = _bridge(1)
    f1 = _hovering(p1, now / S)
    start = a1.start_us
    for k, sysid in enumerate((12, 13)):
        assert l1.message(*_frame(sysid, now + k * 1000, start, 0b111, 0b111), now + k * 1000)
    p1.step(start / S, f1)
    assert p1.phase == FlightPhase.RUN and a1.frozen
    later = start + 2 * S
    assert l1.message(*_frame(12, later - 100, later + 3 * S, 0b111, 0b010), later)
    assert a1.start_us == start and a1.late_starts == 1
    assert p1.report()["start_s"] == start / S and p1.report()["agreement"]["late_starts"] == 1


def test_a_land_request_of_another_run_or_older_than_the_bound_is_refused_even_by_a_fresh_bridge():
    """Attack 3: two frames of `rdv-mav land` from run A, replayed 6.5 s later, landed run B."""
    now = T0 + 100 * S
    run_a = [_frame(OP, now + k * 200_000, land_seq=1, run_id=1111) for k in range(2)]
    later = now + 6_500_000
    a, link, plan = _bridge(1, run_id=2222)  # run B, a fresh (restarted) bridge: no stream seen yet
    assert not any(link.message(*f, later) for f in run_a)
    assert link.drops["other_run"] == 2 and not plan.land_requested()
    a, link, plan = _bridge(1, run_id=1111)  # the same run id: the age bound refuses it
    assert not any(link.message(*f, later) for f in run_a) and link.drops["old"] == 2
    fresh = _frame(OP, later - 50_000, land_seq=1, run_id=1111)
    assert link.message(*fresh, later) and plan.land_requested()


def test_land_seq_65535_from_a_vehicle_key_lands_attributed_and_does_not_saturate_the_operator():
    """Attack 5: the summary said land_requests 0 and, max-merged, later operator requests were no-ops."""
    now = T0 + 100 * S
    a1, l1, p1 = _bridge(1)
    f1 = _hovering(p1, now / S)
    assert l1.message(*_frame(12, now + 1000, land_seq=65535, land_origin=2), now + 1000)
    acts = p1.step(now / S + 0.1, f1)
    assert acts[0].kind == "stop" and p1.phase == FlightPhase.LAND
    assert "land request 65535 from vehicle 2" in p1.timeline[-1]["why"]
    assert l1.message(*_frame(13, now + 2000, land_seq=65535), now + 2000)  # 3 claims the operator asked: a relay
    assert l1.message(*_frame(OP, now + 3000, land_seq=1), now + 3000)  # the operator's own first request still counts
    assert a1.land.operator_seq == 1
    assert l1.counts()["land_requests"] == {"vehicle 2": 1, "relayed by vehicle 3": 1, "operator": 1}
    assert p1.report()["land"]["own"] == {"2": 65535}
    # a vehicle cannot speak for a third one's land request
    assert not l1.message(*_frame(12, now + 4000, land_seq=7, land_origin=3), now + 4000) and l1.drops["bounds"] == 1


def test_an_honest_bridge_relays_only_the_operators_own_request():
    now = T0 + 100 * S
    a1, l1, _ = _bridge(1)
    l1.message(*_frame(12, now + 1000, land_seq=900, land_origin=2), now + 1000)
    l1.message(*_frame(13, now + 2000, land_seq=800), now + 2000)
    mav = mavlink.MAVLink(None, srcSystem=11, srcComponent=191)
    m = mavlink.MAVLink(None).parse_buffer(PhaseLink.encode(mav, a1, FlightPhase.LAND, 1, now, 5))[0]
    assert (m.land_seq, m.land_origin, m.run_id) == (0, 0, 5)
    l1.message(*_frame(OP, now + 3000, land_seq=2), now + 3000)
    m = mavlink.MAVLink(None).parse_buffer(PhaseLink.encode(mav, a1, FlightPhase.LAND, 1, now, 5))[0]
    assert m.land_seq == 2
