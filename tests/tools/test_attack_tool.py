"""tools/attack_table.py's forged-source sender: a datagram it sends "from" another port arrives
from that port (so the forged rows of the attack table really meet the address checks), and what
it sends by its own socket arrives from its own. Real sockets on 127.0.0.1; needs root (raw socket)."""

from __future__ import annotations

import socket
import sys

import pytest

from tests.sitl_harness import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import attack_table  # noqa: E402


def test_forged_source_port_is_what_the_receiver_sees():
    if not attack_table.can_forge():
        pytest.skip("no raw socket: not root")
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    claimed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    claimed.bind(("127.0.0.1", 0))  # the genuine peer's port, held so nobody else takes it
    s = attack_table.Sender()
    try:
        port = rx.getsockname()[1]
        s.send(b"forged frame", port, forged_from=claimed.getsockname()[1])
        data, addr = rx.recvfrom(2048)
        assert data == b"forged frame" and addr == claimed.getsockname()
        s.send(b"own", port)
        data, addr = rx.recvfrom(2048)
        assert data == b"own" and addr == s.udp.getsockname() != claimed.getsockname()
    finally:
        s.close()
        rx.close()
        claimed.close()


def test_every_row_names_its_signing_and_a_known_attack():
    assert {"future_1h", "u_3e38", "position_1e300", "hb_hold", "attitude", "commands_unsigned", "replay_unsigned",
            "commands_signed", "replay_signed"} <= set(attack_table.ROWS)  # fmt: skip
    for name, (signed, fn, forged, sent, then) in attack_table.ROWS.items():
        assert callable(fn) and isinstance(signed, bool) and isinstance(forged, bool) and sent and then, name
