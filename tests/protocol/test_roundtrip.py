"""Every message type survives encode -> decode unchanged, and its JSON is what the golden schema describes."""

from __future__ import annotations

import json
import zlib
from functools import cache
from typing import Any

import numpy as np
import pytest
from factories import FACTORIES, GRID, K, as_json, obs_grid, phi_grid, weights_payload
from jsonschema import Draft202012Validator

from protocol.codec import decode, decode_weights, encode, encode_weights
from protocol.keys import MAX_UAVS
from protocol.messages import (
    JSON_MESSAGES,
    Allocation,
    Experience,
    Message,
    SensorSquare,
    UrgencyMap,
    WeightsHeader,
    WorldSlot,
    pack_array,
)
from protocol.schema import GOLDEN_DIR


@cache
def golden_validator(cls: type[Message]) -> Draft202012Validator:
    return Draft202012Validator(json.loads((GOLDEN_DIR / f"{cls.__name__}.json").read_text()))


def assert_roundtrip(msg: Message) -> Message:
    """encode -> decode gives an equal message whose JSON validates against the golden schema."""
    cls = type(msg)
    data = encode(msg)
    back = decode(data, cls)
    assert back == msg
    assert type(back) is cls
    assert encode(back) == data
    errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
              for e in golden_validator(cls).iter_errors(json.loads(data))]
    assert not errors, f"{cls.__name__} JSON does not match its golden schema: {errors}"
    return back


def test_every_message_type_has_a_factory() -> None:
    missing = [c.__name__ for c in JSON_MESSAGES if c not in FACTORIES]
    assert not missing, f"add a realistic factory to tests/protocol/factories.py for {missing}"
    assert set(FACTORIES) <= set(JSON_MESSAGES)


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=lambda c: c.__name__)
def test_every_message_round_trips_and_matches_its_schema(cls: type[Message]) -> None:
    msg = FACTORIES[cls]()
    back = assert_roundtrip(msg)
    assert back.schema_version == cls.VERSION == 1
    # The JSON carries the version explicitly (receivers check it) and every field, defaults included.
    obj = as_json(msg)
    assert obj["schema_version"] == cls.VERSION
    assert set(obj) == set(cls.__struct_fields__)


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=lambda c: c.__name__)
def test_decode_accepts_bytes_like(cls: type[Message]) -> None:
    msg = FACTORIES[cls]()
    data = encode(msg)
    assert decode(bytearray(data), cls) == msg
    assert decode(memoryview(data), cls) == msg


def test_sensor_square_grid_is_bit_exact() -> None:
    phi = phi_grid()
    msg = FACTORIES[SensorSquare](phi_sum=pack_array(phi, "<f8"))
    back = assert_roundtrip(msg)
    assert isinstance(back, SensorSquare)
    assert len(back.phi_sum) == GRID * GRID * 8
    out = back.phi()
    assert out.shape == (GRID, GRID) and out.dtype == np.float64
    np.testing.assert_array_equal(out, phi)
    assert len(back.uav_x_m) == len(back.uav_y_m) == K


def test_pack_array_normalises_byte_order_dtype_and_layout() -> None:
    phi = phi_grid(GRID, seed=3)
    for a in (phi.astype(">f8"), phi.astype(np.float32), np.asfortranarray(phi)):
        msg = FACTORIES[SensorSquare](phi_sum=pack_array(a, "<f8"))
        back = assert_roundtrip(msg)
        assert isinstance(back, SensorSquare)
        np.testing.assert_array_equal(back.phi(), a.astype(np.float64))


def test_experience_observations_are_float32_and_bit_exact() -> None:
    o, o2 = obs_grid(GRID, seed=11), obs_grid(GRID, seed=12)
    msg = FACTORIES[Experience](obs=pack_array(o, "<f4"), next_obs=pack_array(o2, "<f4"))
    back = assert_roundtrip(msg)
    assert isinstance(back, Experience)
    assert len(back.obs) == GRID * GRID * 4
    a, b = back.arrays()
    assert a.dtype == b.dtype == np.float32
    np.testing.assert_array_equal(a, o)
    np.testing.assert_array_equal(b, o2)


def test_urgency_map_grid_keeps_its_orientation() -> None:
    nx, ny = 50, 40  # not square: (i, j) = (x cell, y cell) must not come back transposed
    phi = np.arange(nx * ny, dtype=np.float32).reshape(nx, ny) * 0.25
    msg = FACTORIES[UrgencyMap](nx=nx, ny=ny, cell_m=40.0, phi=pack_array(phi, "<f4"))
    back = assert_roundtrip(msg)
    assert isinstance(back, UrgencyMap)
    g = back.grid()
    assert g.shape == (nx, ny)
    np.testing.assert_array_equal(g, phi.astype(np.float64))


@pytest.mark.parametrize("k", [1, K, MAX_UAVS])
def test_fleet_lists_round_trip_at_every_fleet_size(k: int) -> None:
    gains = [1e-7 * (i + 1) for i in range(k)]
    xs = [float(i) for i in range(k)]
    assert_roundtrip(FACTORIES[WorldSlot](gain=gains, uav_x_m=xs, uav_y_m=xs, live=[i % 3 != 0 for i in range(k)]))
    share = [1.0 / k] * k
    assert_roundtrip(FACTORIES[Allocation](f_hz=[1e9] * k, p_w=[0.5] * k, share=share, live=[True] * k))
    assert_roundtrip(FACTORIES[SensorSquare](uav_id=k - 1, uav_x_m=xs, uav_y_m=xs[::-1]))


@pytest.mark.parametrize("grid", [1, 2, GRID, 512])
def test_grid_messages_round_trip_at_every_grid_size(grid: int) -> None:
    # 512 x 512 is the largest grid (Grid = 1..512); its messages must fit the codec's grid cap.
    assert_roundtrip(FACTORIES[SensorSquare](grid=grid))
    assert_roundtrip(FACTORIES[Experience](grid=grid))
    assert_roundtrip(FACTORIES[UrgencyMap](nx=grid, ny=grid))


def test_edge_values_round_trip() -> None:
    """Values at the ends of their ranges are valid and come back exactly."""
    cases: list[tuple[type[Message], dict[str, Any]]] = [
        (SensorSquare, dict(centre_x_m=-1e-300, centre_y_m=1e300, sight_m=5e-324)),
        (Allocation, dict(share=[0.0] * K, objective=-1.7976931348623157e308)),
        (Allocation, dict(share=[1.0] + [0.0] * (K - 1))),
        (WorldSlot, dict(slot=0, step=0, sim_time_s=0.0, urgency=0.0, generated_bits=2**63 - 1)),
    ]
    for cls, kw in cases:
        assert_roundtrip(FACTORIES[cls](**kw))


def test_floats_round_trip_bit_exactly() -> None:
    vals = [0.1, 1 / 3, 2.220446049250313e-16, 123456789.123456789, 5e-324, -0.0]
    msg = FACTORIES[SensorSquare](uav_x_m=vals, uav_y_m=vals[::-1], uav_id=0)
    back = assert_roundtrip(msg)
    assert isinstance(back, SensorSquare)
    assert [v.hex() for v in back.uav_x_m] == [v.hex() for v in vals]


# ---------------------------------------------------------------------------------------------
# Weight blobs


@pytest.mark.parametrize("nbytes", [0, 1, 4096, 7 * 1024 * 1024])
def test_weight_blob_round_trips_with_version_and_checksum(nbytes: int) -> None:
    payload = weights_payload(nbytes) if nbytes >= 4 else b"\x07" * nbytes
    assert len(payload) == nbytes
    blob = encode_weights(4096, payload, "torch-state-dict")
    header, out = decode_weights(blob)
    assert out == payload
    assert isinstance(header, WeightsHeader)
    assert header.version == 4096
    assert header.format == "torch-state-dict"
    assert header.nbytes == nbytes
    assert header.crc32 == zlib.crc32(payload)
    assert header.schema_version == WeightsHeader.VERSION
    assert decode_weights(bytearray(blob)) == (header, payload)
    assert decode_weights(memoryview(blob)) == (header, payload)


def test_weight_blob_layout() -> None:
    """b"UMW1" + uint32 LE header length + WeightsHeader JSON + payload: what a non-Python peer must parse."""
    payload = weights_payload(1024)
    blob = encode_weights(7, payload, "onnx")
    assert blob[:4] == b"UMW1"
    n = int.from_bytes(blob[4:8], "little")
    header = decode(blob[8:8 + n], WeightsHeader)
    assert header.version == 7 and header.nbytes == 1024
    assert blob[8 + n:] == payload
    assert not list(golden_validator(WeightsHeader).iter_errors(json.loads(blob[8:8 + n])))


def test_weight_versions_are_distinct_blobs() -> None:
    payload = weights_payload(256)
    a, b = encode_weights(1, payload, "t"), encode_weights(2, payload, "t")
    assert a != b
    assert decode_weights(a)[0].version == 1
    assert decode_weights(b)[0].version == 2
