"""The fuzz harnesses (rdv_mav/fuzz, docs/fuzzing.md) without atheris: the committed corpus
(seeds and every minimised crash input) replays clean, a short seeded run of the structure-aware
mutator finds nothing and keeps memory flat, and the harnesses' checks catch a broken build."""

from __future__ import annotations

import math
from pathlib import Path
from random import Random

import pytest

from rdv_mav.fuzz import common as C
from rdv_mav.fuzz import frames as fr
from rdv_mav.fuzz.driver import seeded_run
from rdv_mav.fuzz.entries import ENTRIES, mutator_spec
from rdv_mav.fuzz.sequence import Chunk, Sequence, decode, encode, mutate

CORPUS = Path(__file__).resolve().parents[1] / "fuzz_corpus"  # tests/fuzz_corpus/, shared with rdv_mav/fuzz
CASES = sorted((e, p) for e in ENTRIES for p in (CORPUS / e).glob("*.bin"))
# inputs per entry point for the seeded run: a few seconds each on a quiet machine
SEEDED_RUNS = {"sitl": 150, "bridge_autopilot": 600, "bridge_neighbour": 600, "link_proxy": 1500,
               "tlog_reader": 4000, "config_reader": 800, "stream_parser": 3000}  # fmt: skip


@pytest.mark.parametrize("entry,path", CASES, ids=[f"{e}/{p.name}" for e, p in CASES])
def test_corpus_input_replays_clean(entry, path):
    ENTRIES[entry].run_one()(path.read_bytes())


def test_every_entry_has_a_corpus():
    for e in ENTRIES:
        assert list((CORPUS / e).glob("seed-*.bin")), f"no seeds for {e}: python -m rdv_mav.fuzz seeds"


@pytest.mark.parametrize("entry", sorted(SEEDED_RUNS))
def test_seeded_run_finds_nothing_and_memory_stays_flat(entry):
    rep = seeded_run(entry, SEEDED_RUNS[entry], seed=20261215)
    assert not rep.crashes, rep.crashes[0][1]
    assert rep.inputs == SEEDED_RUNS[entry]
    assert rep.rss_end_mb - rep.rss_after_warmup_mb < 16.0, rep.line()


def test_sequence_encoding_round_trips_and_any_bytes_decode():
    s = Sequence(7, [Chunk(1, b"abc"), Chunk(255, b""), Chunk(0, bytes(300))])
    assert decode(encode(s)) == s
    rnd = Random(3)
    for _ in range(200):
        decode(bytes(rnd.randrange(256) for _ in range(rnd.randrange(64))))  # never raises


def test_mutated_frames_are_resealed_with_valid_crc_and_signature():
    """The field editor keeps frames past the CRC and signature checks, so the fuzzer reaches
    the code behind them (the point of a structure-aware mutator)."""
    from rdv_mav.mavlink import dialect as mavlink
    from rdv_mav.mavlink.signing import Verifier

    rnd = Random(5)
    key = C.autopilot_key(2)
    ok = 0
    ver = Verifier({2: key})
    for k in range(300):
        msg = mavlink.MAVLink_attitude_quaternion_message(k, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3)
        f = fr.parse_frame(msg.pack(mavlink.MAVLink(None, srcSystem=2, srcComponent=1)))
        fr.edit_field(f, rnd)
        f.timestamp = 10_000_000_000 + k
        data = f.seal(key)
        C.decode_sent(data)  # raises on a bad CRC or length
        ok += ver.check(data)
    assert ok == 300


def test_mutator_output_differs_and_is_deterministic():
    spec = mutator_spec("bridge_autopilot")
    seed = spec.seeds[0]
    outs = {mutate(seed, 4096, k, spec) for k in range(50)}
    assert len(outs) > 40
    assert mutate(seed, 4096, 11, spec) == mutate(seed, 4096, 11, spec)


def _spinning_input() -> bytes:
    """Own telemetry with 30 rad/s of roll (K_omega 10 N m s: 300 N m asked for, the guard allows 100),
    then control ticks (lockstep SYSTEM_TIME)."""
    from rdv_mav.fuzz.seeds import Sender, _meta
    from rdv_mav.mavlink import dialect as mavlink

    snd = Sender(2, 1, None, lambda: 0)
    chunks = [Chunk(_meta(0), snd(mavlink.MAVLink_attitude_quaternion_message(1000, 1.0, 0.0, 0.0, 0.0, 30.0, 0.0, 0.0)))]
    for k in range(5):
        chunks.append(Chunk(_meta(0, True, 1), snd(mavlink.MAVLink_system_time_message(0, 1004 + 4 * k))))
    return encode(Sequence(16, chunks))  # lockstep, torque mode, flying


def test_harness_catches_a_setpoint_the_guard_did_not_clip(monkeypatch):
    from rdv_mav.bridge.tick import control

    run = ENTRIES["bridge_autopilot"].run_one()
    run(_spinning_input())  # the guard clips the torque: nothing to report

    def no_guard(tau, x, limits, stats):
        return tuple(tau), min(max(x, 0.0), 1.0), 0

    monkeypatch.setattr(control, "guard_torque", no_guard)
    with pytest.raises(C.Violation, match="torque"):
        run(_spinning_input())


def test_harness_catches_own_state_moved_by_a_stranger(monkeypatch):
    """The bridge drops autopilot messages from any address but the locked one; with that check
    broken (every address admitted and believed), the harness reports it."""
    from rdv_mav.bridge import links
    from rdv_mav.fuzz.seeds import Sender, _meta
    from rdv_mav.mavlink import dialect as mavlink

    snd = Sender(2, 1, None, lambda: 0)
    att = snd(mavlink.MAVLink_attitude_quaternion_message(1500, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    data = encode(Sequence(16, [Chunk(_meta(1), att)]))  # from another port of the autopilot's host
    run = ENTRIES["bridge_autopilot"].run_one()
    run(data)
    monkeypatch.setattr(links.AutopilotAuthority, "admit", lambda self, addr, now: True)
    monkeypatch.setattr(links.AutopilotAuthority, "believe", lambda self, addr, hb, now: (True, False))
    with pytest.raises(C.Violation, match="changed the bridge's own state"):
        run(data)


def test_sitl_harness_flies_and_catches_an_unchecked_setpoint(monkeypatch):
    from rdv_mav.fuzz.seeds import Sender, _meta, sitl_frames
    from rdv_mav.fuzz.sitl_entry import SitlHarness
    from sim import setpoints

    h = SitlHarness(4)  # PX4, unsigned, flying
    slot = h.s.slots[1]
    assert slot.ap.armed and not slot.vehicle.frozen
    snd = Sender(2, 191, None, lambda: 0)
    fast = sitl_frames(snd, 100, False, thrust=7.0)["setpoint"]  # thrust 7: out of range
    run = ENTRIES["sitl"].run_one()
    data = encode(Sequence(4, [Chunk(_meta(0, False, 1), fast)]))
    run(data)  # rejected (counted out of range): nothing held
    monkeypatch.setattr(setpoints, "attitude", _accept_anything)
    with pytest.raises(C.Violation, match="thrust"):
        run(data)
    assert math.isfinite(slot.vehicle.state[0])


def _accept_anything(slot, m, cfg):
    from sim.vehicle import Setpoint

    return Setpoint("rate", (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate), thrust=m.thrust)


def test_neighbour_harness_catches_a_lockout(monkeypatch):
    """The table's first row: one neighbour packet stamped an hour ahead. Rejected today (future
    tolerance); with that check off, the genuine sender is locked out and the harness says so."""
    import dataclasses

    from rdv_mav.bridge import measurement
    from rdv_mav.fuzz.common import T0_US
    from rdv_mav.fuzz.seeds import Sender, _meta, neighbour_frame

    future = neighbour_frame(Sender(1, 1, None, lambda: 0), 1, T0_US + 3_600_000_000, 5, (10.0, 0.0, -5.0))
    data = encode(Sequence(1, [Chunk(_meta(2, True, 1), future)]))
    run = ENTRIES["bridge_neighbour"].run_one()
    run(data)
    real = measurement.NeighbourLimits.from_config.__func__

    def lax(cls, cfg, rate):
        return dataclasses.replace(real(cls, cfg, rate), future_tolerance_us=10**13)

    monkeypatch.setattr(measurement.NeighbourLimits, "from_config", classmethod(lax))
    with pytest.raises(C.Violation, match="locked out"):
        run(data)


def test_stream_harness_catches_a_parser_without_crc_check(monkeypatch):
    """The serial/TCP stream parser drops a frame whose CRC does not match; with the check broken
    (every CRC accepted), the harness's independent checksum reports the frame it returned."""
    from rdv_mav.bridge.link import stream
    from rdv_mav.fuzz.seeds import stream_seeds

    run = ENTRIES["stream_parser"].run_one()
    frame = bytearray(decode(stream_seeds()["seed-clean"]).chunks[2].data)
    frame[-1] ^= 0x55  # a corrupted CRC
    bad = encode(Sequence(0, [Chunk(0, bytes(frame))]))
    run(bad)  # the parser drops it as garbage: nothing to report
    monkeypatch.setattr(stream, "_crc", lambda data, extra: int.from_bytes(bytes(frame[-2:]), "little"))
    with pytest.raises(C.Violation, match="wrong CRC"):
        run(bad)


def test_stream_harness_catches_a_parse_that_depends_on_the_cut(monkeypatch):
    """A parser that forgets a partial frame between reads loses every frame a read cut in two;
    the harness compares the cut stream's parse with the whole stream's and reports it."""
    from rdv_mav.bridge.link import stream
    from rdv_mav.fuzz.seeds import stream_seeds

    run = ENTRIES["stream_parser"].run_one()
    cut = stream_seeds()["seed-cut"]
    run(cut)
    feed = stream.StreamParser.feed

    def forgetful(self, data):
        out = feed(self, data)
        self._skip(len(self.buf))
        self.buf.clear()
        return out

    monkeypatch.setattr(stream.StreamParser, "feed", forgetful)
    with pytest.raises(C.Violation, match="depends on how the stream was cut"):
        run(cut)
