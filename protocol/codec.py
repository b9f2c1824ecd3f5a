"""The one codec: bytes <-> messages, with validation and typed errors; never an untyped exception.

`decode` raises only `ProtocolError`, whose `kind` says what was wrong (services count rejections by
kind): malformed (not JSON / not a blob), schema (missing or mistyped field), range (value out of
its range), non_finite (NaN or inf), version (another schema version), oversized, checksum.
"""

from __future__ import annotations

import struct
import zlib
from typing import Literal, TypeVar

import msgspec

from protocol.messages import (
    Experience,
    Invalid,
    Message,
    NonFinite,
    PlannerView,
    SensorSquare,
    UrgencyMap,
    WeightsHeader,
)

ErrorKind = Literal["malformed", "schema", "range", "non_finite", "version", "oversized", "checksum"]
ERROR_KINDS: tuple[ErrorKind, ...] = ("malformed", "schema", "range", "non_finite", "version", "oversized",
                                      "checksum")

M = TypeVar("M", bound=Message)

MAX_JSON_BYTES = 64 * 1024
"""Default cap on a JSON message (lists of up to 250 UAVs fit several times over)."""
MAX_GRID_JSON_BYTES = 4 * 1024 * 1024
"""Cap for messages carrying a grid (a 512 x 512 float64 grid in base64 is 2.8 MB)."""
MAX_WEIGHTS_BYTES = 64 * 1024 * 1024
_GRID_TYPES: tuple[type[Message], ...] = (SensorSquare, Experience, UrgencyMap, PlannerView)
_WEIGHTS_MAGIC = b"UMW1"
_encoder = msgspec.json.Encoder()
_decoders: dict[type[Message], msgspec.json.Decoder[Message]] = {}


class _Versioned(msgspec.Struct):
    """Just the schema version of a message (unknown fields ignored), read when a payload fails to decode."""

    schema_version: int = 1


_version_decoder = msgspec.json.Decoder(_Versioned)


class ProtocolError(ValueError):
    """A payload that is not a valid message of the expected type."""

    def __init__(self, kind: ErrorKind, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind: ErrorKind = kind
        self.detail = detail


def max_bytes(cls: type[Message]) -> int:
    return MAX_GRID_JSON_BYTES if cls in _GRID_TYPES else MAX_JSON_BYTES


def encode(msg: Message) -> bytes:
    """JSON bytes of a message (already valid: messages check themselves when built)."""
    return _encoder.encode(msg)


def decode(data: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Parse and validate `data` as a `cls`; raises ProtocolError and nothing else."""
    raw = bytes(data)
    limit = max_bytes(cls)
    if len(raw) > limit:
        raise ProtocolError("oversized", f"{cls.__name__} payload of {len(raw)} bytes exceeds {limit}")
    dec = _decoders.get(cls)
    if dec is None:
        dec = _decoders[cls] = msgspec.json.Decoder(cls)
    try:
        msg = dec.decode(raw)
    except msgspec.DecodeError as err:
        kind = _kind_of(err)
        # A payload of another schema version may well lack or mistype fields of this one: say "version",
        # which is the cause, rather than the "schema" or "range" symptom.
        other = _other_version(raw, cls) if kind != "malformed" else None
        if other is not None:
            raise ProtocolError("version", f"{cls.__name__} schema version {other}, this build speaks "
                                           f"{cls.VERSION} ({err})") from None
        raise ProtocolError(kind, f"{cls.__name__}: {err}") from None
    except (Invalid, ValueError, TypeError, OverflowError) as err:  # pragma: no cover - msgspec wraps these
        raise ProtocolError("range", f"{cls.__name__}: {err}") from None
    if msg.schema_version != cls.VERSION:
        raise ProtocolError("version", f"{cls.__name__} schema version {msg.schema_version}, "
                                       f"this build speaks {cls.VERSION}")
    return msg  # type: ignore[return-value]


def _other_version(raw: bytes, cls: type[Message]) -> int | None:
    """The payload's schema_version where it is readable and not `cls.VERSION`, else None."""
    try:
        version = _version_decoder.decode(raw).schema_version
    except msgspec.DecodeError:
        return None
    return version if version != cls.VERSION else None


def _kind_of(err: msgspec.DecodeError) -> ErrorKind:
    """The kind of a msgspec decode error.

    A message's own checks (`__post_init__`) raise `Invalid`, which msgspec chains as the cause of its
    ValidationError: classified by type. msgspec's own errors by their text, without the ` - at `$.path``
    suffix, in which field names (`nbytes`) must not be mistaken for words of the message.
    """
    if not isinstance(err, msgspec.ValidationError):
        return "malformed"
    cause = err.__cause__
    if isinstance(cause, NonFinite):
        return "non_finite"
    if isinstance(cause, Invalid):
        return "range"
    text = str(err).split(" - at `", 1)[0]
    if cause is not None:  # pragma: no cover - another ValueError/TypeError from a message's checks
        return "non_finite" if "finite" in text else "range"
    if text.startswith("Number out of range"):
        return "non_finite"
    if text.startswith("Expected `") and any(op in text for op in ("` >= ", "` <= ", "` > ", "` < ")):
        return "range"
    return "schema"


# ---------------------------------------------------------------------------------------------
# Weight blobs: b"UMW1" + uint32 header length + WeightsHeader JSON + payload


def encode_weights(version: int, payload: bytes, fmt: str) -> bytes:
    """A weight broadcast: versioned, with the payload's CRC-32 (integrity, not authenticity: that is
    the access-control profile's job)."""
    header = encode(WeightsHeader(version=version, format=fmt, nbytes=len(payload), crc32=zlib.crc32(payload)))
    return _WEIGHTS_MAGIC + struct.pack("<I", len(header)) + header + payload


def decode_weights(data: bytes | bytearray | memoryview) -> tuple[WeightsHeader, memoryview]:
    """(header, payload) of a weight broadcast; ProtocolError on any defect, checksum included.

    The payload is a view into `data` (a 6.7 MB blob reaches every agent at every path step: no copies).
    """
    raw = memoryview(data).cast("B")
    if len(raw) > MAX_WEIGHTS_BYTES:
        raise ProtocolError("oversized", f"weight blob of {len(raw)} bytes exceeds {MAX_WEIGHTS_BYTES}")
    if len(raw) < 8 or bytes(raw[:4]) != _WEIGHTS_MAGIC:
        raise ProtocolError("malformed", "not a uavmec weight blob")
    (n,) = struct.unpack("<I", raw[4:8])
    if n > MAX_JSON_BYTES or 8 + n > len(raw):
        raise ProtocolError("malformed", "weight blob header length is wrong")
    header = decode(bytes(raw[8:8 + n]), WeightsHeader)
    payload = raw[8 + n:]
    if len(payload) != header.nbytes:
        raise ProtocolError("malformed", f"weight payload has {len(payload)} bytes, header says {header.nbytes}")
    if zlib.crc32(payload) != header.crc32:
        raise ProtocolError("checksum", "weight payload does not match its CRC-32")
    return header, payload
