"""Signing against an insider (issue 19): a frame signed with a genuine key but stamped far ahead
of the receiver's clock is rejected as ``future`` and never advances the stream (attack 2, the
primitive); a timestamp save that fails is counted and retried, never raised into the sender's
loop, and uses a temporary file of its own; a second process signing with the same key is refused
at start with the holder's pid (attack 6)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rdv_mav.mavlink import dialect as mavlink
from rdv_mav.mavlink.signing import (
    FUTURE_WINDOW,
    KeyFileError,
    KeyLock,
    Signer,
    TimestampStore,
    Verifier,
    write_key,
)
from tests.conftest import ROOT

K2 = bytes(range(32))
NOW_US = 1_800_000_000 * 1_000_000


def _hb() -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
    return mav.heartbeat_encode(18, 8, 0, 0, 0).pack(mav)


def test_a_genuinely_signed_future_frame_is_rejected_and_the_stream_goes_on():
    v = Verifier({2: K2})
    clock = [NOW_US]
    genuine = Signer(K2, 0, lambda: clock[0])
    assert v.check(genuine.sign(_hb()), clock[0])
    insider = Signer(K2, 0, lambda: 0, start=2**47 - 2)  # the same key, timestamp 2^47-1
    assert not v.check(insider.sign(_hb()), clock[0])
    assert v.rejected["future"] == 1 and v.rejected["replayed"] == 0
    for _ in range(1394):  # every later genuine frame is taken (before the fix: all "replayed")
        clock[0] += 4000
        assert v.check(genuine.sign(_hb()), clock[0])
    assert v.accepted == 1395 and sum(v.rejected.values()) == 1


def test_the_future_bound_is_half_a_second_of_the_receivers_clock():
    v = Verifier({2: K2})
    edge = Signer(K2, 0, lambda: NOW_US + FUTURE_WINDOW * 10)  # exactly the window ahead: taken
    assert v.check(edge.sign(_hb()), NOW_US)
    v2 = Verifier({2: K2})
    past = Signer(K2, 0, lambda: NOW_US + FUTURE_WINDOW * 10 + 10)  # one unit more: future
    assert not v2.check(past.sign(_hb()), NOW_US) and v2.rejected["future"] == 1
    assert FUTURE_WINDOW * 10 == 500_000


class _FailingStore(TimestampStore):
    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.fail = True
        self.tries = 0

    def save(self, ts: int) -> None:
        self.tries += 1
        if self.fail:
            raise OSError(28, "No space left on device")
        super().save(ts)


def test_a_failed_timestamp_save_is_counted_and_retried_never_raised(tmp_path, caplog):
    key = write_key(tmp_path / "vehicle1.key")
    store = _FailingStore(key)
    clock = [NOW_US]
    s = Signer(K2, 0, lambda: clock[0], store=store)
    for _ in range(3 * 250):  # 3 s at 250 Hz: signing goes on, a retry every second of timestamps
        clock[0] += 4000
        assert s.sign(_hb())[2] & 1
    assert s.save_errors == store.tries == 3  # the first frame, then once a second
    assert "No space left on device" in (s.save_error or "") and "the flight goes on" in caplog.text
    store.fail = False
    clock[0] += 1_000_000
    s.sign(_hb())
    assert TimestampStore(key).load() == s.last and s.save_errors == 3
    assert s.save() and s.counts()["save_errors"] == 3


def test_a_save_the_os_refuses_does_not_raise(tmp_path):
    """A real OS error, also for root (who writes into read-only folders): the timestamp file's name is
    taken by a directory, so the rename onto it fails."""
    key = write_key(tmp_path / "k" / "vehicle1.key")
    s = Signer.for_realtime(key, 0, lambda: NOW_US)
    Path(str(key) + ".timestamp").mkdir()
    s.sign(_hb())
    assert s.save() is False and s.save_errors >= 1 and "directory" in s.save_error.lower(), s.save_error
    assert not any(p.name.endswith(".tmp") or ".tmp" in p.name for p in (tmp_path / "k").iterdir())  # nothing left over


def test_saves_use_a_temporary_file_no_other_writer_uses(tmp_path):
    key = write_key(tmp_path / "vehicle1.key")
    fixed = Path(str(key) + ".timestamp.tmp")
    fixed.mkdir()  # the old fixed name taken (another process's save in progress): no effect
    TimestampStore(key).save(12345)
    assert TimestampStore(key).load() == 12345
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vehicle1.key", "vehicle1.key.timestamp", "vehicle1.key.timestamp.tmp"]


HOLDER = textwrap.dedent("""
    import sys, time
    from rdv_mav.mavlink.signing import Signer
    s = Signer.for_realtime(sys.argv[1], 0, lambda: int(time.time() * 1e6))
    print("locked", flush=True)
    sys.stdin.readline()
""")


def test_a_second_process_signing_with_the_same_key_is_refused_at_start(tmp_path):
    key = write_key(tmp_path / "vehicle1.key")
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(key)], cwd=ROOT, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(KeyFileError, match=rf"in use by another process \(pid {holder.pid}\)"):
            Signer.for_realtime(key, 0, lambda: NOW_US)
    finally:
        holder.stdin.close()
        holder.wait(10)
    s = Signer.for_realtime(key, 0, lambda: NOW_US)  # the holder is gone: the lock is free
    assert s.lock is not None and s.lock.fd is not None
    assert KeyLock(key).path.read_text().strip() == str(os.getpid())
