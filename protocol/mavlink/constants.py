"""MAVLink identities, type masks, modes, WGS84 and time constants of the twin's links."""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeAlias

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    pass

MAVLinkMessage: TypeAlias = mavlink2.MAVLink_message



COMP_AUTOPILOT = mavlink2.MAV_COMP_ID_AUTOPILOT1
"""Component id of a flight controller (1)."""
COMP_COMPANION = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
"""Component id of a UAV agent, the companion computer (191); it shares its vehicle's system id."""
GCS_SYSTEM_ID = 255
"""Conventional system id of a ground station."""

_IGNORE_ACCEL = (mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
                 | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_IGNORE_YAW = mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
IGNORE_POSITION = (mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE)
IGNORE_VELOCITY = (mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
TYPE_MASK_POSITION_VELOCITY = _IGNORE_ACCEL | _IGNORE_YAW
"""Use position and velocity feed-forward; ignore acceleration, yaw and yaw rate (0x0DC0 = 3520)."""
TYPE_MASK_POSITION = TYPE_MASK_POSITION_VELOCITY | IGNORE_VELOCITY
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


