"""Parsers: a message in, its SI view out (None for another type); matched by type name, so mavutil's
dialect classes work too."""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    pass
from protocol.mavlink.constants import UINT16_MAX, MAVLinkMessage
from protocol.mavlink.views import GlobalPosition, Heartbeat, LocalPosition, NamedValue, PowerStatus, Setpoint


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


