"""The link impairment model (rdv_mav.link): each impairment's statistics (seeded), determinism,
independent streams, config/flag validation, and its use in the SITL's simulated radio
(in-process lockstep runs with a loopback client that relays one message per tick)."""

from __future__ import annotations

import argparse
import math
import re
import statistics
import struct
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from rdv_mav.config import ConfigError
from rdv_mav.config.reader import Table
from rdv_mav.link.config import parse_links
from rdv_mav.link.impairment import (
    GilbertElliott,
    ImpairedChannel,
    ImpairmentSpec,
    corrupt_packet,
    derive_seed,
)
from rdv_mav.link.spec import (
    add_impairment_flags,
    fields_from_flags,
    merge_spec,
    parse_link_policy,
    read_spec_fields,
)
from rdv_mav.mavlink.fastcodec import msgid_v2
from rdv_mav.scenarios.load import load_scenario
from sim.config import parse_sitl
from sim.responder import HoverResponder
from sim.server import Sitl
from sim.transport import LoopbackTransport
from tests.conftest import PAPER

G = 9.80665


def feed(spec: ImpairmentSpec, n: int, dt: float = 0.001, seed: int = 1, size: int = 20):
    """Submit ``n`` packets (payload = index) every ``dt`` s; ``(channel, [(index, t_sent, t_delivered, bytes)])``."""
    ch = ImpairedChannel(spec, seed)
    out = []
    for k in range(n):
        t = k * dt
        pkt = k.to_bytes(4, "little") + bytes(size - 4)
        for td, p in ch.submit(t, pkt):
            out.append((k, t, td, p))
    return ch, out


def runs_of_losses(delivered: set[int], n: int) -> list[int]:
    runs, cur = [], 0
    for k in range(n):
        if k in delivered:
            if cur:
                runs.append(cur)
            cur = 0
        else:
            cur += 1
    return runs + ([cur] if cur else [])


def heartbeat_frames(n: int) -> list[bytes]:
    m = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    m.robust_parsing = True
    return [m.heartbeat_encode(2, 12, 129, k, 4).pack(m) for k in range(n)]


def parse_all(data: bytes) -> list[str]:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return [m.get_type() for m in (p.parse_buffer(data) or [])]


# --- the model ------------------------------------------------------------------------------------
def test_ideal_link_delivers_at_once_unchanged():
    ch, out = feed(ImpairmentSpec(), 100)
    assert [(k, td, p[:4]) for k, t, td, p in out] == [(k, k * 0.001, k.to_bytes(4, "little")) for k in range(100)]
    assert ch.counters.sent == ch.counters.delivered == 100 and ch.counters.lost() == 0


def test_fixed_delay_and_uniform_jitter():
    _, out = feed(ImpairmentSpec(delay_s=0.1), 50)
    assert all(td - t == pytest.approx(0.1, abs=1e-12) for _, t, td, _ in out)
    ch, out = feed(ImpairmentSpec(delay_s=0.1, jitter_s=0.03), 20000)
    d = [td - t for _, t, td, _ in out]
    assert len(d) == 20000 and min(d) >= 0.07 - 1e-12 and max(d) <= 0.13 + 1e-12
    assert min(d) < 0.0705 and max(d) > 0.1295  # the whole interval is used
    assert statistics.fmean(d) == pytest.approx(0.1, abs=0.0006)  # sigma of the mean: 0.12 ms
    assert statistics.pstdev(d) == pytest.approx(0.03 / math.sqrt(3), rel=0.03)
    assert ch.counters.out_of_order > 5000  # independent jitter at 1 kHz reorders, as netem does


def test_normal_jitter_clipped_at_zero():
    _, out = feed(ImpairmentSpec(delay_s=0.1, jitter_s=0.01, jitter_distribution="normal"), 20000)
    d = [td - t for _, t, td, _ in out]
    assert statistics.fmean(d) == pytest.approx(0.1, abs=0.0003)
    assert statistics.pstdev(d) == pytest.approx(0.01, rel=0.03)
    _, out = feed(ImpairmentSpec(delay_s=0.001, jitter_s=0.01, jitter_distribution="normal"), 2000)
    d = [td - t for _, t, td, _ in out]
    assert min(d) == 0.0 and sum(x == 0.0 for x in d) > 800  # ~46 % would be negative: clipped


def test_iid_loss_rate_and_short_runs():
    n = 20000
    ch, out = feed(ImpairmentSpec(loss=0.2), n)
    rate = 1 - len(out) / n
    assert abs(rate - 0.2) < 0.015  # 5 sigma = 0.014
    assert ch.counters.lost_random == n - len(out)
    runs = runs_of_losses({k for k, *_ in out}, n)
    assert statistics.fmean(runs) == pytest.approx(1 / 0.8, rel=0.06)  # geometric runs, mean 1.25


def test_gilbert_elliott_mean_loss_and_burst_length():
    ge = GilbertElliott.from_mean(0.2, 5.0)
    assert ge.p_bad_to_good == pytest.approx(0.2) and ge.p_good_to_bad == pytest.approx(0.05)
    assert ge.mean_loss == pytest.approx(0.2)
    n = 100000
    ch, out = feed(ImpairmentSpec(gilbert_elliott=ge), n)
    rate = 1 - len(out) / n
    assert abs(rate - 0.2) < 0.02
    runs = runs_of_losses({k for k, *_ in out}, n)
    assert statistics.fmean(runs) == pytest.approx(5.0, rel=0.08)
    assert ch.counters.lost_burst == n - len(out) and ch.counters.lost_random == 0
    # an explicit chain with loss in both states
    ge2 = GilbertElliott(0.1, 0.3, 0.05, 0.5)
    _, out = feed(ImpairmentSpec(gilbert_elliott=ge2), n)
    assert abs((1 - len(out) / n) - ge2.mean_loss) < 0.01
    assert ge2.mean_loss == pytest.approx(0.75 * 0.05 + 0.25 * 0.5)


def test_duplicates_are_identical_copies_with_own_jitter():
    n = 20000
    ch, out = feed(ImpairmentSpec(delay_s=0.05, jitter_s=0.01, duplicate=0.1), n)
    per = Counter(k for k, *_ in out)
    assert set(per.values()) <= {1, 2} and len(per) == n
    dups = [k for k, c in per.items() if c == 2]
    assert abs(len(dups) / n - 0.1) < 0.012 and ch.counters.duplicated == len(dups)
    by = {}
    for k, _, td, p in out:
        by.setdefault(k, []).append((td, p))
    assert all(a[1] == b[1] and a[0] != b[0] for a, b in (by[k] for k in dups))


def test_reorder_holds_packets_back_so_later_ones_overtake():
    n = 10000
    ch, out = feed(ImpairmentSpec(delay_s=0.01, reorder=0.05, reorder_delay_s=0.02), n)
    d = Counter(round((td - t) * 1e3, 6) for _, t, td, _ in out)
    assert set(d) == {10.0, 30.0}
    assert abs(d[30.0] / n - 0.05) < 0.01 and ch.counters.reordered == d[30.0]
    order = [k for k, *_ in sorted(out, key=lambda e: (e[2], e[0]))]
    assert order != sorted(order) and ch.counters.out_of_order > 0.9 * ch.counters.reordered


def test_preserve_order_makes_a_fifo_link():
    ch, out = feed(ImpairmentSpec(delay_s=0.1, jitter_s=0.03, preserve_order=True), 2000)
    times = [td for *_, td, _ in ((k, t, td, p) for k, t, td, p in out)]
    assert times == sorted(times) and ch.counters.out_of_order == 0
    with pytest.raises(ValueError, match="FIFO link cannot reorder"):
        ImpairmentSpec(reorder=0.1, reorder_delay_s=0.01, preserve_order=True)


def test_corruption_makes_the_mavlink_crc_fail():
    frames = heartbeat_frames(300)
    ch = ImpairedChannel(ImpairmentSpec(corrupt=1.0), 3)
    for f in frames:
        ((_, g),) = ch.submit(0.0, f)
        assert len(g) == len(f) and sum(a != b for a, b in zip(f, g)) == 1
        assert parse_all(g) == ["BAD_DATA"], "a corrupted frame must not parse"
        assert parse_all(f) == ["HEARTBEAT"]
    assert ch.counters.corrupted == 300
    # a datagram of several frames: exactly one of them is hit
    bundle = b"".join(frames[:4])
    for u in (0.0, 0.3, 0.6, 0.999):
        assert sorted(parse_all(corrupt_packet(bundle, u))) == ["BAD_DATA", "HEARTBEAT", "HEARTBEAT", "HEARTBEAT"]
    # anything else: one byte anywhere
    junk = bytes(range(50))
    assert sum(a != b for a, b in zip(junk, corrupt_packet(junk, 0.42))) == 1
    _, out = feed(ImpairmentSpec(corrupt=0.25), 20000)
    assert abs(sum(p[4:] != bytes(16) or p[:4] != k.to_bytes(4, "little") for k, _, _, p in out) / 20000 - 0.25) < 0.015


def test_bandwidth_serialises_packets_and_the_queue_limit_drops():
    # 100-byte packets at 8 kbit/s: 0.1 s each on the wire
    ch = ImpairedChannel(ImpairmentSpec(bandwidth_bps=8000.0, delay_s=0.01), 0)
    got = [ch.submit(0.0, bytes(100)) for _ in range(5)]
    assert [round(g[0][0], 9) for g in got] == [0.11, 0.21, 0.31, 0.41, 0.51]
    assert ch.counters.queued_bandwidth == 4
    assert ch.submit(2.0, bytes(100))[0][0] == pytest.approx(2.11)  # the queue drained meanwhile
    ch = ImpairedChannel(ImpairmentSpec(bandwidth_bps=8000.0, queue_limit_s=0.25), 0)
    got = [ch.submit(0.0, bytes(100)) for _ in range(6)]
    assert [len(g) for g in got] == [1, 1, 1, 0, 0, 0]  # waits 0, 0.1, 0.2; 0.3 > 0.25 dropped
    assert ch.counters.lost_queue == 3
    # throughput = bandwidth under overload
    ch, out = feed(ImpairmentSpec(bandwidth_bps=80_000.0), 3000, dt=0.001, size=20)  # offered 160 kbit/s
    assert (out[-1][2] - out[0][2]) == pytest.approx(2999 * 20 * 8 / 80_000.0, rel=1e-9)


def test_partition_loses_packets_sent_during_it_and_in_flight_across_it():
    spec = ImpairmentSpec(delay_s=0.1, partitions=((1.0, 2.0),))
    ch, out = feed(spec, 3000)  # 0 .. 3 s
    sent = {k for k, *_ in out}
    t_sent = [k * 0.001 for k in sent]
    assert not [t for t in t_sent if 0.9 - 1e-9 <= t < 2.0 - 1e-9]  # in flight at 1.0 s, or sent while down
    assert not [td for _, _, td, _ in out if 1.0 <= td < 2.0]
    assert len(sent) == 3000 - 1100 and ch.counters.lost_partition == 1100
    with pytest.raises(ValueError, match="0 <= t_start < t_end"):
        ImpairmentSpec(partitions=((2.0, 1.0),))


def test_same_seed_same_output_other_seed_differs():
    spec = ImpairmentSpec(delay_s=0.05, jitter_s=0.02, loss=0.1, gilbert_elliott=GilbertElliott.from_mean(0.1, 3),
                          duplicate=0.05, reorder=0.05, reorder_delay_s=0.03, corrupt=0.05, bandwidth_bps=1e6)  # fmt: skip
    a = feed(spec, 3000, seed=11)
    b = feed(spec, 3000, seed=11)
    c = feed(spec, 3000, seed=12)
    assert a[1] == b[1] and a[0].counters == b[0].counters
    assert a[1] != c[1]


def test_each_channel_has_its_own_stream():
    spec = ImpairmentSpec(delay_s=0.05, jitter_s=0.02, loss=0.2)
    alone = ImpairedChannel(spec, derive_seed(5, "sitl.radio", 1, 2))
    ref = [alone.submit(k * 0.004, b"x" * 30) for k in range(500)]
    # the same link among others, submissions interleaved with theirs
    chans = {(i, j): ImpairedChannel(spec, derive_seed(5, "sitl.radio", i, j)) for i in range(1, 5) for j in range(1, 5) if i != j}
    got = []
    for k in range(500):
        for key, ch in chans.items():
            r = ch.submit(k * 0.004, b"x" * 30)
            if key == (1, 2):
                got.append(r)
    assert got == ref
    assert derive_seed(5, "sitl.radio", 1, 2) != derive_seed(5, "sitl.radio", 2, 1) != derive_seed(6, "sitl.radio", 2, 1)


def test_common_random_numbers_make_more_loss_lose_a_superset():
    base = dict(delay_s=0.02, jitter_s=0.01)
    _, lo = feed(ImpairmentSpec(loss=0.1, **base), 5000, seed=4)
    _, hi = feed(ImpairmentSpec(loss=0.3, **base), 5000, seed=4)
    kept_lo, kept_hi = {k for k, *_ in lo}, {k for k, *_ in hi}
    assert kept_hi < kept_lo
    # and the survivors keep their delays
    d_lo = {k: td for k, _, td, _ in lo}
    assert all(d_lo[k] == td for k, _, td, _ in hi)


specs = st.builds(
    ImpairmentSpec,
    delay_s=st.floats(0, 0.3),
    jitter_s=st.floats(0, 0.1),
    jitter_distribution=st.sampled_from(["uniform", "normal"]),
    loss=st.floats(0, 1),
    gilbert_elliott=st.one_of(st.none(), st.builds(GilbertElliott, st.floats(0, 1), st.floats(0.01, 1), st.floats(0, 1), st.floats(0, 1))),
    duplicate=st.floats(0, 1),
    corrupt=st.floats(0, 1),
    bandwidth_bps=st.sampled_from([0.0, 1e4, 1e6]),
    partitions=st.lists(st.tuples(st.floats(0, 5), st.floats(0.001, 2)).map(lambda p: (p[0], p[0] + p[1])), max_size=3).map(tuple),
    preserve_order=st.booleans(),
)  # fmt: skip


@settings(max_examples=150, deadline=None, derandomize=True)
@given(spec=specs, gaps=st.lists(st.floats(0, 0.05), min_size=1, max_size=200), seed=st.integers(0, 2**32))
def test_counters_add_up_and_nothing_arrives_early(spec, gaps, seed):
    ch = ImpairedChannel(spec, seed)
    t = 0.0
    n_out = 0
    for k, g in enumerate(gaps):
        t += g
        pkt = bytes([k % 256]) * (1 + k % 40)
        out = ch.submit(t, pkt)
        assert len(out) <= 2
        for td, p in out:
            assert td >= t and math.isfinite(td) and len(p) == len(pkt)
            assert not any(t1 <= td < t2 for t1, t2 in spec.partitions)
        n_out += len(out)
    c = ch.counters
    assert c.sent == len(gaps) and c.delivered == n_out
    assert c.sent == c.delivered - c.duplicated + c.lost()


# --- specs from config tables and flags -------------------------------------------------------------------
def table(data: dict) -> Table:
    return Table(data, "t", "x.toml")


def test_table_keys_carry_units_and_merge_field_by_field():
    f = read_spec_fields(table({"delay_ms": 100, "jitter_ms": 30, "loss": 0.2, "bandwidth_kbps": 64, "partitions_s": [[5, 10]],
                                "burst_loss": 0.2, "burst_length": 4, "reorder": 0.1, "reorder_delay_ms": 20}))  # fmt: skip
    spec = merge_spec([f], "x")
    assert spec.delay_s == 0.1 and spec.jitter_s == 0.03 and spec.bandwidth_bps == 64000 and spec.partitions == ((5.0, 10.0),)
    assert spec.gilbert_elliott == GilbertElliott.from_mean(0.2, 4) and spec.reorder_delay_s == 0.02
    later = merge_spec([f, read_spec_fields(table({"loss": 0.0, "burst_loss": 0}))], "x")
    assert later.loss == 0 and later.gilbert_elliott is None and later.delay_s == 0.1  # the rest kept


def test_rules_pick_links_and_later_rules_win():
    t = Table({"delay_ms": 10, "links": [{"src": [1, 2], "dst": "*", "loss": 0.5},
                                         {"src": 2, "dst": 3, "loss": 0.1, "partitions_s": [[1, 2]]}]}, "sitl.radio", "x.toml")  # fmt: skip
    pol = parse_link_policy(t, 5)
    t.done()
    assert pol.spec_for(3, 2) == ImpairmentSpec(delay_s=0.01)
    assert pol.spec_for(1, 2) == ImpairmentSpec(delay_s=0.01, loss=0.5)
    assert pol.spec_for(2, 3) == ImpairmentSpec(delay_s=0.01, loss=0.1, partitions=((1.0, 2.0),))


@pytest.mark.parametrize(
    "sets, pattern",
    [
        (["sitl.radio.loss=1.5"], r"sitl\.radio\.loss = 1\.5: must be a probability in \[0, 1\]"),
        (["sitl.radio.delay_ms=-1"], r"sitl\.radio\.delay_ms = -1(\.0)?: must be >= 0"),
        (["sitl.radio.delay=100"], r"sitl\.radio\.delay: unknown key \(did you mean 'sitl\.radio\.delay_ms'\?\)"),
        (["sitl.radio.partitions_s=[[5, 3]]"], r"partitions_s = \[\[5, 3\]\]: entry 1 \(\[5, 3\]\): need 0 <= t_start < t_end"),
        (["sitl.radio.partitions_s=[5, 3]"], r"partitions_s.*expected \[t_start, t_end\]"),
        (["sitl.radio.burst_loss=0.2"], r"burst_loss = 0\.2: needs burst_length"),
        (["sitl.radio.burst_loss=0.6", "sitl.radio.burst_length=1"], r"burst_loss = 0\.6: mean loss 0\.6 with mean burst length 1 packets is impossible.*use a burst length >= 1\.5"),
        (["sitl.radio.burst_loss=0.2", "sitl.radio.burst_length=5", "sitl.radio.gilbert_elliott={p_good_to_bad=0.1, p_bad_to_good=0.5}"], r"either burst_loss \+ burst_length or gilbert_elliott"),
        (["sitl.radio.gilbert_elliott={p_good_to_bad=0.1}"], r"sitl\.radio\.gilbert_elliott\.p_bad_to_good: required key is missing"),
        (["sitl.radio.jitter_distribution='gauss'"], r"jitter_distribution = 'gauss': must be one of 'uniform', 'normal'"),
        (["sitl.radio.reorder=0.1"], r"sitl\.radio \(link 1 -> 2\): reorder = 0\.1 needs reorder_delay_ms > 0"),
        (["sitl.radio.queue_limit_ms=5"], r"queue_limit_ms needs bandwidth_kbps > 0"),
        (["sitl.radio.links=[{src=6, loss=0.1}]"], r"sitl\.radio\.links\.1\.src = 6: expected a vehicle id 1\.\.5"),
        (["sitl.radio.links=[{src=1, lost=0.1}]"], r"sitl\.radio\.links\.1\.lost: unknown key \(did you mean 'sitl\.radio\.links\.1\.loss'\?\)"),
        (["sitl.radio.links=[{src=2, dst=3, reorder=0.2}]"], r"link 2 -> 3, rules 1\): reorder = 0\.2 needs reorder_delay_ms"),
    ],
)  # fmt: skip
def test_bad_radio_config_is_rejected_naming_the_key(sets, pattern):
    with pytest.raises(ConfigError) as e:
        parse_sitl(load_scenario(PAPER, sets))
    msg = str(e.value)
    assert "\n" not in msg and re.search(pattern, msg.replace(" (from --set)", "")), msg


def flags(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_impairment_flags(p)
    return p.parse_args(list(argv))


def test_flags_parse_per_direction_and_errors_name_the_flag():
    a = flags("--delay-ms", "100", "--jitter-ms", "30", "--burst-loss", "0.2:5", "--up-loss", "0.1", "--partition", "5:10",
              "--partition", "20:21", "--down-reorder", "0.1:15", "--down-gilbert-elliott", "0.1:0.5")  # fmt: skip
    both, up, down = (fields_from_flags(a, p, "cmd") for p in ("", "up-", "down-"))
    spec_up = merge_spec([both, up], "up")
    assert spec_up.delay_s == 0.1 and spec_up.loss == 0.1 and spec_up.partitions == ((5.0, 10.0), (20.0, 21.0))
    assert spec_up.gilbert_elliott == GilbertElliott.from_mean(0.2, 5)
    spec_down = merge_spec([both, down], "down")
    assert spec_down.reorder == 0.1 and spec_down.reorder_delay_s == 0.015 and spec_down.gilbert_elliott == GilbertElliott(0.1, 0.5)
    for argv, pattern in [
        (["--loss", "2"], r"cmd: --loss 2: must be a probability in \[0, 1\]"),
        (["--up-delay-ms", "-5"], r"cmd: --up-delay-ms -5: must be >= 0"),
        (["--loss", "lots"], r"--loss lots: expected a number"),
        (["--burst-loss", "0.2"], r"--burst-loss 0\.2: expected MEAN:BURSTLEN"),
        (["--partition", "3:1"], r"--partition 3:1: .*need 0 <= t_start < t_end"),
        (["--down-reorder", "0.1"], r"--down-reorder 0\.1: expected P:MS"),
        (["--jitter-dist", "pareto"], r"--jitter-dist pareto: must be one of"),
        (["--loss", "nan"], r"--loss nan: expected a number"),
    ]:
        a = flags(*argv)
        with pytest.raises(ConfigError, match=pattern):
            for p in ("", "up-", "down-"):
                fields_from_flags(a, p, "cmd")


def test_links_file_is_checked_whole():
    raw = {"links": {"ap": {"listen": "127.0.0.1:0", "to": "127.0.0.1:14540", "seed": 3, "delay_ms": 20,
                            "up": {"loss": 0.1}, "down": {"partitions_s": [[1, 2]]}},
                     "other": {"to": "h:1"}}}  # fmt: skip
    links = parse_links(raw, "f.toml")
    ap = links["ap"]
    assert ap.listen == ("127.0.0.1", 0) and ap.to == ("127.0.0.1", 14540) and ap.seed == 3
    assert merge_spec([ap.both, ap.up], "x") == ImpairmentSpec(delay_s=0.02, loss=0.1)
    bad = {"links": {"ap": {"to": "127.0.0.1:14540"}, "b": {"to": "nowhere", "up": {"loss": 0.1}}}}
    with pytest.raises(ConfigError, match=r"f\.toml: links\.b\.to = 'nowhere': expected HOST:PORT"):
        parse_links(bad, "f.toml")
    with pytest.raises(ConfigError, match=r"links\.ap\.up\.los: unknown key \(did you mean 'links\.ap\.up\.loss'\?\)"):
        parse_links({"links": {"ap": {"up": {"los": 0.1}}}}, "f.toml")


# --- the SITL's simulated radio --------------------------------------------------------------------------
RELAY_ID = 252  # NAMED_VALUE_INT: time_boot_ms = tick it was sent at, value = sender's slot


class RadioResponder(HoverResponder):
    """Hovers; with every tick's setpoint it also sends one relayed message (before the setpoint,
    as the bridge does) and records every relayed message it receives: (receiver, sender, sent at
    ms, received at tick ms)."""

    def __init__(self, sysids, thrust):
        super().__init__(sysids, thrust, warmup=30)
        self.relay = [mavlink.MAVLink(None, srcSystem=s, srcComponent=191) for s in sysids]
        self.got: list[tuple[int, int, int, int | None]] = []
        self.raw: list[bytes] = []

    def __call__(self, i, data):
        out, pending, tick = [], [], None
        k = 0
        while k + 12 <= len(data) and data[k] == 0xFD:
            ln = 12 + data[k + 1] + (13 if data[k + 2] & 1 else 0)
            f = bytes(data[k : k + ln])
            k += ln
            mid = msgid_v2(f)
            if mid == RELAY_ID:
                t_ms, src = struct.unpack_from("<Ii", f[10 : 10 + f[1]].ljust(18, b"\0"))
                pending.append((src, t_ms))
                self.raw.append(f)
                continue
            if mid == 2:  # SYSTEM_TIME: the tick marker, last in the tick's bundle
                tick = int.from_bytes(f[10 : 10 + f[1]].ljust(12, b"\0")[8:12], "little")
                m = self.relay[i]
                out.append(m.named_value_int_encode(tick, b"rdv", i).pack(m))
            out.extend(self._one(i, f))
        self.got.extend((i, s, t, tick) for s, t in pending)
        return out


def radio_run(*sets: str, seed: int = 1, duration: float = 4.0):
    # the SYSTEM_TIME stream off (as the bridge does in lockstep): only the tick marker remains
    sets = ("disturbances.enabled=false", "sitl.streams_hz.SYSTEM_TIME=0", f"sitl.radio.relay_msgids=[{RELAY_ID}]", *sets)
    sc = load_scenario(PAPER, list(sets))
    cfg = parse_sitl(sc)
    r = RadioResponder([v.system_id for v in sc.vehicles], sc.vehicle.mass_kg * G / sc.vehicle.max_thrust_N)
    tr = LoopbackTransport(sc.n, r, lambda i: (cfg.host, cfg.offboard_port_base + i))
    summary = Sitl(sc, cfg, clock="lockstep", seed=seed, duration_s=duration, transport=tr, log=lambda m: None).run()
    assert summary["release_time_s"] == 10.0
    # after the release, delivered inside a tick's bundle (recv is None only for the last, unmarked burst)
    post = [(i, s, t - 10000, rx - 10000) for i, s, t, rx in r.got if t >= 10000 and rx is not None]
    return post, summary, r


EDGES = [(0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 2), (3, 4), (4, 3)]  # the paper's path graph, directed


def test_radio_default_is_one_tick_and_lossless():
    post, summary, _ = radio_run()
    assert Counter(rx - t for _, _, t, rx in post) == Counter({4: len(post)})
    per = Counter((s, i) for i, s, _, _ in post)
    assert set(per) == set(EDGES) and len(set(per.values())) == 1 and per[(0, 1)] >= 999
    v2 = summary["vehicles"][1]["radio"]
    assert v2["impaired"] is False and v2["in"]["lost_random"] == 0 and set(v2["links_in"]) == {"1", "3"}


def test_radio_delay_jitter_loss_in_simulated_time_and_counters():
    post, summary, _ = radio_run("sitl.radio.delay_ms=100", "sitl.radio.jitter_ms=30", "sitl.radio.loss=0.2")
    delays = [rx - t for _, _, t, rx in post]
    assert min(delays) >= 72 and max(delays) <= 132  # first 4 ms tick at or after 70..130 ms
    assert statistics.fmean(delays) == pytest.approx(102, abs=1.5)  # +2 ms: rounded up to a tick on average
    # sent in the first 3.8 s after the release (250 Hz ticks, 8 directed edges): all arrived or lost by the end
    rate = 1 - sum(1 for *_, t, _ in post if t < 3800) / (8 * 950)
    assert abs(rate - 0.2) < 0.025  # 5 sigma
    for v in summary["vehicles"]:
        r = v["radio"]
        assert r["impaired"] and r["in"]["sent"] == r["in"]["delivered"] + r["in"]["lost_random"]
        # delivered = scheduled; "pending" were still in the air at the end; radio_relayed includes the warm-up
        assert v["counters"]["radio_relayed"] >= r["in"]["delivered"] - r["pending"] > 0
    total_lost = sum(v["radio"]["in"]["lost_random"] for v in summary["vehicles"])
    assert abs(total_lost / sum(v["radio"]["in"]["sent"] for v in summary["vehicles"]) - 0.2) < 0.03


def test_radio_latency_ticks_is_the_floor():
    post, _, _ = radio_run("sitl.radio.latency_ticks=3", "sitl.radio.delay_ms=2")
    assert set(rx - t for *_, t, rx in post) == {12}
    post, _, _ = radio_run("sitl.radio.delay_ms=10")
    assert set(rx - t for *_, t, rx in post) == {12}  # 10 ms: the third tick


def test_radio_partition_splits_the_graph_then_heals():
    split = "sitl.radio.links=[{src=[1,2], dst=[3,4,5], partitions_s=[[1,2]]}, {src=[3,4,5], dst=[1,2], partitions_s=[[1,2]]}]"
    post, summary, _ = radio_run(split)
    cross = [(i, s, t, rx) for i, s, t, rx in post if {i, s} == {1, 2}]
    inside = [(i, s, t, rx) for i, s, t, rx in post if {i, s} != {1, 2}]
    assert not [e for e in cross if 1000 - 4 <= e[2] < 2000]  # sent during, or in flight at 1 s
    assert not [e for e in cross if 1000 <= e[3] < 2000]
    assert [e for e in cross if e[2] >= 2000] and [e for e in cross if e[2] < 996]  # before and healed after
    assert len(inside) == 6 * 999 and all(rx - t == 4 for *_, t, rx in inside)
    assert summary["vehicles"][2]["radio"]["links_in"]["2"]["lost_partition"] == 251  # 996..1996 ms, one per tick
    assert summary["vehicles"][2]["radio"]["links_in"]["4"]["lost_partition"] == 0


def test_radio_is_deterministic_per_seed_and_corrupts_for_the_receiver():
    sets = ("sitl.radio.delay_ms=20", "sitl.radio.jitter_ms=10", "sitl.radio.burst_loss=0.2", "sitl.radio.burst_length=4",
            "sitl.radio.duplicate=0.05", "sitl.radio.corrupt=0.1")  # fmt: skip
    a, sa, ra = radio_run(*sets, seed=7, duration=2.0)
    b, sb, rb = radio_run(*sets, seed=7, duration=2.0)
    c, _, _ = radio_run(*sets, seed=8, duration=2.0)
    assert a == b and ra.raw == rb.raw
    assert [v["radio"] for v in sa["vehicles"]] == [v["radio"] for v in sb["vehicles"]]
    assert a != c
    corrupted = sum(v["radio"]["in"]["corrupted"] for v in sa["vehicles"])
    pending = sum(v["radio"]["pending"] for v in sa["vehicles"])
    assert corrupted > 50 and sum(v["radio"]["in"]["duplicated"] for v in sa["vehicles"]) > 20
    # every delivered corrupted frame fails the receiver's CRC check; the others decode
    kinds = Counter(tuple(parse_all(f)) for f in ra.raw)
    assert set(kinds) == {("NAMED_VALUE_INT",), ("BAD_DATA",)}
    assert corrupted - pending <= kinds[("BAD_DATA",)] <= 2 * corrupted  # duplicated copies are corrupted too
