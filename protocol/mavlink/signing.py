"""MAVLink 2 message signing: key files, passphrase keys, a parser that rejects bad signatures."""

from __future__ import annotations

import hashlib
import os
import secrets
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    pass
from protocol.mavlink.constants import KEY_BYTES, SIGNING_EPOCH_UNIX_S, MAVLinkMessage


class _StrictSigningMAVLink(mavlink2.MAVLink):
    """pymavlink's MAVLink with a signature check that verifies the HMAC before touching timestamps.

    Stock `check_signature` records a packet's timestamp for its stream *before* comparing the
    signature, so one forged packet with a far-future timestamp makes every later genuine packet of
    that stream look like a replay. Here only verified packets move the stream's timestamp.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if key is None:
            return False
        digest = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not secrets.compare_digest(digest, bytes(msgbuf[-6:])):
            return False
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # replay
        if last is None and timestamp + 6000 * 1000 < self.signing.timestamp:
            return False  # a new stream more than 60 s behind our clock
        self.signing.stream_timestamps[stream] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        return True


def signing_timestamp(now_unix_s: float | None = None) -> int:
    """A MAVLink signing timestamp (10 us units since 2015-01-01 UTC) for a Unix time (default: now)."""
    t = time.time() if now_unix_s is None else now_unix_s
    return max(int((t - SIGNING_EPOCH_UNIX_S) * 100_000), 0)


def parse_key(data: bytes) -> bytes:
    """A 32-byte key from a key file's content: 32 raw bytes, or 64 hex characters (whitespace, `0x` ok)."""
    if len(data) == KEY_BYTES:
        return bytes(data)
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError as exc:
        raise ValueError("a signing key file holds 32 raw bytes or 64 hex characters") from exc
    if text.lower().startswith("0x"):
        text = text[2:]
    if len(text) != 2 * KEY_BYTES:
        raise ValueError(f"a signing key is 64 hex characters, got {len(text)} characters")
    try:
        return bytes.fromhex(text)
    except ValueError as exc:
        raise ValueError("a signing key file holds 32 raw bytes or 64 hex characters") from exc


def load_key(path: str | Path) -> bytes:
    """Read a signing key file (format: `parse_key`)."""
    return parse_key(Path(path).read_bytes())


def generate_key_file(path: str | Path) -> bytes:
    """Write a fresh random key to `path` as 64 hex characters and a newline (mode 0600); return it."""
    key = secrets.token_bytes(KEY_BYTES)
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(key.hex() + "\n")
    return key


def key_from_passphrase(passphrase: str) -> bytes:
    """The key MAVProxy derives from `signing setup <passphrase>`: SHA-256 of the UTF-8 passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def enable_signing(mav: mavlink2.MAVLink, key: bytes, *, link_id: int = 0, sign_outgoing: bool = True,
                   allow_unsigned: Callable[[mavlink2.MAVLink, int], bool] | None = None) -> None:
    """Sign what `mav` packs and make its parser check incoming signatures.

    Without `allow_unsigned` every unsigned or badly signed incoming message is rejected; with it,
    `allow_unsigned(mav, msg_id)` may let some through (e.g. RADIO_STATUS from a modem).
    `link_id` (0..255) tells this side's streams apart when several links share a key.
    """
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
    if not 0 <= link_id <= 255:
        raise ValueError(f"link_id must be in 0..255, got {link_id}")
    mav.signing.secret_key = bytes(key)
    mav.signing.link_id = link_id
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.timestamp = signing_timestamp()
    mav.signing.allow_unsigned_callback = allow_unsigned


def is_signed(msg: MAVLinkMessage) -> bool:
    """Whether a parsed message carried a signature (checked only if the parser had a key)."""
    return bool(getattr(msg, "_signed", False))


