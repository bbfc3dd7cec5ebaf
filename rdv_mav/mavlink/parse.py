"""One datagram through a pymavlink parser, the same way for the bridge and the SITL.

pymavlink's ``MAVLink.parse_buffer`` keeps a byte buffer across calls (a stream parser). A
datagram is a whole unit: what one datagram leaves unparsed must not be glued to the next one
(a forged half-frame would otherwise combine with a genuine frame), so the parser's buffer state
is reset before each datagram. That reset touches pymavlink's private fields (``buf``,
``buf_index``, ``expected_length``, ``have_prefix_error``; pymavlink 2.4.50 is pinned), which is
why it lives here once. pymavlink raises on some malformed input even with ``robust_parsing``: the
exception's type is returned for the caller to count, never raised.
"""

from __future__ import annotations

from typing import Any, NamedTuple

HEADER_LEN_V1 = 6  # pymavlink's dialect constant (the same in every dialect module)


class Parsed(NamedTuple):
    messages: list[Any]  # pymavlink messages, BAD_DATA and MAVLink_unknown included
    truncated: bool  # bytes left over after the last whole frame
    error: str | None  # the exception type pymavlink raised (the datagram's messages are then lost)


def parse_datagram(parser: Any, data: bytes) -> Parsed:
    """Parse one datagram with ``parser`` (a pymavlink ``MAVLink`` with ``robust_parsing``)."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = HEADER_LEN_V1 + 2  # what MAVLink.__init__ sets: a fresh parser
    parser.have_prefix_error = False
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception as e:  # hostile input: any pymavlink failure is a counted drop
        return Parsed([], False, type(e).__name__)
    return Parsed(msgs, len(parser.buf) - parser.buf_index > 0, None)
