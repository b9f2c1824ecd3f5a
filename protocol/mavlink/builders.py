"""Message builders: SI values in, MAVLink messages with wire units out."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    pass
from protocol.mavlink.constants import (
    COMP_AUTOPILOT,
    FRAME_LOCAL_NED,
    INT16_MAX,
    TYPE_MASK_POSITION_VELOCITY,
    UINT16_MAX,
)
from protocol.mavlink.frames import GeoOrigin, ned_to_geodetic
from protocol.mavlink.views import Setpoint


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


