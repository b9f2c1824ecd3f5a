"""MAVLink 2 building, parsing and signing, shared by the twin's flight controllers and the agents.

Transport-independent: everything works on `MAVLink` objects with in-memory buffers (`file=None`,
`msg.pack(mav)`, `mav.parse_buffer(data)`), never on sockets (ARCHITECTURE.md §4.7). The UDP shells are
`twin/mavlink_endpoint.py` and `agents/mavlink_link.py`.

Frames and units
----------------
* Ground coordinates of the twin: x in [0, width] is **north**, y in [0, height] is **east**, the
  altitude `alt_m` is above the area's ground (`Area.origin_alt_m`). MAVLink local NED has its origin
  at the area corner (0, 0) on the ground, so `north = x`, `east = y`, `down = -alt`.
* GLOBAL_POSITION_INT is georeferenced from that origin by a flat-earth (tangent plane) conversion
  with the WGS84 meridian and prime-vertical radii at the origin latitude: good to centimetres over a
  600 m area. lat/lon in degE7, alt in mm AMSL, relative_alt in mm above the origin (home) ground.
* MAVLink fields keep their wire units (ms, mm, cm/s, cdeg, mV, cA, mAh, hJ); the decoded NamedTuples
  below carry SI units with the unit in every name.

Signing (MAVLink 2 message signing)
-----------------------------------
A link key is 32 bytes. Key files (`load_key`) hold either exactly 32 raw bytes, or the key as 64
hexadecimal characters (surrounding whitespace and a trailing newline allowed, optional `0x`).
`generate_key_file` writes a fresh random key in the hex form with mode 0600.
`key_from_passphrase` gives the key MAVProxy's `signing setup <passphrase>` uses (SHA-256 of the
passphrase), for interoperating with it. `enable_signing` signs everything a `MAVLink` object packs and
makes its parser reject incoming unsigned, wrongly signed or replayed (timestamp not increasing)
messages; rejected packets come out of `decode` counted in `Decoded.rejected_signature`.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before any pymavlink import: mavutil picks its dialect at import

import hashlib
import math
import secrets
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple, TypeAlias, cast

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    from core.config import Area

MAVLinkMessage: TypeAlias = mavlink2.MAVLink_message

# ---------------------------------------------------------------------------------------------
# Identities and constants

COMP_AUTOPILOT = mavlink2.MAV_COMP_ID_AUTOPILOT1
"""Component id of a flight controller (1)."""
COMP_COMPANION = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
"""Component id of a UAV agent, the companion computer (191); it shares its vehicle's system id."""
GCS_SYSTEM_ID = 255
"""Conventional system id of a ground station."""

_IGNORE_ACCEL = (mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
                 | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_IGNORE_YAW = mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
_IGNORE_POSITION = (mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_IGNORE_VELOCITY = (mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
TYPE_MASK_POSITION_VELOCITY = _IGNORE_ACCEL | _IGNORE_YAW
"""Use position and velocity feed-forward; ignore acceleration, yaw and yaw rate (0x0DC0 = 3520)."""
TYPE_MASK_POSITION = TYPE_MASK_POSITION_VELOCITY | _IGNORE_VELOCITY
"""Position only (0x0DF8 = 3576)."""

FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED

BASE_MODE_GUIDED_ARMED = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
                          | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
"""base_mode of an armed vehicle in guided/offboard flight (CUSTOM | GUIDED | ARMED = 137)."""
PX4_CUSTOM_MODE_OFFBOARD = 6 << 16
"""PX4's custom_mode for OFFBOARD (main mode 6 in bits 16..23)."""
ARDUPILOT_COPTER_GUIDED = 4
"""ArduCopter's custom_mode for GUIDED."""

NAME_QUEUE_BITS = "queue_bits"
"""NAMED_VALUE_FLOAT name of the UAV's edge queue Q_k (bits). Exactly the 10 characters the field holds."""
NAME_URGENCY = "urgency"
"""NAMED_VALUE_FLOAT name of the network urgency (mean sensor staleness, slots)."""

UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF

# WGS84
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

SIGNING_EPOCH_UNIX_S = 1420070400
"""MAVLink signing timestamps count 10 microsecond units since 2015-01-01 00:00:00 UTC."""
KEY_BYTES = 32


def path_speed_m_s(step_m: float, slots_per_step: int, slot_s: float) -> float:
    """The speed that flies one path step in one path step's time: step_m / (slots_per_step * slot_s).

    3.2 m/s at the paper's defaults (8 m per 5 slots of 0.5 s, MODEL.md §1.3).
    """
    return step_m / (slots_per_step * slot_s)


def time_boot_ms(now_s: float) -> int:
    """A `time_boot_ms` field (uint32, wraps after 49.7 days) from seconds since boot."""
    return int(max(now_s, 0.0) * 1000.0) & 0xFFFFFFFF


# ---------------------------------------------------------------------------------------------
# Frames: ground <-> local NED <-> geodetic


class GeoOrigin(NamedTuple):
    """Geodetic position of local NED (0, 0, 0): the area corner (x, y) = (0, 0) on the ground."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    """ground altitude AMSL."""

    @classmethod
    def from_area(cls, area: Area) -> GeoOrigin:
        """From a `core.config.Area` (its origin_lat_deg, origin_lon_deg, origin_alt_m)."""
        return cls(float(area.origin_lat_deg), float(area.origin_lon_deg), float(area.origin_alt_m))


def earth_radii_m(lat_deg: float) -> tuple[float, float]:
    """(meridian radius M, prime-vertical radius N) of the WGS84 ellipsoid at a latitude, metres."""
    s = math.sin(math.radians(lat_deg))
    w = 1.0 - WGS84_E2 * s * s
    return WGS84_A_M * (1.0 - WGS84_E2) / w ** 1.5, WGS84_A_M / math.sqrt(w)


def ned_to_geodetic(origin: GeoOrigin, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """Local NED (metres from the origin) to (lat_deg, lon_deg, alt_m AMSL), flat-earth at the origin."""
    m_r, n_r = earth_radii_m(origin.lat_deg)
    lat = origin.lat_deg + math.degrees(north_m / m_r)
    lon = origin.lon_deg + math.degrees(east_m / (n_r * math.cos(math.radians(origin.lat_deg))))
    return lat, lon, origin.alt_m - down_m


def geodetic_to_ned(origin: GeoOrigin, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """Inverse of `ned_to_geodetic`: (north_m, east_m, down_m)."""
    m_r, n_r = earth_radii_m(origin.lat_deg)
    north = math.radians(lat_deg - origin.lat_deg) * m_r
    east = math.radians(lon_deg - origin.lon_deg) * n_r * math.cos(math.radians(origin.lat_deg))
    return north, east, origin.alt_m - alt_m


def ground_to_ned(x_m: float, y_m: float, alt_m: float) -> tuple[float, float, float]:
    """Twin ground coordinates (x north, y east, altitude up) to local NED: (x, y, -alt)."""
    return x_m, y_m, -alt_m


def ned_to_ground(north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """Local NED to twin ground coordinates (x_m, y_m, alt_m) = (north, east, -down)."""
    return north_m, east_m, -down_m


# ---------------------------------------------------------------------------------------------
# MAVLink objects, encoding, decoding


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
    msgs: list[MAVLinkMessage] = []
    bad = rejected = unknown = 0
    try:
        parsed = mav.parse_buffer(data) or []
    except Exception:  # robust parsing turns MAVError into BAD_DATA; anything else is still garbage
        parsed = []
        bad += 1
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
    if mav.buf_len() > 0:
        bad += 1
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False
    return Decoded(msgs, bad, rejected, unknown)


# ---------------------------------------------------------------------------------------------
# Signing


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


# ---------------------------------------------------------------------------------------------
# Decoded values (SI units)


class Setpoint(NamedTuple):
    """A position (+ velocity feed-forward) target in local NED, from SET_/POSITION_TARGET_LOCAL_NED."""

    target_system: int
    """0 for the POSITION_TARGET_LOCAL_NED echo (it has no target)."""
    target_component: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    type_mask: int
    frame: int
    time_boot_ms: int

    @property
    def alt_m(self) -> float:
        """Altitude above the origin ground, -down."""
        return -self.down_m

    @property
    def uses_position(self) -> bool:
        return not (self.type_mask & _IGNORE_POSITION)

    @property
    def uses_velocity(self) -> bool:
        return (self.type_mask & _IGNORE_VELOCITY) != _IGNORE_VELOCITY


class LocalPosition(NamedTuple):
    """LOCAL_POSITION_NED in metres and m/s."""

    time_boot_ms: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float

    @property
    def ground_m(self) -> tuple[float, float, float]:
        """(x_m, y_m, alt_m) in twin ground coordinates."""
        return ned_to_ground(self.north_m, self.east_m, self.down_m)


class GlobalPosition(NamedTuple):
    """GLOBAL_POSITION_INT in degrees, metres and m/s."""

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    heading_deg: float | None
    """None when the field is UINT16_MAX (unknown)."""


class Heartbeat(NamedTuple):
    """HEARTBEAT fields and what the mode flags say."""

    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def guided(self) -> bool:
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED)

    @property
    def is_autopilot(self) -> bool:
        return self.autopilot != mavlink2.MAV_AUTOPILOT_INVALID


class PowerStatus(NamedTuple):
    """Battery state from SYS_STATUS (voltage, current, percent) or BATTERY_STATUS (all fields)."""

    voltage_v: float
    current_a: float
    remaining_pct: int
    """-1 when unknown."""
    consumed_mah: float | None
    """BATTERY_STATUS only."""
    energy_consumed_j: float | None
    """BATTERY_STATUS only."""
    time_remaining_s: int | None
    """BATTERY_STATUS only; 0 means no estimate."""


class NamedValue(NamedTuple):
    """NAMED_VALUE_FLOAT."""

    time_boot_ms: int
    name: str
    value: float


# ---------------------------------------------------------------------------------------------
# Builders


def _f32(v: float) -> float:
    return float(v)


def _clip_int(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return hi
    return int(min(max(round(v), lo), hi))


def setpoint_local_ned(target_system: int, target_component: int, north_m: float, east_m: float, down_m: float,
                       vn_m_s: float = 0.0, ve_m_s: float = 0.0, vd_m_s: float = 0.0, *, time_boot_ms: int = 0,
                       type_mask: int = TYPE_MASK_POSITION_VELOCITY,
                       frame: int = FRAME_LOCAL_NED) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    """SET_POSITION_TARGET_LOCAL_NED: fly to (north, east, down) with a velocity feed-forward (m/s)."""
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target_system, target_component, frame, type_mask,
        _f32(north_m), _f32(east_m), _f32(down_m), _f32(vn_m_s), _f32(ve_m_s), _f32(vd_m_s),
        0.0, 0.0, 0.0, 0.0, 0.0)


def position_target_local_ned(sp: Setpoint, time_boot_ms: int) -> mavlink2.MAVLink_position_target_local_ned_message:
    """POSITION_TARGET_LOCAL_NED: the controller's echo of the setpoint it is flying to."""
    return mavlink2.MAVLink_position_target_local_ned_message(
        time_boot_ms, sp.frame, sp.type_mask, _f32(sp.north_m), _f32(sp.east_m), _f32(sp.down_m),
        _f32(sp.vn_m_s), _f32(sp.ve_m_s), _f32(sp.vd_m_s), 0.0, 0.0, 0.0, 0.0, 0.0)


def heartbeat_companion(system_status: int = mavlink2.MAV_STATE_ACTIVE) -> mavlink2.MAVLink_heartbeat_message:
    """A companion computer's HEARTBEAT: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID."""
    return mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID,
                                              0, 0, system_status, 3)


def heartbeat_autopilot(*, armed: bool = True, guided: bool = True, custom_mode: int = 0,
                        autopilot: int = mavlink2.MAV_AUTOPILOT_GENERIC, mav_type: int = mavlink2.MAV_TYPE_QUADROTOR,
                        system_status: int = mavlink2.MAV_STATE_ACTIVE) -> mavlink2.MAVLink_heartbeat_message:
    """A flight controller's HEARTBEAT (quadrotor, generic autopilot, CUSTOM|GUIDED|ARMED while flying)."""
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if guided:
        base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return mavlink2.MAVLink_heartbeat_message(mav_type, autopilot, base, custom_mode, system_status, 3)


def local_position_ned(time_boot_ms: int, north_m: float, east_m: float, down_m: float, vn_m_s: float = 0.0,
                       ve_m_s: float = 0.0, vd_m_s: float = 0.0) -> mavlink2.MAVLink_local_position_ned_message:
    """LOCAL_POSITION_NED (metres, m/s)."""
    return mavlink2.MAVLink_local_position_ned_message(time_boot_ms, _f32(north_m), _f32(east_m), _f32(down_m),
                                                       _f32(vn_m_s), _f32(ve_m_s), _f32(vd_m_s))


def global_position_int(origin: GeoOrigin, time_boot_ms: int, north_m: float, east_m: float, down_m: float,
                        vn_m_s: float = 0.0, ve_m_s: float = 0.0, vd_m_s: float = 0.0,
                        heading_deg: float | None = None) -> mavlink2.MAVLink_global_position_int_message:
    """GLOBAL_POSITION_INT from a local NED position: lat/lon degE7, alt mm AMSL, relative_alt mm, cm/s, cdeg."""
    lat, lon, alt = ned_to_geodetic(origin, north_m, east_m, down_m)
    hdg = UINT16_MAX if heading_deg is None else round(heading_deg * 100.0) % 36000
    return mavlink2.MAVLink_global_position_int_message(
        time_boot_ms, _clip_int(lat * 1e7, -900_000_000, 900_000_000),
        _clip_int(lon * 1e7, -1_800_000_000, 1_800_000_000),
        _clip_int(alt * 1000.0, -(2**31), 2**31 - 1), _clip_int(-down_m * 1000.0, -(2**31), 2**31 - 1),
        _clip_int(vn_m_s * 100.0, -INT16_MAX, INT16_MAX), _clip_int(ve_m_s * 100.0, -INT16_MAX, INT16_MAX),
        _clip_int(vd_m_s * 100.0, -INT16_MAX, INT16_MAX), hdg)


def home_position(origin: GeoOrigin, north_m: float, east_m: float, down_m: float,
                  time_usec: int = 0) -> mavlink2.MAVLink_home_position_message:
    """HOME_POSITION at a local NED point (ground stations want it before they call a vehicle healthy)."""
    lat, lon, alt = ned_to_geodetic(origin, north_m, east_m, down_m)
    return mavlink2.MAVLink_home_position_message(round(lat * 1e7), round(lon * 1e7), round(alt * 1e3),
                                                  _f32(north_m), _f32(east_m), _f32(down_m), [1.0, 0.0, 0.0, 0.0],
                                                  0.0, 0.0, 0.0, time_usec)


_SENSORS_PRESENT = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
                    | mavlink2.MAV_SYS_STATUS_AHRS | mavlink2.MAV_SYS_STATUS_PREARM_CHECK
                    | mavlink2.MAV_SYS_STATUS_GEOFENCE)
# PREARM_CHECK healthy = "armable" to ground stations (MAVSDK's Health.is_armable, QGC's "Ready to fly").
# GEOFENCE: the area is one (out-of-area setpoints are rejected); healthy = no breach (MAVProxy's fence module
# announces "fence breach" when the bit is missing from the health word).


def sys_status(voltage_v: float, current_a: float, remaining_pct: int, *, load_permille: int = 0,
               healthy: bool = True) -> mavlink2.MAVLink_sys_status_message:
    """SYS_STATUS with the battery fields (mV, cA, %) and every simulated sensor present, enabled, healthy."""
    health = _SENSORS_PRESENT if healthy else 0
    return mavlink2.MAVLink_sys_status_message(
        _SENSORS_PRESENT, _SENSORS_PRESENT, health, _clip_int(load_permille, 0, 1000),
        _clip_int(voltage_v * 1000.0, 0, UINT16_MAX - 1), _clip_int(current_a * 100.0, -1, INT16_MAX),
        _clip_int(remaining_pct, -1, 100), 0, 0, 0, 0, 0, 0)


def battery_status(voltage_v: float, current_a: float, remaining_pct: int, consumed_mah: float,
                   energy_consumed_j: float, time_remaining_s: int = 0,
                   battery_id: int = 0) -> mavlink2.MAVLink_battery_status_message:
    """BATTERY_STATUS: pack voltage in cell 0 (per-cell unknown), current cA, consumed mAh and hJ, percent, s."""
    mv = voltage_v * 1000.0
    cells = [UINT16_MAX] * 10
    if mv > UINT16_MAX - 1:  # the spec's rule for packs above 65.534 V
        cells[0], cells[1] = UINT16_MAX - 1, _clip_int(mv - (UINT16_MAX - 1), 0, UINT16_MAX - 1)
    else:
        cells[0] = _clip_int(mv, 0, UINT16_MAX - 1)
    charge = mavlink2.MAV_BATTERY_CHARGE_STATE_OK
    if 0 <= remaining_pct <= 5:
        charge = mavlink2.MAV_BATTERY_CHARGE_STATE_CRITICAL
    elif 0 <= remaining_pct <= 15:
        charge = mavlink2.MAV_BATTERY_CHARGE_STATE_LOW
    return mavlink2.MAVLink_battery_status_message(
        battery_id, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO, INT16_MAX, cells,
        _clip_int(current_a * 100.0, -1, INT16_MAX), _clip_int(consumed_mah, -1, 2**31 - 1),
        _clip_int(energy_consumed_j / 100.0, -1, 2**31 - 1), _clip_int(remaining_pct, -1, 100),
        _clip_int(time_remaining_s, 0, 2**31 - 1), charge)


def named_value_float(name: str, value: float, time_boot_ms: int = 0) -> mavlink2.MAVLink_named_value_float_message:
    """NAMED_VALUE_FLOAT (name at most 10 ASCII characters; value sent as float32)."""
    raw = name.encode("ascii")
    if len(raw) > 10:
        raise ValueError(f"NAMED_VALUE_FLOAT names hold 10 characters, {name!r} has {len(raw)}")
    return mavlink2.MAVLink_named_value_float_message(time_boot_ms, raw, float(value))


def command_long(target_system: int, target_component: int, command: int, params: Sequence[float] = (),
                 confirmation: int = 0) -> mavlink2.MAVLink_command_long_message:
    """COMMAND_LONG with up to 7 params (missing ones 0)."""
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    if len(p) != 7:
        raise ValueError("COMMAND_LONG takes at most 7 params")
    return mavlink2.MAVLink_command_long_message(target_system, target_component, command, confirmation, *p)


def command_ack(command: int, result: int, target_system: int = 0,
                target_component: int = 0) -> mavlink2.MAVLink_command_ack_message:
    """COMMAND_ACK for a command (result: MAV_RESULT_*)."""
    return mavlink2.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def set_mode_command(target_system: int, custom_mode: int,
                     target_component: int = COMP_AUTOPILOT) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_DO_SET_MODE with CUSTOM_MODE_ENABLED and the autopilot's custom mode
    (ArduCopter GUIDED = 4, PX4 OFFBOARD: main mode 6 -> param2 = 6)."""
    return command_long(target_system, target_component, mavlink2.MAV_CMD_DO_SET_MODE,
                        [mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode])


def arm_command(target_system: int, arm: bool = True,
                target_component: int = COMP_AUTOPILOT) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_COMPONENT_ARM_DISARM (param1 = 1 arm, 0 disarm)."""
    return command_long(target_system, target_component, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if arm else 0.0])


# ---------------------------------------------------------------------------------------------
# Parsers: a message in, a NamedTuple out (None when it is another type). Matching is by type name, not
# class, so messages parsed by mavutil (ardupilotmega dialect classes) work too.


def msg_type(msg: MAVLinkMessage) -> str:
    """The message's name, e.g. "HEARTBEAT"."""
    return str(msg.get_type())


def parse_setpoint(msg: MAVLinkMessage) -> Setpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED or its POSITION_TARGET_LOCAL_NED echo."""
    t = msg_type(msg)
    if t == "SET_POSITION_TARGET_LOCAL_NED":
        s = cast(mavlink2.MAVLink_set_position_target_local_ned_message, msg)
        return Setpoint(int(s.target_system), int(s.target_component), float(s.x), float(s.y), float(s.z),
                        float(s.vx), float(s.vy), float(s.vz), int(s.type_mask), int(s.coordinate_frame),
                        int(s.time_boot_ms))
    if t == "POSITION_TARGET_LOCAL_NED":
        e = cast(mavlink2.MAVLink_position_target_local_ned_message, msg)
        return Setpoint(0, 0, float(e.x), float(e.y), float(e.z), float(e.vx), float(e.vy), float(e.vz),
                        int(e.type_mask), int(e.coordinate_frame), int(e.time_boot_ms))
    return None


def parse_local_position(msg: MAVLinkMessage) -> LocalPosition | None:
    """LOCAL_POSITION_NED."""
    if msg_type(msg) != "LOCAL_POSITION_NED":
        return None
    m = cast(mavlink2.MAVLink_local_position_ned_message, msg)
    return LocalPosition(int(m.time_boot_ms), float(m.x), float(m.y), float(m.z), float(m.vx), float(m.vy),
                         float(m.vz))


def parse_global_position(msg: MAVLinkMessage) -> GlobalPosition | None:
    """GLOBAL_POSITION_INT."""
    if msg_type(msg) != "GLOBAL_POSITION_INT":
        return None
    m = cast(mavlink2.MAVLink_global_position_int_message, msg)
    hdg = None if int(m.hdg) == UINT16_MAX else int(m.hdg) / 100.0
    return GlobalPosition(int(m.time_boot_ms), m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0, m.relative_alt / 1000.0,
                          m.vx / 100.0, m.vy / 100.0, m.vz / 100.0, hdg)


def parse_heartbeat(msg: MAVLinkMessage) -> Heartbeat | None:
    """HEARTBEAT."""
    if msg_type(msg) != "HEARTBEAT":
        return None
    m = cast(mavlink2.MAVLink_heartbeat_message, msg)
    return Heartbeat(int(m.type), int(m.autopilot), int(m.base_mode), int(m.custom_mode), int(m.system_status))


def parse_power(msg: MAVLinkMessage) -> PowerStatus | None:
    """SYS_STATUS or BATTERY_STATUS."""
    t = msg_type(msg)
    if t == "SYS_STATUS":
        s = cast(mavlink2.MAVLink_sys_status_message, msg)
        return PowerStatus(s.voltage_battery / 1000.0, s.current_battery / 100.0, int(s.battery_remaining),
                           None, None, None)
    if t == "BATTERY_STATUS":
        b = cast(mavlink2.MAVLink_battery_status_message, msg)
        cells = [int(c) for c in b.voltages]
        mv = cells[0] + (cells[1] if cells[0] == UINT16_MAX - 1 and cells[1] != UINT16_MAX else 0)
        return PowerStatus(mv / 1000.0, b.current_battery / 100.0, int(b.battery_remaining),
                           float(b.current_consumed), float(b.energy_consumed) * 100.0, int(b.time_remaining))
    return None


def parse_named_value(msg: MAVLinkMessage) -> NamedValue | None:
    """NAMED_VALUE_FLOAT."""
    if msg_type(msg) != "NAMED_VALUE_FLOAT":
        return None
    m = cast(mavlink2.MAVLink_named_value_float_message, msg)
    raw: object = m.name
    name = raw if isinstance(raw, str) else bytes(cast(bytes, raw)).decode("ascii", errors="replace")
    return NamedValue(int(m.time_boot_ms), name.rstrip("\x00"), float(m.value))


def source(msg: MAVLinkMessage) -> tuple[int, int]:
    """(system id, component id) of the sender."""
    return int(msg.get_srcSystem()), int(msg.get_srcComponent())


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m protocol.mavlink genkey PATH`: write a new signing key file."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m protocol.mavlink", description="MAVLink signing key tools")
    sub = parser.add_subparsers(dest="cmd", required=True)
    gen = sub.add_parser("genkey", help="write a random 32-byte MAVLink signing key as 64 hex characters")
    gen.add_argument("path")
    gen.add_argument("--passphrase", help="derive the key as MAVProxy's `signing setup PASSPHRASE` does "
                                          "(SHA-256), instead of drawing it at random")
    args = parser.parse_args(argv)
    if args.cmd == "genkey":
        if args.passphrase is None:
            generate_key_file(args.path)
        else:
            fd = os.open(args.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(key_from_passphrase(args.passphrase).hex() + "\n")
        print(f"wrote {args.path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
