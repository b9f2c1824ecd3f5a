"""MAVLink codec on in-memory buffers: round trips, frames, georeferencing, signing, garbage."""

from __future__ import annotations

import hashlib
import math
import os
import stat
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from protocol.mavlink.__main__ import main as genkey_main

ORIGIN = pm.GeoOrigin(22.3364, 114.2655, 12.0)


def _pair(sys_a: int = 3, comp_a: int = pm.COMP_COMPANION, sys_b: int = 3,
          comp_b: int = pm.COMP_AUTOPILOT) -> tuple[mavlink2.MAVLink, mavlink2.MAVLink]:
    return pm.new_mavlink(sys_a, comp_a), pm.new_mavlink(sys_b, comp_b)


def _roundtrip(msg: pm.MAVLinkMessage) -> pm.MAVLinkMessage:
    tx, rx = _pair()
    dec = pm.decode(rx, pm.encode(tx, msg))
    assert dec.bad == 0 and dec.rejected_signature == 0 and len(dec.messages) == 1
    out = dec.messages[0]
    assert out.get_type() == msg.get_type()
    assert pm.source(out) == (3, pm.COMP_COMPANION)
    return out


def test_mavlink2_wire_format() -> None:
    tx, _ = _pair()
    buf = pm.encode(tx, pm.heartbeat_companion())
    assert buf[0] == 0xFD  # MAVLink 2 magic
    assert os.environ.get("MAVLINK20") == "1"


def test_setpoint_round_trip() -> None:
    msg = pm.setpoint_local_ned(7, 1, 108.5, 200.25, -87.75, 3.2, -1.5, 0.5, time_boot_ms=123456)
    sp = pm.parse_setpoint(_roundtrip(msg))
    assert sp == pm.Setpoint(7, 1, 108.5, 200.25, -87.75, 3.2000000476837158, -1.5, 0.5,
                             pm.TYPE_MASK_POSITION_VELOCITY, mavlink2.MAV_FRAME_LOCAL_NED, 123456)
    assert sp.alt_m == 87.75 and sp.uses_position and sp.uses_velocity
    assert pm.TYPE_MASK_POSITION_VELOCITY == 0x0DC0 and pm.TYPE_MASK_POSITION == 0x0DF8


def test_position_target_echo_round_trip() -> None:
    sp = pm.Setpoint(0, 0, 10.0, 20.0, -30.0, 1.0, 2.0, -0.5, pm.TYPE_MASK_POSITION_VELOCITY, pm.FRAME_LOCAL_NED, 0)
    echo = pm.parse_setpoint(_roundtrip(pm.position_target_local_ned(sp, 999)))
    assert echo == sp._replace(time_boot_ms=999)


def test_heartbeats_round_trip() -> None:
    comp = pm.parse_heartbeat(_roundtrip(pm.heartbeat_companion()))
    assert comp is not None
    assert (comp.mav_type, comp.autopilot, comp.system_status) == (
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, mavlink2.MAV_STATE_ACTIVE)
    assert not comp.is_autopilot and not comp.armed
    fc = pm.parse_heartbeat(_roundtrip(pm.heartbeat_autopilot(custom_mode=pm.PX4_CUSTOM_MODE_OFFBOARD,
                                                               autopilot=mavlink2.MAV_AUTOPILOT_PX4)))
    assert fc is not None
    assert fc.mav_type == mavlink2.MAV_TYPE_QUADROTOR and fc.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert fc.base_mode == pm.BASE_MODE_GUIDED_ARMED == 137 and fc.armed and fc.guided and fc.is_autopilot
    assert fc.custom_mode == 6 << 16
    disarmed = pm.parse_heartbeat(_roundtrip(pm.heartbeat_autopilot(armed=False)))
    assert disarmed is not None and not disarmed.armed and disarmed.guided


def test_local_position_round_trip_and_ned() -> None:
    lp = pm.parse_local_position(_roundtrip(pm.local_position_ned(42, 100.0, 50.0, -80.0, 3.2, 0.0, -1.0)))
    assert lp == pm.LocalPosition(42, 100.0, 50.0, -80.0, 3.200000047683716, 0.0, -1.0)
    assert lp.ground_m == (100.0, 50.0, 80.0)
    assert pm.ground_to_ned(1.0, 2.0, 87.8) == (1.0, 2.0, -87.8)  # z = -alt
    assert pm.ned_to_ground(*pm.ground_to_ned(5.0, 6.0, 7.0)) == (5.0, 6.0, 7.0)


def test_georeferencing_numbers() -> None:
    # Spherical-earth rule of thumb: 100 m of latitude ~ 0.000899 deg (R = 6371 km).
    lat, lon, alt = pm.ned_to_geodetic(pm.GeoOrigin(45.0, 0.0, 0.0), 100.0, 0.0, 0.0)
    assert lat - 45.0 == pytest.approx(0.000899, abs=2e-6) and lon == 0.0 and alt == 0.0
    # WGS84 meridian radius at the equator is a(1 - e^2) = 6335439 m: 100 m = 0.00090437 deg.
    assert pm.ned_to_geodetic(pm.GeoOrigin(0.0, 0.0, 0.0), 100.0, 0.0, 0.0)[0] == pytest.approx(9.04369e-4, rel=1e-5)
    m_r, n_r = pm.earth_radii_m(0.0)
    assert m_r == pytest.approx(6335439.327, abs=1e-3) and n_r == pm.WGS84_A_M
    m_r, n_r = pm.earth_radii_m(90.0)
    assert m_r == pytest.approx(n_r) == pytest.approx(6399593.626, abs=1e-3)
    # At the default origin (22.3364 N): 100 m north and 100 m east.
    lat, lon, alt = pm.ned_to_geodetic(ORIGIN, 100.0, 100.0, -50.0)
    m_r, n_r = pm.earth_radii_m(ORIGIN.lat_deg)
    assert lat - ORIGIN.lat_deg == pytest.approx(math.degrees(100.0 / m_r), rel=1e-12)
    # M = 6344639.0 m, N = 6381222.7 m at 22.3364 deg (WGS84).
    assert m_r == pytest.approx(6344638.97, abs=0.01) and n_r == pytest.approx(6381222.72, abs=0.01)
    assert lat - ORIGIN.lat_deg == pytest.approx(0.000903058, abs=1e-9)
    assert lon - ORIGIN.lon_deg == pytest.approx(0.000970715, abs=1e-9)
    assert alt == 62.0
    # Haversine on a mean sphere agrees with the ellipsoidal tangent plane to ~0.5 %.
    p1, p2 = math.radians(ORIGIN.lat_deg), math.radians(lat)
    dl = math.radians(lon - ORIGIN.lon_deg)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    assert 2 * 6371008.8 * math.asin(math.sqrt(a)) == pytest.approx(100.0 * math.sqrt(2), rel=5e-3)
    # Inverse.
    n, e, d = pm.geodetic_to_ned(ORIGIN, lat, lon, alt)
    assert (n, e, d) == pytest.approx((100.0, 100.0, -50.0), abs=1e-9)


def test_global_position_int_round_trip() -> None:
    msg = pm.global_position_int(ORIGIN, 5000, 100.0, 0.0, -80.0, 3.2, -0.04, 0.5, heading_deg=359.996)
    gp = pm.parse_global_position(_roundtrip(msg))
    assert gp is not None
    assert msg.lat == round((ORIGIN.lat_deg + 0.000903058) * 1e7) == 223373031
    assert msg.lon == 1142655000
    assert msg.alt == 92000 and msg.relative_alt == 80000  # mm AMSL (12 + 80 m), mm above home
    assert (msg.vx, msg.vy, msg.vz) == (320, -4, 50)  # cm/s
    assert msg.hdg == 0  # 35999.6 cdeg rounds to 36000 = 0
    assert gp.lat_deg == pytest.approx(22.3373031) and gp.alt_amsl_m == 92.0 and gp.relative_alt_m == 80.0
    unknown = pm.parse_global_position(_roundtrip(pm.global_position_int(ORIGIN, 0, 0.0, 0.0, 0.0)))
    assert unknown is not None and unknown.heading_deg is None


def test_sys_status_and_battery_status_round_trip() -> None:
    st_ = pm.parse_power(_roundtrip(pm.sys_status(22.2, 85.0 / 22.2, 76)))
    assert st_ == pm.PowerStatus(22.2, 3.83, 76, None, None, None)
    bs = pm.parse_power(_roundtrip(pm.battery_status(22.2, 3.829, 76, 3828.8, 306000.0, 11000)))
    assert bs == pm.PowerStatus(22.2, 3.83, 76, 3829.0, 306000.0, 11000)
    msg = pm.battery_status(70.0, 1.0, 50, 0.0, 0.0)
    assert list(msg.voltages[:3]) == [65534, 4466, 65535]  # > 65.534 V: the spec's split over cells 0 and 1
    high = pm.parse_power(_roundtrip(msg))
    assert high is not None and high.voltage_v == pytest.approx(70.0)
    low = _roundtrip(pm.battery_status(22.2, 1.0, 4, 0.0, 0.0))
    assert low.charge_state == mavlink2.MAV_BATTERY_CHARGE_STATE_CRITICAL
    sysm = _roundtrip(pm.sys_status(22.2, 0.0, 100))
    assert sysm.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    assert sysm.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    assert sysm.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_GEOFENCE


def test_named_value_float_round_trip() -> None:
    nv = pm.parse_named_value(_roundtrip(pm.named_value_float(pm.NAME_QUEUE_BITS, 1234567.0, 77)))
    assert nv == pm.NamedValue(77, "queue_bits", 1234567.0)
    nv = pm.parse_named_value(_roundtrip(pm.named_value_float(pm.NAME_URGENCY, 12.5)))
    assert nv is not None and nv.name == "urgency" and nv.value == 12.5
    with pytest.raises(ValueError):
        pm.named_value_float("longer_than_ten", 1.0)


def test_commands_round_trip() -> None:
    arm = _roundtrip(pm.arm_command(4, True))
    assert (arm.command, arm.param1, arm.target_system, arm.target_component) == (
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 4, 1)
    mode = _roundtrip(pm.set_mode_command(4, pm.ARDUPILOT_COPTER_GUIDED))
    assert (mode.command, mode.param1, mode.param2) == (
        mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4.0)
    ack = _roundtrip(pm.command_ack(400, mavlink2.MAV_RESULT_ACCEPTED, 4, 191))
    assert (ack.command, ack.result, ack.target_component) == (400, 0, 191)
    home = _roundtrip(pm.home_position(ORIGIN, 100.0, 0.0, 0.0))
    assert home.latitude == 223373031 and home.altitude == 12000


def test_sequence_advances_and_several_messages_per_datagram() -> None:
    tx, rx = _pair()
    buf = pm.encode_all(tx, [pm.heartbeat_companion(), pm.local_position_ned(1, 1, 2, 3), pm.heartbeat_companion()])
    dec = pm.decode(rx, buf)
    assert [m.get_type() for m in dec.messages] == ["HEARTBEAT", "LOCAL_POSITION_NED", "HEARTBEAT"]
    assert [m.get_seq() for m in dec.messages] == [0, 1, 2]
    assert tx.seq == 3


def test_path_speed() -> None:
    assert pm.path_speed_m_s(8.0, 5, 0.5) == pytest.approx(3.2)
    assert pm.time_boot_ms(2.5) == 2500 and pm.time_boot_ms(-1.0) == 0


# ---- signing ---------------------------------------------------------------------------------

KEY = bytes(range(32))


def _signed_pair(key_tx: bytes | None = KEY, key_rx: bytes = KEY) -> tuple[mavlink2.MAVLink, mavlink2.MAVLink]:
    tx, rx = _pair()
    if key_tx is not None:
        pm.enable_signing(tx, key_tx, link_id=2)
    pm.enable_signing(rx, key_rx)
    return tx, rx


def test_signed_message_accepted_and_flagged() -> None:
    tx, rx = _signed_pair()
    buf = pm.encode(tx, pm.heartbeat_companion())
    assert buf[2] & mavlink2.MAVLINK_IFLAG_SIGNED and len(buf) == 12 + 9 + 13  # header, payload, signature
    dec = pm.decode(rx, buf)
    assert len(dec.messages) == 1 and dec.rejected_signature == 0 and pm.is_signed(dec.messages[0])
    # A receiver without a key takes signed messages as they are.
    assert len(pm.decode(pm.new_mavlink(1, 1), pm.encode(tx, pm.heartbeat_companion())).messages) == 1


@pytest.mark.parametrize("case", ["unsigned", "wrong_key", "tampered", "replayed"])
def test_signing_rejects(case: str) -> None:
    tx, rx = _signed_pair(None if case == "unsigned" else (bytes(32) if case == "wrong_key" else KEY))
    buf = bytearray(pm.encode(tx, pm.setpoint_local_ned(3, 1, 1.0, 2.0, -3.0)))
    if case == "tampered":
        buf[-1] ^= 0x01
    if case == "replayed":
        assert len(pm.decode(rx, bytes(buf)).messages) == 1
    dec = pm.decode(rx, bytes(buf))
    assert dec.messages == [] and dec.rejected_signature == 1 and dec.bad == 0


def test_allow_unsigned_callback() -> None:
    tx, rx = _pair()
    pm.enable_signing(rx, KEY, allow_unsigned=lambda _mav, msg_id: msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
    assert len(pm.decode(rx, pm.encode(tx, pm.heartbeat_companion())).messages) == 1
    assert pm.decode(rx, pm.encode(tx, pm.local_position_ned(0, 0, 0, 0))).rejected_signature == 1


def _forged_future_packet() -> bytes:
    """A packet of the genuine stream (link 2, system 3, component 191) signed with the wrong key,
    carrying a timestamp an hour ahead."""
    forger = pm.new_mavlink(3, pm.COMP_COMPANION)
    pm.enable_signing(forger, bytes(32), link_id=2)
    forger.signing.timestamp = pm.signing_timestamp() + 3600 * 100_000
    forger.signing.sign_outgoing = True
    return pm.heartbeat_companion().pack(forger)


def test_forged_timestamp_does_not_lock_out_the_genuine_stream() -> None:
    tx, rx = _signed_pair()
    assert len(pm.decode(rx, pm.encode(tx, pm.heartbeat_companion())).messages) == 1
    assert pm.decode(rx, _forged_future_packet()).rejected_signature == 1
    assert len(pm.decode(rx, pm.encode(tx, pm.heartbeat_companion())).messages) == 1


def test_stock_pymavlink_is_locked_out_by_a_forged_timestamp() -> None:
    """Why `new_mavlink` uses its own check: stock pymavlink stores the stream timestamp before the HMAC test."""
    tx = pm.new_mavlink(3, pm.COMP_COMPANION)
    pm.enable_signing(tx, KEY, link_id=2)
    stock = mavlink2.MAVLink(None, 3, 1)
    stock.robust_parsing = True
    pm.enable_signing(stock, KEY)
    assert len(pm.decode(stock, pm.encode(tx, pm.heartbeat_companion())).messages) == 1
    assert pm.decode(stock, _forged_future_packet()).rejected_signature == 1
    assert pm.decode(stock, pm.encode(tx, pm.heartbeat_companion())).rejected_signature == 1


def test_signing_timestamp_units() -> None:
    assert pm.signing_timestamp(pm.SIGNING_EPOCH_UNIX_S + 1.0) == 100_000  # 10 us units
    tx, _ = _signed_pair()
    before = tx.signing.timestamp
    pm.encode(tx, pm.heartbeat_companion())
    assert tx.signing.timestamp >= before + 1


def test_key_files(tmp_path: Path) -> None:
    hex_file = tmp_path / "k.hex"
    key = pm.generate_key_file(hex_file)
    assert len(key) == 32 and pm.load_key(hex_file) == key
    assert stat.S_IMODE(hex_file.stat().st_mode) == 0o600
    assert hex_file.read_text() == key.hex() + "\n"
    raw = tmp_path / "k.bin"
    raw.write_bytes(KEY)
    assert pm.load_key(raw) == KEY
    (tmp_path / "k0x").write_text("  0x" + KEY.hex().upper() + "\r\n")
    assert pm.load_key(tmp_path / "k0x") == KEY
    for bad in (b"abc", KEY.hex()[:-2].encode(), b"zz" * 32, b"\xff" * 40):
        with pytest.raises(ValueError):
            pm.parse_key(bad)
    with pytest.raises(ValueError):
        pm.enable_signing(pm.new_mavlink(1, 1), b"short")
    assert pm.key_from_passphrase("secret") == hashlib.sha256(b"secret").digest()
    assert genkey_main(["genkey", str(tmp_path / "cli.key")]) == 0
    assert len(pm.load_key(tmp_path / "cli.key")) == 32
    assert genkey_main(["genkey", str(tmp_path / "mavproxy.key"), "--passphrase", "secret"]) == 0
    assert pm.load_key(tmp_path / "mavproxy.key") == pm.key_from_passphrase("secret")  # MAVProxy's `signing setup`
    assert stat.S_IMODE((tmp_path / "mavproxy.key").stat().st_mode) == 0o600


# ---- garbage ---------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=600))
def test_decode_never_raises_on_garbage(data: bytes) -> None:
    rx = pm.new_mavlink(1, 1)
    dec = pm.decode(rx, data)
    assert dec.bad >= 0 and dec.rejected_signature >= 0
    # Datagram semantics: garbage never spoils the next good datagram.
    tx = pm.new_mavlink(2, 1)
    after = pm.decode(rx, pm.encode(tx, pm.heartbeat_autopilot()))
    assert [m.get_type() for m in after.messages] == ["HEARTBEAT"]


@settings(max_examples=200, deadline=None)
@given(prefix=st.binary(max_size=64), flip=st.integers(0, 200), signed=st.booleans())
def test_decode_never_raises_on_corrupted_messages(prefix: bytes, flip: int, signed: bool) -> None:
    tx, rx = _signed_pair() if signed else _pair()
    buf = bytearray(pm.encode(tx, pm.setpoint_local_ned(3, 1, 1.0, 2.0, -3.0, 1.0, 0.0, 0.0)))
    buf[flip % len(buf)] ^= 0xA5
    dec = pm.decode(rx, prefix + bytes(buf) + struct.pack("<B", 0xFD))
    assert len(dec.messages) <= 2  # a corrupted byte may still leave a (CRC-valid) prefix message
    for m in dec.messages:
        pm.parse_setpoint(m)


@pytest.mark.parametrize("signed", [False, True])
def test_unknown_message_ids_are_dropped(signed: bool) -> None:
    """pymavlink hands back unknown ids before checking CRC or signature: they must not count as valid."""
    tx, rx = _pair()
    if signed:
        pm.enable_signing(rx, KEY)
    buf = bytearray(pm.encode(tx, pm.heartbeat_companion()))
    buf[7:10] = (60000).to_bytes(3, "little")  # an id no dialect knows; CRC now wrong, signature absent
    dec = pm.decode(rx, bytes(buf))
    assert dec.messages == [] and dec.unknown == 1 and dec.bad == 0
