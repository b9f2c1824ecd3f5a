"""MAVLink objects in memory: pack (advancing the sequence) and parse (counting rejects)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    pass
from protocol.mavlink.constants import MAVLinkMessage
from protocol.mavlink.signing import (
    _StrictSigningMAVLink,
    signing_timestamp,
)


def new_mavlink(system_id: int, component_id: int) -> mavlink2.MAVLink:
    """A MAVLink 2 packer/parser with no file: pack with `encode`, parse with `decode`.

    Robust parsing is on, so malformed bytes come out as BAD_DATA messages instead of exceptions.
    Its parser rejects nothing until `enable_signing` is called.
    """
    mav = _StrictSigningMAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def encode(mav: mavlink2.MAVLink, msg: MAVLinkMessage) -> bytes:
    """Pack one message with `mav`'s identity (and signature when signing), advancing its sequence number.

    `msg.pack` alone does not advance `mav.seq` (only `MAVLink.send` does); receivers use the sequence
    to count drops, so it must move.
    """
    if mav.signing.sign_outgoing:
        # The spec wants timestamps tied to wall time (so a restarted sender is not taken for a replay).
        mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp())
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(buf)
    return buf


def encode_all(mav: mavlink2.MAVLink, msgs: Iterable[MAVLinkMessage]) -> bytes:
    """Pack several messages back to back (one UDP datagram may carry several MAVLink packets)."""
    return b"".join(encode(mav, m) for m in msgs)


class Decoded(NamedTuple):
    """What one datagram held."""

    messages: list[MAVLinkMessage]
    """the good messages, in order."""
    bad: int
    """garbage, truncated or CRC-failed packets."""
    rejected_signature: int
    """packets dropped by the signing check (unsigned, wrong key, replayed timestamp)."""
    unknown: int = 0
    """packets with a message id the dialect does not know. Dropped: pymavlink returns them before it
    checks either the CRC or the signature, so nothing about them is verified."""


def decode(mav: mavlink2.MAVLink, data: bytes) -> Decoded:
    """Parse one datagram; never raises.

    Datagram semantics: bytes left over from a truncated packet are dropped (counted bad) rather than
    kept for the next datagram, so one bad datagram cannot corrupt the next good one.
    """
    bad = 0
    try:
        parsed = mav.parse_buffer(data) or []
    except Exception:  # robust parsing turns MAVError into BAD_DATA; anything else is still garbage
        parsed = []
        bad += 1
    msgs, bad, rejected, unknown = sort_parsed(parsed, bad)
    if mav.buf_len() > 0:
        bad += 1
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False
    return Decoded(msgs, bad, rejected, unknown)




def sort_parsed(parsed: list[MAVLinkMessage], bad: int = 0) -> Decoded:
    """What a parser returned, sorted: messages, garbage (BAD_DATA), bad signatures, unknown ids (another
    dialect, such as ArduPilot's own EKF_STATUS_REPORT: not ours to read)."""
    msgs: list[MAVLinkMessage] = []
    rejected = unknown = 0
    for m in parsed:
        if isinstance(m, mavlink2.MAVLink_bad_data):
            if "signature" in str(m.reason):
                rejected += 1
            else:
                bad += 1
        elif isinstance(m, mavlink2.MAVLink_unknown):
            unknown += 1
        else:
            msgs.append(m)
    return Decoded(msgs, bad, rejected, unknown)
