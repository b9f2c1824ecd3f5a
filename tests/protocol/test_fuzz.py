"""Property tests: whatever arrives, the decoders raise ProtocolError or return a valid message.

"Valid" means: it re-encodes, decodes back equal, and its JSON matches the golden schema. Examples per
test are kept modest (FUZZ_EXAMPLES per message type) so that the file runs in about 20 s.
"""

from __future__ import annotations

import base64
import json
from functools import cache
from typing import Any

import numpy as np
import pytest
from factories import FACTORIES, as_json, weights_payload
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from protocol.codec import ERROR_KINDS, ProtocolError, decode, decode_weights, encode, encode_weights
from protocol.messages import JSON_MESSAGES, Experience, Message, SensorSquare, UrgencyMap, WeightsHeader
from protocol.schema import GOLDEN_DIR

FUZZ_EXAMPLES = 200
fuzz = settings(max_examples=FUZZ_EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@cache
def golden_validator(cls: type[Message]) -> Draft202012Validator:
    return Draft202012Validator(json.loads((GOLDEN_DIR / f"{cls.__name__}.json").read_text()))


@cache
def valid_json(cls: type[Message]) -> dict[str, Any]:
    return as_json(FACTORIES[cls]())


@cache
def valid_bytes(cls: type[Message]) -> bytes:
    return encode(FACTORIES[cls]())


def check_decode(data: bytes, cls: type[Message]) -> Message | None:
    """decode, asserting the contract: ProtocolError of a known kind, or a valid, stable message."""
    try:
        msg = decode(data, cls)
    except ProtocolError as err:
        assert err.kind in ERROR_KINDS
        return None
    assert type(msg) is cls
    assert msg.schema_version == cls.VERSION
    again = encode(msg)
    assert decode(again, cls) == msg
    assert encode(decode(again, cls)) == again
    errors = [e.message for e in golden_validator(cls).iter_errors(json.loads(again))]
    assert not errors, f"decoded {cls.__name__} does not match its golden schema: {errors}"
    return msg


def check_decode_weights(data: bytes) -> None:
    try:
        header, payload = decode_weights(data)
    except ProtocolError as err:
        assert err.kind in ERROR_KINDS
        return
    assert isinstance(header, WeightsHeader)
    assert header.nbytes == len(payload)
    assert decode_weights(encode_weights(header.version, payload, header.format)) == (header, payload)


# ---------------------------------------------------------------------------------------------
# Strategies

# Values near the edges of the messages' ranges, where validation bugs live.
edge_numbers = st.sampled_from([0, 1, -1, 8, 9, 249, 250, 251, 511, 512, 513, 2**31, 2**63 - 1, 2**63, 2**64,
                                -(2**63) - 1, 10**30, 0.0, -0.0, 0.5, 1.0, 1.0000001, -1e-300, 5e-324, 1e308,
                                -1.7976931348623157e308])
json_scalars = (st.none() | st.booleans() | st.integers() | edge_numbers
                | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=16))
json_values = st.recursive(
    json_scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=10)


def _dumps(value: Any) -> bytes:
    # NaN / Infinity are written as their non-JSON literals: they must come back as "malformed".
    return json.dumps(value, allow_nan=True).encode()


@st.composite
def mutated_messages(draw: st.DrawFn, cls: type[Message]) -> dict[str, Any]:
    """A valid message's JSON object with some fields replaced, removed, added or resized."""
    obj = dict(valid_json(cls))
    keys = sorted(obj)
    for key in draw(st.lists(st.sampled_from(keys), max_size=3, unique=True)):
        value = obj[key]
        if isinstance(value, list) and value and draw(st.booleans()):
            # Keep the field a list: change an item or the length.
            items = list(value)
            if draw(st.booleans()):
                items[draw(st.integers(0, len(items) - 1))] = draw(json_values)
            else:
                items = items[:draw(st.integers(0, len(items)))] + draw(st.lists(json_scalars, max_size=3))
            obj[key] = items
        elif isinstance(value, str) and cls in (SensorSquare, Experience, UrgencyMap) and draw(st.booleans()):
            obj[key] = base64.b64encode(draw(st.binary(max_size=64))).decode()  # a packed array of any size
        else:
            obj[key] = draw(json_values)
    for key in draw(st.lists(st.sampled_from(keys), max_size=2, unique=True)):
        obj.pop(key, None)
    obj.update(draw(st.dictionaries(st.text(max_size=8), json_values, max_size=2)))
    return obj


def _mutate_bytes(data: st.DataObject, raw: bytes) -> bytes:
    buf = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "set", "insert", "delete", "truncate"]))
        if not buf:
            break
        i = data.draw(st.integers(0, len(buf) - 1))
        if op == "flip":
            buf[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "set":
            buf[i] = data.draw(st.sampled_from(b'{}[]",:0123456789-+.eE \\ntfnu\x00\xff'))
        elif op == "insert":
            buf[i:i] = data.draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del buf[i:i + data.draw(st.integers(1, 8))]
        else:
            del buf[i:]
    return bytes(buf)


by_name = pytest.mark.parametrize("cls", JSON_MESSAGES, ids=lambda c: c.__name__)


# ---------------------------------------------------------------------------------------------
# Random bytes


@by_name
@fuzz
@given(data=st.binary(max_size=256))
def test_random_bytes(cls: type[Message], data: bytes) -> None:
    check_decode(data, cls)


@by_name
@fuzz
@given(data=st.data())
def test_corrupted_valid_payloads(cls: type[Message], data: st.DataObject) -> None:
    check_decode(_mutate_bytes(data, valid_bytes(cls)), cls)


@fuzz
@given(data=st.binary(max_size=512))
def test_random_bytes_as_weight_blob(data: bytes) -> None:
    check_decode_weights(data)
    check_decode_weights(b"UMW1" + data)


@fuzz
@given(data=st.data())
def test_corrupted_weight_blobs(data: st.DataObject) -> None:
    blob = encode_weights(data.draw(st.integers(0, 2**40)), weights_payload(data.draw(st.sampled_from([0, 4, 256]))),
                          data.draw(st.text(max_size=12)))
    check_decode_weights(blob)
    check_decode_weights(_mutate_bytes(data, blob))


@fuzz
@given(version=st.integers(0, 2**63 - 1), payload=st.binary(max_size=1024), fmt=st.text(max_size=32))
def test_any_weight_blob_round_trips(version: int, payload: bytes, fmt: str) -> None:
    header, out = decode_weights(encode_weights(version, payload, fmt))
    assert (header.version, header.format, header.nbytes, out) == (version, fmt, len(payload), payload)


# ---------------------------------------------------------------------------------------------
# Random JSON


@by_name
@fuzz
@given(value=json_values)
def test_random_json(cls: type[Message], value: Any) -> None:
    check_decode(_dumps(value), cls)


@by_name
@fuzz
@given(data=st.data())
def test_mutated_valid_messages(cls: type[Message], data: st.DataObject) -> None:
    check_decode(_dumps(data.draw(mutated_messages(cls))), cls)


_PACKED: list[tuple[type[Message], str, str, tuple[str, ...]]] = [
    (SensorSquare, "phi_sum", "<f8", ("grid", "grid")),
    (Experience, "obs", "<f4", ("grid", "grid")),
    (Experience, "next_obs", "<f4", ("grid", "grid")),
    (UrgencyMap, "phi", "<f4", ("nx", "ny")),
]


@pytest.mark.parametrize(("cls", "field", "dtype", "dims"), _PACKED, ids=lambda v: getattr(v, "__name__", str(v)))
@fuzz
@given(data=st.data())
def test_random_packed_arrays(cls: type[Message], field: str, dtype: str, dims: tuple[str, ...],
                              data: st.DataObject) -> None:
    """Arbitrary bytes of the right size: accepted iff every value is finite, else kind "non_finite"."""
    obj = dict(valid_json(cls))
    sizes = {d: data.draw(st.integers(1, 4), label=d) for d in dict.fromkeys(dims)}
    obj.update(sizes)
    shape = tuple(sizes[d] for d in dims)
    n = int(np.prod(shape)) * np.dtype(dtype).itemsize
    # The message's other arrays get a finite fill of the new shape.
    for other in [f for c, f, _, _ in _PACKED if c is cls]:
        obj[other] = base64.b64encode(np.zeros(shape, dtype=_dtype_of(cls, other)).tobytes()).decode()
    raw = data.draw(st.binary(min_size=n, max_size=n))
    obj[field] = base64.b64encode(raw).decode()
    finite = bool(np.all(np.isfinite(np.frombuffer(raw, dtype=dtype))))
    try:
        msg = decode(_dumps(obj), cls)
    except ProtocolError as err:
        assert not finite and err.kind == "non_finite", err
        return
    assert finite
    assert getattr(msg, field) == raw
    check_decode(encode(msg), cls)


def _dtype_of(cls: type[Message], field: str) -> str:
    return next(d for c, f, d, _ in _PACKED if c is cls and f == field)
