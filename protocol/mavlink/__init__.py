"""MAVLink 2 building, parsing and signing (a package: constants, frames, signing, codec, views,
builders, parsers), shared by the twin's flight controllers and the agents.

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

import os

os.environ.setdefault("MAVLINK20", "1")  # before any pymavlink import: mavutil picks its dialect at import

from protocol.mavlink.builders import (
    arm_command,
    battery_status,
    command_ack,
    command_long,
    global_position_int,
    heartbeat_autopilot,
    heartbeat_companion,
    home_position,
    local_position_ned,
    named_value_float,
    position_target_local_ned,
    set_mode_command,
    setpoint_local_ned,
    sys_status,
)
from protocol.mavlink.codec import (
    Decoded,
    decode,
    encode,
    encode_all,
    new_mavlink,
)
from protocol.mavlink.constants import (
    ARDUPILOT_COPTER_GUIDED,
    BASE_MODE_GUIDED_ARMED,
    COMP_AUTOPILOT,
    COMP_COMPANION,
    FRAME_LOCAL_NED,
    GCS_SYSTEM_ID,
    INT16_MAX,
    KEY_BYTES,
    NAME_QUEUE_BITS,
    NAME_URGENCY,
    PX4_CUSTOM_MODE_OFFBOARD,
    SIGNING_EPOCH_UNIX_S,
    TYPE_MASK_POSITION,
    TYPE_MASK_POSITION_VELOCITY,
    UINT16_MAX,
    WGS84_A_M,
    WGS84_E2,
    WGS84_F,
    MAVLinkMessage,
    mavlink2,
    path_speed_m_s,
    time_boot_ms,
)
from protocol.mavlink.frames import (
    GeoOrigin,
    earth_radii_m,
    geodetic_to_ned,
    ground_to_ned,
    ned_to_geodetic,
    ned_to_ground,
)
from protocol.mavlink.parsers import (
    msg_type,
    parse_global_position,
    parse_heartbeat,
    parse_local_position,
    parse_named_value,
    parse_power,
    parse_setpoint,
    source,
)
from protocol.mavlink.signing import (
    enable_signing,
    generate_key_file,
    is_signed,
    key_from_passphrase,
    load_key,
    parse_key,
    signing_timestamp,
)
from protocol.mavlink.views import (
    GlobalPosition,
    Heartbeat,
    LocalPosition,
    NamedValue,
    PowerStatus,
    Setpoint,
)

__all__ = [
    "ARDUPILOT_COPTER_GUIDED",
    "BASE_MODE_GUIDED_ARMED",
    "COMP_AUTOPILOT",
    "COMP_COMPANION",
    "FRAME_LOCAL_NED",
    "GCS_SYSTEM_ID",
    "INT16_MAX",
    "KEY_BYTES",
    "NAME_QUEUE_BITS",
    "NAME_URGENCY",
    "PX4_CUSTOM_MODE_OFFBOARD",
    "SIGNING_EPOCH_UNIX_S",
    "TYPE_MASK_POSITION",
    "TYPE_MASK_POSITION_VELOCITY",
    "UINT16_MAX",
    "WGS84_A_M",
    "WGS84_E2",
    "WGS84_F",
    "Decoded",
    "GeoOrigin",
    "GlobalPosition",
    "Heartbeat",
    "LocalPosition",
    "MAVLinkMessage",
    "NamedValue",
    "PowerStatus",
    "Setpoint",
    "arm_command",
    "battery_status",
    "command_ack",
    "command_long",
    "decode",
    "earth_radii_m",
    "enable_signing",
    "encode",
    "encode_all",
    "generate_key_file",
    "geodetic_to_ned",
    "global_position_int",
    "ground_to_ned",
    "heartbeat_autopilot",
    "heartbeat_companion",
    "home_position",
    "is_signed",
    "key_from_passphrase",
    "load_key",
    "local_position_ned",
    "mavlink2",
    "msg_type",
    "named_value_float",
    "ned_to_geodetic",
    "ned_to_ground",
    "new_mavlink",
    "parse_global_position",
    "parse_heartbeat",
    "parse_key",
    "parse_local_position",
    "parse_named_value",
    "parse_power",
    "parse_setpoint",
    "path_speed_m_s",
    "position_target_local_ned",
    "set_mode_command",
    "setpoint_local_ned",
    "signing_timestamp",
    "source",
    "sys_status",
    "time_boot_ms",
]
