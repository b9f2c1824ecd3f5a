"""Decoded MAVLink values in SI units (one NamedTuple per message kind the twin uses)."""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    pass
from protocol.mavlink.constants import IGNORE_POSITION, IGNORE_VELOCITY
from protocol.mavlink.frames import ned_to_ground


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
        return not (self.type_mask & IGNORE_POSITION)

    @property
    def uses_velocity(self) -> bool:
        return (self.type_mask & IGNORE_VELOCITY) != IGNORE_VELOCITY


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


