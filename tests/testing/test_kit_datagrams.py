"""What the kit's links send a client: each MAVLink frame in its own UDP datagram, as PX4 and
ArduPilot send them (autopilot-facts §1.6; the SITL hands the link its whole tick burst in-process,
D180), impaired frame by frame; a pymavlink ``udpin`` client reads every one, in order."""

from __future__ import annotations


def test_one_frame_per_datagram_and_pymavlink_reads_them_all(rdv_sim):
    sim = rdv_sim(personality="px4", seed=1)
    conn = sim.connect(1)
    got: list[tuple[str, int]] = []

    def drain(t: float) -> None:
        while (m := conn.recv_match(blocking=False)) is not None:
            got.append((m.get_type(), m.get_seq()))

    sim.every(0.02, drain)
    sim.advance(2.0)
    drain(sim.t)
    want = [(r.msg_type, r.seq) for r in sim.capture.from_vehicle.timeline()]
    assert len(want) > 500  # PX4's default streams, ~420 messages/s
    assert got == want
    assert [r.seq for r in sim.capture_at_vehicle.from_vehicle.timeline()] == [s for _, s in want]  # nothing lost
    assert sim.link(1).datagrams_down == len(want)  # one frame per datagram, as the autopilots send
    assert max(sum(r.t_s == t for r in sim.capture.from_vehicle.timeline()) for t in (1.0, 1.5, 2.0)) > 3  # bursts


def test_frames_are_impaired_one_by_one(rdv_sim):
    """20 % random loss drops about a fifth of the frames, not whole tick bursts: the ticks that
    still deliver something outnumber what losing whole bursts would leave."""
    sim = rdv_sim(personality="px4", seed=3)
    sim.link(1).set(loss=0.2, direction="down")
    sim.advance(4.0)
    sent = sim.capture_at_vehicle.from_vehicle.timeline()
    got = sim.capture.from_vehicle.timeline()
    assert 0.15 < 1 - len(got) / len(sent) < 0.25
    ticks_sent = {r.t_s for r in sent}
    ticks_got = {r.t_s for r in got}
    multi = {t for t in ticks_sent if sum(r.t_s == t for r in sent) >= 4}  # ticks with 4+ frames
    assert len(multi) > 50
    assert len(multi & ticks_got) / len(multi) > 0.95  # per burst, 20 % of these would be empty
