"""Bad payloads are rejected with a ProtocolError of the right kind, and nothing else escapes the decoders.

Services count rejections by kind (Health.rejected), so the kind is part of the contract:
malformed (not JSON / not a blob), schema (missing or mistyped field), range (out of range or
inconsistent), non_finite (NaN or infinity), version (another schema version), oversized, checksum.
"""

from __future__ import annotations

import base64
import copy
import json
import struct
import zlib
from typing import Any

import msgspec
import numpy as np
import pytest
from factories import FACTORIES, GRID, PER_UAV, K, as_json, dumps, weights_payload

from protocol.codec import (
    ERROR_KINDS,
    MAX_GRID_JSON_BYTES,
    MAX_JSON_BYTES,
    MAX_WEIGHTS_BYTES,
    ProtocolError,
    decode,
    decode_weights,
    encode,
    encode_weights,
    max_bytes,
)
from protocol.keys import MAX_UAVS
from protocol.messages import (
    JSON_MESSAGES,
    AgentAction,
    AgentTelemetry,
    Allocation,
    Collection,
    Experience,
    Health,
    Invalid,
    Message,
    NonFinite,
    PolicyReady,
    RunDone,
    RunMeta,
    SensorSquare,
    UavPose,
    UrgencyMap,
    WeightsHeader,
    WorldSlot,
    pack_array,
)
from protocol.schema import schema_of

_RAW = "__raw_json_literal__"


def raw(obj: dict[str, Any], field: str, literal: str) -> bytes:
    """JSON of obj with `field` written as the literal text (NaN, 1e999: what json.dumps will not write)."""
    out = dumps({**obj, field: _RAW}).decode()
    assert out.count(f'"{_RAW}"') == 1
    return out.replace(f'"{_RAW}"', literal).encode()


def reject(data: bytes | bytearray | memoryview, cls: type[Message]) -> ProtocolError:
    with pytest.raises(ProtocolError) as info:  # anything else escaping fails the test
        decode(data, cls)
    err = info.value
    assert err.kind in ERROR_KINDS
    assert isinstance(err, ValueError)
    assert str(err).startswith(f"{err.kind}: ")
    return err


def assert_kind(data: bytes, cls: type[Message], kind: str) -> None:
    err = reject(data, cls)
    assert err.kind == kind, f"{cls.__name__}: expected {kind!r}, got {err.kind!r} ({err.detail})"


def with_fields(cls: type[Message], **values: Any) -> bytes:
    """A valid message of cls as JSON, with some fields replaced by arbitrary JSON values."""
    return dumps({**as_json(FACTORIES[cls]()), **values})


def ids(cls: type[Message]) -> str:
    return cls.__name__


def fields_of(cls: type[Message], *types: str) -> list[str]:
    """Fields of cls whose JSON Schema type (or one of its anyOf alternatives) is one of `types`."""
    props = schema_of(cls)["properties"]
    return [f for f in cls.__struct_fields__
            if props[f].get("type") in types or any(a.get("type") in types for a in props[f].get("anyOf", []))]


# ---------------------------------------------------------------------------------------------
# Compatible additions


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
def test_unknown_extra_fields_are_ignored(cls: type[Message]) -> None:
    msg = FACTORIES[cls]()
    extra = {"added_in_v1_1": 3, "note_s": "from a newer sender", "nested": {"a": [1, 2.5, None, {"b": True}]},
             "empty": {}, "list": [], "null": None, "big": 10**40, "UAV_ID": 999}
    obj = {**extra, **as_json(msg)}
    assert decode(dumps(obj), cls) == msg
    # Order of keys does not matter either.
    assert decode(dumps(dict(reversed(list(obj.items())))), cls) == msg


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
def test_missing_optional_fields_take_their_defaults(cls: type[Message]) -> None:
    msg = FACTORIES[cls]()
    obj = as_json(msg)
    del obj["schema_version"]  # optional: an old sender that never wrote it speaks v1
    assert decode(dumps(obj), cls) == msg


# ---------------------------------------------------------------------------------------------
# version


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
@pytest.mark.parametrize("version", [0, 2, 3, -1, 10**20])
def test_other_schema_version_is_rejected_as_version(cls: type[Message], version: int) -> None:
    assert_kind(with_fields(cls, schema_version=version), cls, "version")


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
def test_other_version_with_other_fields_is_still_a_version_error(cls: type[Message]) -> None:
    """A v2 sender may have renamed or retyped fields: the receiver must say 'version', not 'schema'."""
    obj = as_json(FACTORIES[cls]())
    required = schema_of(cls)["required"]
    renamed = {k: v for k, v in obj.items() if k != required[0]}
    renamed["schema_version"] = 2
    renamed[required[0] + "_v2"] = obj[required[0]]
    assert_kind(dumps(renamed), cls, "version")
    assert_kind(dumps({**obj, "schema_version": 2, required[-1]: {"v2": "shape"}}), cls, "version")


@pytest.mark.parametrize("value", ["1", 1.0, True, None, [1], {"v": 1}])
def test_mistyped_schema_version_is_schema(value: Any) -> None:
    assert_kind(with_fields(Collection, schema_version=value), Collection, "schema")


# ---------------------------------------------------------------------------------------------
# schema: missing and mistyped fields


def _required(cls: type[Message]) -> list[tuple[type[Message], str]]:
    return [(cls, f) for f in schema_of(cls)["required"]]


@pytest.mark.parametrize(("cls", "field"), [p for c in JSON_MESSAGES for p in _required(c)],
                         ids=lambda v: v.__name__ if isinstance(v, type) else v)
def test_missing_required_field_is_schema(cls: type[Message], field: str) -> None:
    obj = as_json(FACTORIES[cls]())
    del obj[field]
    err = reject(dumps(obj), cls)
    assert err.kind == "schema", err.detail
    assert field in err.detail


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
def test_field_of_wrong_type_is_schema(cls: type[Message]) -> None:
    """Every field in turn gets a JSON value no field type accepts, then values of a neighbouring type."""
    obj = as_json(FACTORIES[cls]())
    props = schema_of(cls)["properties"]
    for field in cls.__struct_fields__:
        assert_kind(dumps({**obj, field: {"wrong": [1]}}), cls, "schema")
        typ = props[field].get("type")
        wrong: list[Any] = {
            "integer": ["12", 3.5, 1e3, True, None, [1]],
            "number": ["1.5", True, None, [1.0]],
            "string": [12345, None, ["s"], {"s": 1}],
            "boolean": [1, 0, "true", None],
            "array": ["[1]", 3, None, {"0": 1}],
            "object": [[1], "{}", 3, None],
        }.get(typ, ["no-such-value", [1], True])  # enums (Literal) and anyOf (float | None)
        for value in wrong:
            if field == "schema_version":
                continue
            assert_kind(dumps({**obj, field: value}), cls, "schema")


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
def test_list_items_of_wrong_type_are_schema(cls: type[Message]) -> None:
    obj = as_json(FACTORIES[cls]())
    for field in fields_of(cls, "array"):
        good = obj[field]
        for item in ("1.0", None, [1.0], {"x": 1.0}):
            assert_kind(dumps({**obj, field: [*good[:-1], item]}), cls, "schema")


@pytest.mark.parametrize(("cls", "field", "value"), [
    (RunMeta, "policy", "sarsa"), (RunMeta, "alloc", "LYAPUNOV"), (RunMeta, "mode", ""),
    (Allocation, "scheme", "lyapunov "), (AgentTelemetry, "alloc_source", "edge"),
    (WeightsHeader, "crc32", "abcd"), (WeightsHeader, "crc32", 1.5), (WeightsHeader, "crc32", None),
    (SensorSquare, "phi_sum", "not base64!"), (Experience, "obs", "AAA"), (UrgencyMap, "phi", "===="),
    (Health, "rejected", {"schema": "1"}), (Health, "counters", {"slots": 1.5}),
    (AgentTelemetry, "rejected", {"range": None}),
], ids=str)
def test_bad_enum_pattern_encoding_and_map_values_are_schema(cls: type[Message], field: str, value: Any) -> None:
    assert_kind(with_fields(cls, **{field: value}), cls, "schema")


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
@pytest.mark.parametrize("payload", [b"[]", b"[1, 2]", b'"text"', b"3", b"null", b"true", b"{}"])
def test_json_that_is_not_an_object_of_the_type_is_schema(cls: type[Message], payload: bytes) -> None:
    assert_kind(payload, cls, "schema")


# ---------------------------------------------------------------------------------------------
# malformed and non_finite


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
@pytest.mark.parametrize("payload", [
    b"", b" ", b"{", b'{"slot": 1', b"\xff\xfe{}", b"{'slot': 1}", b"{slot: 1}", b'{"a": 1,}', b'{"a": 01}',
    b'{"a": .5}', b'{"a": +1}', b"\x00", b'{"a": "\\ud800"}x', b'{"a": "\\x41"}', b'{"a" 1}',
], ids=repr)
def test_not_json_is_malformed(cls: type[Message], payload: bytes) -> None:
    assert_kind(payload, cls, "malformed")


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
def test_truncated_or_extended_message_is_malformed(cls: type[Message]) -> None:
    data = encode(FACTORIES[cls]())
    for n in sorted({*range(0, len(data), max(1, len(data) // 97)), len(data) - 1}):
        assert_kind(data[:n], cls, "malformed")
    for tail in (b" {}", b"x", b"}", b"\x00", b",", b"\n{}"):
        assert_kind(data + tail, cls, "malformed")


@pytest.mark.parametrize(("cls", "field"), [(RunMeta, "run_id"), (Health, "service"), (WeightsHeader, "format")],
                         ids=str)
def test_invalid_utf8_in_a_string_field_is_malformed(cls: type[Message], field: str) -> None:
    obj = as_json(FACTORIES[cls]())
    marker = "__utf8__"
    data = dumps({**obj, field: marker}).replace(marker.encode(), b"agent-\xc3\x28")
    assert_kind(data, cls, "malformed")


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
@pytest.mark.parametrize("literal", ["NaN", "nan", "Infinity", "-Infinity", "inf"])
def test_nan_and_infinity_literals_are_malformed(cls: type[Message], literal: str) -> None:
    """NaN / Infinity are not JSON: the payload is malformed whatever field they are in."""
    obj = as_json(FACTORIES[cls]())
    for field in obj:
        assert_kind(raw(obj, field, literal), cls, "malformed")


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
@pytest.mark.parametrize("literal", ["1e999", "-1e999", "1.8e308", "-2e400"])
def test_numbers_beyond_float64_are_non_finite(cls: type[Message], literal: str) -> None:
    obj = as_json(FACTORIES[cls]())
    numbers = fields_of(cls, "number", "integer")
    assert numbers, cls
    for field in numbers:
        assert_kind(raw(obj, field, literal), cls, "non_finite")
    for field in fields_of(cls, "array"):
        if obj[field] and isinstance(obj[field][0], float):
            assert_kind(raw(obj, field, f"[{literal}]" if len(obj[field]) == 1 else
                            "[" + ", ".join([literal] + [repr(v) for v in obj[field][1:]]) + "]"),
                        cls, "non_finite")


def test_largest_finite_float_is_fine() -> None:
    obj = as_json(FACTORIES[PolicyReady]())
    assert decode(raw(obj, "loss", "1.7976931348623157e308"), PolicyReady).loss == 1.7976931348623157e308


_GRID_ARRAYS: list[tuple[type[Message], str, str, tuple[int, ...]]] = [
    (SensorSquare, "phi_sum", "<f8", (GRID, GRID)),
    (Experience, "obs", "<f4", (GRID, GRID)),
    (Experience, "next_obs", "<f4", (GRID, GRID)),
    (UrgencyMap, "phi", "<f4", (40, 40)),
]


@pytest.mark.parametrize(("cls", "field", "dtype", "shape"), _GRID_ARRAYS, ids=lambda v: getattr(v, "__name__", v))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_value_inside_a_packed_array_is_non_finite(
        cls: type[Message], field: str, dtype: str, shape: tuple[int, ...], bad: float) -> None:
    a = np.ones(shape, dtype=dtype)
    a[shape[0] - 1, 1] = bad
    data = pack_array(a, dtype)
    # A receiver gets kind non_finite (not schema, not range) ...
    obj = as_json(FACTORIES[cls]())
    assert_kind(dumps({**obj, field: base64.b64encode(data).decode()}), cls, "non_finite")
    # ... and a sender cannot build such a message in the first place.
    with pytest.raises(NonFinite):
        FACTORIES[cls](**{field: data})


@pytest.mark.parametrize(("cls", "kw"), [
    (SensorSquare, dict(centre_x_m=float("nan"))),
    (SensorSquare, dict(uav_x_m=[0, float("nan")] + [1.0] * (K - 2))),  # an int first must not hide the NaN
    (WorldSlot, dict(gain=[1e-7] * (K - 1) + [float("inf")])),
    (PolicyReady, dict(loss=float("-inf"))),
    (Allocation, dict(objective=float("nan"))),
], ids=str)
def test_sender_cannot_build_non_finite_messages(cls: type[Message], kw: dict[str, Any]) -> None:
    with pytest.raises(NonFinite):
        FACTORIES[cls](**kw)


# ---------------------------------------------------------------------------------------------
# range


_RANGE_CASES: list[tuple[type[Message], dict[str, Any]]] = [
    # negative counts, bits, versions, times
    (Collection, dict(collected_bits=-1)), (Collection, dict(slot=-1)), (Collection, dict(cloud_distance_m=-0.5)),
    (AgentTelemetry, dict(queue_bits=-1)), (AgentTelemetry, dict(offloaded_bits=-8)),
    (AgentTelemetry, dict(weights_version=-1)), (AgentTelemetry, dict(power_w=-1e-9)),
    (AgentTelemetry, dict(rejected={"schema": -1})), (Health, dict(rejected={"malformed": -3})),
    (Health, dict(counters={"slots": -1})), (Health, dict(uptime_s=-1.0)),
    (WorldSlot, dict(generated_bits=-1)), (WorldSlot, dict(sim_time_s=-1.0)), (WorldSlot, dict(urgency=-0.1)),
    (WorldSlot, dict(gain=[1e-7] * (K - 1) + [-1e-7])),
    (RunDone, dict(slots=-1)), (RunDone, dict(sensor_buffer_bits=-1)),
    (PolicyReady, dict(replay_samples=-1)), (PolicyReady, dict(grad_steps=-1)),
    (WeightsHeader, dict(nbytes=-1)), (WeightsHeader, dict(version=-1)),
    (RunMeta, dict(seed=-1)), (RunMeta, dict(started_unix_ns=-1)), (Experience, dict(reward=-0.01)),
    (Allocation, dict(f_hz=[1e9] * (K - 1) + [-1.0])), (Allocation, dict(p_w=[-0.1] + [0.5] * (K - 1))),
    # shares
    (AgentTelemetry, dict(share=1.5)), (AgentTelemetry, dict(share=-0.1)), (AgentTelemetry, dict(share=1.0000001)),
    (AgentAction, dict(epsilon=1.01)), (AgentAction, dict(epsilon=-1e-12)),
    (Allocation, dict(share=[1.2] + [0.0] * (K - 1))), (Allocation, dict(share=[-0.1] + [0.1] * (K - 1))),
    (Allocation, dict(share=[0.2] * K)), (Allocation, dict(share=[0.5, 0.5, 1e-6] + [0.0] * (K - 3))),
    # actions
    (AgentAction, dict(action=9)), (AgentAction, dict(action=-1)), (AgentTelemetry, dict(action=9)),
    (Experience, dict(action=9)), (Experience, dict(action=100)),
    # fleet sizes, grids, geography, speeds
    (RunMeta, dict(uavs=0)), (RunMeta, dict(uavs=MAX_UAVS + 1)), (RunMeta, dict(slots=0)), (RunMeta, dict(speed=0.0)),
    (SensorSquare, dict(grid=0)), (SensorSquare, dict(grid=513)), (SensorSquare, dict(sight_m=0.0)),
    (UrgencyMap, dict(nx=0)), (UrgencyMap, dict(ny=513)), (UrgencyMap, dict(cell_m=-50.0)),
    (Experience, dict(grid=513)), (UavPose, dict(lat_deg=90.5)), (UavPose, dict(lon_deg=-180.01)),
    (UavPose, dict(alt_m=-1.0)), (UavPose, dict(rejected_setpoints=-1)),
    # list lengths and packed array sizes
    (WorldSlot, dict(live=[True] * (K - 1))), (WorldSlot, dict(uav_x_m=[0.0] * (K + 1))),
    (WorldSlot, dict(uav_y_m=[])), (WorldSlot, dict(gain=[], uav_x_m=[], uav_y_m=[], live=[])),
    (WorldSlot, dict(gain=[0.0] * (MAX_UAVS + 1), uav_x_m=[0.0] * (MAX_UAVS + 1), uav_y_m=[0.0] * (MAX_UAVS + 1),
                     live=[True] * (MAX_UAVS + 1))),
    (Allocation, dict(p_w=[0.5] * (K - 1))), (Allocation, dict(live=[True] * (K + 1))),
    (Allocation, dict(share=[0.1] * (K - 1))), (Allocation, dict(f_hz=[], p_w=[], share=[], live=[])),
    (SensorSquare, dict(uav_y_m=[0.0] * (K - 1))), (SensorSquare, dict(uav_x_m=[], uav_y_m=[])),
    (SensorSquare, dict(uav_id=K)),  # the square's own UAV must be in the position lists
    (SensorSquare, dict(grid=GRID - 1)), (SensorSquare, dict(grid=GRID + 1)),
    (Experience, dict(grid=GRID - 1)), (UrgencyMap, dict(nx=41)), (UrgencyMap, dict(nx=20, ny=20)),
]


def _range_id(case: Any) -> str:
    return case.__name__ if isinstance(case, type) else ",".join(
        f"{k}={v if not isinstance(v, list) else f'[{len(v)}]'}" for k, v in case.items())


@pytest.mark.parametrize(("cls", "values"), _RANGE_CASES, ids=_range_id)
def test_out_of_range_or_inconsistent_values_are_range(cls: type[Message], values: dict[str, Any]) -> None:
    assert_kind(with_fields(cls, **values), cls, "range")


@pytest.mark.parametrize("cls", PER_UAV, ids=ids)
@pytest.mark.parametrize("uav_id", [MAX_UAVS, MAX_UAVS + 1, 10**6, -1])
def test_uav_id_out_of_range_is_range(cls: type[Message], uav_id: int) -> None:
    assert_kind(with_fields(cls, uav_id=uav_id), cls, "range")


@pytest.mark.parametrize("cls", PER_UAV, ids=ids)
def test_last_uav_id_is_valid(cls: type[Message]) -> None:
    if cls is SensorSquare:
        xs = [float(i) for i in range(MAX_UAVS)]
        msg = FACTORIES[cls](uav_id=MAX_UAVS - 1, uav_x_m=xs, uav_y_m=xs)
    else:
        msg = FACTORIES[cls](uav_id=MAX_UAVS - 1)
    assert decode(encode(msg), cls) == msg


def test_shares_summing_to_one_within_rounding_are_fine() -> None:
    share = [0.1] * 10  # sums to 0.9999999999999999
    msg = FACTORIES[Allocation](f_hz=[1e9] * 10, p_w=[0.1] * 10, share=share, live=[True] * 10)
    assert decode(encode(msg), Allocation) == msg
    assert decode(with_fields(Allocation, share=[1 / 3] * 3 + [0.0] * (K - 3)), Allocation).share[0] == 1 / 3


@pytest.mark.parametrize(("cls", "kw"), [
    (Allocation, dict(share=[0.2] * K)), (Allocation, dict(p_w=[0.5])), (WorldSlot, dict(live=[True])),
    (SensorSquare, dict(uav_id=K)), (SensorSquare, dict(grid=GRID, phi_sum=b"\x00" * 8 * (GRID * GRID - 1))),
    (UrgencyMap, dict(nx=3, ny=3, phi=b"\x00" * 4 * 8)), (Experience, dict(obs=b"")),
], ids=str)
def test_sender_cannot_build_inconsistent_messages(cls: type[Message], kw: dict[str, Any]) -> None:
    with pytest.raises(Invalid):
        FACTORIES[cls](**kw)


# ---------------------------------------------------------------------------------------------
# oversized


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=ids)
def test_payload_over_the_json_cap_is_oversized(cls: type[Message]) -> None:
    msg = FACTORIES[cls]()
    data = encode(msg)
    limit = max_bytes(cls)
    assert len(data) < limit, f"a realistic {cls.__name__} must fit its cap"
    at_limit = data[:-1] + b" " * (limit - len(data)) + data[-1:]  # JSON whitespace, still the same message
    assert len(at_limit) == limit
    assert decode(at_limit, cls) == msg
    over = data[:-1] + b" " * (limit - len(data) + 1) + data[-1:]
    assert_kind(over, cls, "oversized")
    # The cap is checked before parsing: a huge payload of garbage is oversized, not malformed.
    assert_kind(b"\xff" * (limit + 1), cls, "oversized")


def test_caps() -> None:
    assert max_bytes(Collection) == MAX_JSON_BYTES == 64 * 1024
    for cls in (SensorSquare, Experience, UrgencyMap):
        assert max_bytes(cls) == MAX_GRID_JSON_BYTES
    # A fleet-wide list message at the largest fleet fits the small cap with room to spare.
    n = MAX_UAVS
    big = FACTORIES[Allocation](f_hz=[1.2345678901234567e9] * n, p_w=[0.123456789012345] * n,
                                share=[1 / n] * n, live=[True] * n)
    assert len(encode(big)) < MAX_JSON_BYTES / 4


def test_weight_blob_over_the_weight_cap_is_oversized() -> None:
    blob = bytearray(MAX_WEIGHTS_BYTES + 1)
    blob[:4] = b"UMW1"
    with pytest.raises(ProtocolError) as info:
        decode_weights(memoryview(blob))
    assert info.value.kind == "oversized"


# ---------------------------------------------------------------------------------------------
# weight blobs


def _blob(nbytes: int = 64) -> tuple[bytes, bytes, int]:
    payload = weights_payload(nbytes)
    blob = encode_weights(4096, payload, "torch-state-dict")
    return blob, payload, 8 + struct.unpack("<I", blob[4:8])[0]


def reject_weights(data: bytes | bytearray) -> ProtocolError:
    with pytest.raises(ProtocolError) as info:
        decode_weights(data)
    assert info.value.kind in ERROR_KINDS
    return info.value


def test_flipped_payload_byte_is_checksum() -> None:
    blob, _, start = _blob()
    for i in range(start, len(blob)):
        for mask in (0x01, 0x80, 0xFF):
            bad = bytearray(blob)
            bad[i] ^= mask
            err = reject_weights(bad)
            assert err.kind == "checksum", (i, mask, err)


def test_truncated_blob_is_malformed() -> None:
    blob, _, _ = _blob()
    for n in range(len(blob)):
        err = reject_weights(blob[:n])
        assert err.kind == "malformed", (n, err)


def test_blob_with_trailing_bytes_is_malformed() -> None:
    blob, _, _ = _blob()
    assert reject_weights(blob + b"\x00").kind == "malformed"


def test_flipped_header_byte_never_escapes() -> None:
    """The header is not under the checksum: a flip there is rejected or, at worst, changes header values."""
    blob, payload, start = _blob()
    for i in range(start):
        bad = bytearray(blob)
        bad[i] ^= 0x01
        try:
            header, out = decode_weights(bad)
        except ProtocolError:
            continue
        assert out == payload and header.crc32 == zlib.crc32(payload)


def _blob_with_header(header: bytes, payload: bytes = b"") -> bytes:
    return b"UMW1" + struct.pack("<I", len(header)) + header + payload


@pytest.mark.parametrize(("blob", "kind"), [
    (b"", "malformed"), (b"UMW1", "malformed"), (b"UMW2" + b"\x00" * 64, "malformed"),
    (b"PK\x03\x04" + b"\x00" * 64, "malformed"),
    (b"UMW1" + struct.pack("<I", 0xFFFFFFFF) + b"{}", "malformed"),
    (b"UMW1" + struct.pack("<I", MAX_JSON_BYTES + 1) + b" " * (MAX_JSON_BYTES + 1), "malformed"),
    (_blob_with_header(b"not json"), "malformed"),
    (_blob_with_header(b"{}"), "schema"),
    (_blob_with_header(b'{"version": 1, "format": "t", "nbytes": 0, "crc32": "x"}'), "schema"),
    (_blob_with_header(b'{"version": -1, "format": "t", "nbytes": 0, "crc32": 0}'), "range"),
    (_blob_with_header(b'{"version": 1, "format": "t", "nbytes": 0, "crc32": 4294967296}'), "range"),
    (_blob_with_header(json.dumps({"schema_version": 2, "version": 1, "format": "t", "nbytes": 0,
                                   "crc32": zlib.crc32(b"")}).encode()), "version"),
    (_blob_with_header(json.dumps({"version": 1, "format": "t", "nbytes": 3,
                                   "crc32": zlib.crc32(b"abcd")}).encode(), b"abcd"), "malformed"),
    (_blob_with_header(json.dumps({"version": 1, "format": "t", "nbytes": 4,
                                   "crc32": zlib.crc32(b"abce")}).encode(), b"abcd"), "checksum"),
], ids=lambda v: v[:24].hex() if isinstance(v, bytes) else v)
def test_bad_weight_blobs(blob: bytes, kind: str) -> None:
    assert reject_weights(blob).kind == kind


def test_empty_payload_blob_is_valid() -> None:
    header, payload = decode_weights(encode_weights(0, b"", "none"))
    assert payload == b"" and header.nbytes == 0 and header.version == 0


# ---------------------------------------------------------------------------------------------
# Nothing but ProtocolError, over a corpus of everything above applied to every type


def test_no_other_exception_escapes_any_decoder() -> None:
    corpus: list[bytes] = [b"", b"{}", b"[]", b"null", b"\x00" * 9, b"UMW1\x00\x00\x00\x00", b'{"a":' * 500]
    for cls in JSON_MESSAGES:
        obj = as_json(FACTORIES[cls]())
        corpus.append(dumps(obj))
        for field in obj:
            for value in (None, -1, 10**30, -(10**30), 1e308, "", "\u0000", [], {}, [[[]]], True, 2.5):
                mutated = copy.deepcopy(obj)
                mutated[field] = value
                corpus.append(dumps(mutated))
            corpus.append(raw(obj, field, "1e999"))
    for data in corpus:
        for cls in JSON_MESSAGES:
            try:
                msg = decode(data, cls)
            except ProtocolError:
                continue
            assert decode(encode(msg), cls) == msg
        try:
            decode_weights(data)
        except ProtocolError:
            pass


def test_msgspec_chains_message_check_errors() -> None:
    """codec._kind_of tells a message's own check failures (range, non_finite) from msgspec's by the chained cause."""
    with pytest.raises(msgspec.ValidationError) as info:
        msgspec.json.decode(with_fields(Allocation, share=[0.2] * K), type=Allocation)
    assert isinstance(info.value.__cause__, Invalid), "msgspec no longer chains __post_init__ errors: fix _kind_of"
    with pytest.raises(msgspec.ValidationError) as info:
        msgspec.json.decode(with_fields(UrgencyMap, phi=base64.b64encode(np.full(1600, np.nan, "<f4")).decode()),
                            type=UrgencyMap)
    assert isinstance(info.value.__cause__, NonFinite)
