"""What a companion computer says to, and reads from, a real autopilot (ArduPilot, PX4) to bring it up:
message-rate requests, the EKF origin, home, arming, takeoff, speed, landing, and STATUSTEXT / COMMAND_ACK /
GPS_GLOBAL_ORIGIN parsers. SI values in, MAVLink messages with wire units out (like `builders`).

Also `StreamDecoder`: a TCP link (ArduPilot SITL's 5760, mavlink-router's TCP server) is a byte stream,
not datagrams, so a packet may arrive in pieces; unlike `codec.decode` it keeps the unfinished tail.
"""

from __future__ import annotations

import math
from typing import NamedTuple, cast

from pymavlink.dialects.v20 import common as mavlink2

from protocol.mavlink.builders import command_long
from protocol.mavlink.codec import Decoded, sort_parsed
from protocol.mavlink.constants import COMP_AUTOPILOT, MAVLinkMessage
from protocol.mavlink.frames import GeoOrigin
from protocol.mavlink.parsers import msg_type

AUTOPILOT_ARDUPILOT = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
AUTOPILOT_PX4 = mavlink2.MAV_AUTOPILOT_PX4
AUTOPILOT_NAMES = {mavlink2.MAV_AUTOPILOT_GENERIC: "generic", AUTOPILOT_ARDUPILOT: "ArduPilot",
                   AUTOPILOT_PX4: "PX4", mavlink2.MAV_AUTOPILOT_INVALID: "none (not an autopilot)"}

COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD",
                23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}
"""ArduCopter's custom_mode numbers."""
COPTER_GUIDED = 4
COPTER_LAND = 9
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE"}
"""PX4's main modes (custom_mode bits 16..23)."""
PX4_AUTO_LAND = (4 << 16) | (6 << 24)
"""PX4 custom_mode AUTO.LAND (main mode 4, sub mode 6)."""

MAV_RESULT_NAMES = {mavlink2.MAV_RESULT_ACCEPTED: "accepted", mavlink2.MAV_RESULT_TEMPORARILY_REJECTED:
                    "temporarily rejected", mavlink2.MAV_RESULT_DENIED: "denied", mavlink2.MAV_RESULT_UNSUPPORTED:
                    "unsupported", mavlink2.MAV_RESULT_FAILED: "failed", mavlink2.MAV_RESULT_IN_PROGRESS:
                    "in progress", 6: "cancelled"}

# severities at or below this one (EMERGENCY 0 .. WARNING 4) are what an operator must see
SEVERITY_WARNING = mavlink2.MAV_SEVERITY_WARNING


def mode_name(autopilot: int, custom_mode: int) -> str:
    """A human name of a HEARTBEAT's custom_mode ("GUIDED", "OFFBOARD", "mode 42")."""
    if autopilot == AUTOPILOT_PX4:
        return PX4_MAIN_MODES.get((custom_mode >> 16) & 0xFF, f"mode {custom_mode:#x}")
    return COPTER_MODES.get(custom_mode, f"mode {custom_mode}")


# ---- builders ---------------------------------------------------------------------------------

def set_message_interval(target_system: int, message_id: int, rate_hz: float,
                         target_component: int = COMP_AUTOPILOT) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_SET_MESSAGE_INTERVAL: stream `message_id` at `rate_hz` (0 or less: stop it)."""
    interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
    return command_long(target_system, target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                        [message_id, interval_us])


def request_message(target_system: int, message_id: int,
                    target_component: int = COMP_AUTOPILOT) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_REQUEST_MESSAGE: send `message_id` once (e.g. GPS_GLOBAL_ORIGIN, HOME_POSITION)."""
    return command_long(target_system, target_component, mavlink2.MAV_CMD_REQUEST_MESSAGE, [message_id])


def set_gps_global_origin(target_system: int, origin: GeoOrigin) -> mavlink2.MAVLink_set_gps_global_origin_message:
    """SET_GPS_GLOBAL_ORIGIN: the EKF's local NED origin (degE7, mm AMSL). ArduPilot takes it only while its
    EKF has no origin yet (before it uses GPS); it answers with GPS_GLOBAL_ORIGIN when it did."""
    return mavlink2.MAVLink_set_gps_global_origin_message(
        target_system, round(origin.lat_deg * 1e7), round(origin.lon_deg * 1e7), round(origin.alt_m * 1000.0))


def set_home_command(target_system: int, origin: GeoOrigin | None = None,
                     target_component: int = COMP_AUTOPILOT) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_DO_SET_HOME: at `origin` (lat, lon, alt AMSL), or at the vehicle's current position (None)."""
    if origin is None:
        return command_long(target_system, target_component, mavlink2.MAV_CMD_DO_SET_HOME, [1])
    return command_long(target_system, target_component, mavlink2.MAV_CMD_DO_SET_HOME,
                        [0, 0, 0, math.nan, origin.lat_deg, origin.lon_deg, origin.alt_m])


def takeoff_command(target_system: int, alt_m: float,
                    target_component: int = COMP_AUTOPILOT) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_NAV_TAKEOFF to `alt_m` above home (ArduCopter in GUIDED; yaw and position unchanged)."""
    return command_long(target_system, target_component, mavlink2.MAV_CMD_NAV_TAKEOFF,
                        [0, 0, 0, math.nan, math.nan, math.nan, alt_m])


def change_speed_command(target_system: int, speed_m_s: float,
                         target_component: int = COMP_AUTOPILOT) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_DO_CHANGE_SPEED: ground speed (type 1) `speed_m_s`, throttle unchanged (-1)."""
    return command_long(target_system, target_component, mavlink2.MAV_CMD_DO_CHANGE_SPEED, [1, speed_m_s, -1])


def land_command(target_system: int, target_component: int = COMP_AUTOPILOT) -> mavlink2.MAVLink_command_long_message:
    """MAV_CMD_NAV_LAND where the vehicle is."""
    return command_long(target_system, target_component, mavlink2.MAV_CMD_NAV_LAND,
                        [0, 0, 0, math.nan, math.nan, math.nan, math.nan])


# ---- parsers ----------------------------------------------------------------------------------

class StatusText(NamedTuple):
    """STATUSTEXT: a line from the autopilot (e.g. "PreArm: Need Position Estimate")."""

    severity: int
    text: str


class CommandAck(NamedTuple):
    command: int
    result: int

    @property
    def accepted(self) -> bool:
        return self.result == mavlink2.MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        return MAV_RESULT_NAMES.get(self.result, f"result {self.result}")


def parse_statustext(msg: MAVLinkMessage) -> StatusText | None:
    if msg_type(msg) != "STATUSTEXT":
        return None
    m = cast(mavlink2.MAVLink_statustext_message, msg)
    raw: object = m.text
    text = raw if isinstance(raw, str) else bytes(cast(bytes, raw)).decode("ascii", errors="replace")
    return StatusText(int(m.severity), text.rstrip("\x00").strip())


def parse_command_ack(msg: MAVLinkMessage) -> CommandAck | None:
    if msg_type(msg) != "COMMAND_ACK":
        return None
    m = cast(mavlink2.MAVLink_command_ack_message, msg)
    return CommandAck(int(m.command), int(m.result))


def parse_gps_global_origin(msg: MAVLinkMessage) -> GeoOrigin | None:
    """GPS_GLOBAL_ORIGIN: the EKF's local NED origin."""
    if msg_type(msg) != "GPS_GLOBAL_ORIGIN":
        return None
    m = cast(mavlink2.MAVLink_gps_global_origin_message, msg)
    return GeoOrigin(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)


# ---- a byte stream ----------------------------------------------------------------------------

class StreamDecoder:
    """Decode a MAVLink byte stream (TCP) chunk by chunk, keeping an unfinished packet for the next chunk.

    Uses `mav`'s parser (its signing state included); garbage is skipped and counted, never raised.
    """

    def __init__(self, mav: mavlink2.MAVLink) -> None:
        self.mav = mav

    def feed(self, data: bytes) -> Decoded:
        bad = 0
        try:
            parsed = self.mav.parse_buffer(data) or []
        except Exception:  # robust parsing makes MAVError BAD_DATA; anything else: drop what is buffered
            parsed = []
            bad += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return sort_parsed(parsed, bad)
