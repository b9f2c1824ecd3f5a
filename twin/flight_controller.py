"""Simulated flight controllers: one MAVLink autopilot in guided/offboard flight per UAV, no sockets.

Each `SimulatedFlightController` is a pure state machine (ARCHITECTURE.md §4.1): MAVLink messages or raw
datagrams in (`handle`, `receive_bytes`), time advanced by the twin (`advance`), MAVLink messages
out (`telemetry`, `due_telemetry`, `telemetry_bytes`). The UDP shell is `twin/mavlink_endpoint.py`.

Frames: the twin's ground coordinates (x north, y east, altitude up) are local NED with
north = x, east = y, down = -alt, origin at the area corner on the ground (`protocol.mavlink`).

Flight model: straight line toward the active target at `max_speed_m_s` horizontally (by default
the path speed step_m / (slots_per_step * slot_s) = 3.2 m/s, so an 8 m step takes exactly the
2.5 s path step) and `vertical_speed_m_s` vertically, each axis group snapping onto the target
when it is within one step (no overshoot). The velocity feed-forward of a setpoint is echoed, not
flown: the simulated vehicle always flies at its maximum speed, as the bit model assumes.

Setpoints (SET_POSITION_TARGET_LOCAL_NED) are taken only when addressed to this system (a `udpin`
ground station forwards to every vehicle, ARCHITECTURE.md §5) and to component 0 or 1. A setpoint that
fails validation is counted under its reason in `rejected` and the vehicle holds where it is:

* ``frame``: not MAV_FRAME_LOCAL_NED;  ``type_mask``: position ignored (velocity-only control);
* ``non_finite``: a NaN/inf position or used velocity;  ``out_of_area``: outside
  [0, W] x [0, H] by more than `area_tolerance_m`;  ``altitude``: outside [min_alt_m, max_alt_m];
* ``disarmed``: the vehicle was disarmed by a COMMAND_LONG;
* ``signature``: (`receive_bytes` only) the packet failed the MAVLink 2 signature check.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from core.arrays import FloatArray
from core.config import Area, Scenario
from protocol import mavlink as pm
from protocol.mavlink import mavlink2

AutopilotFlavour = Literal["generic", "px4", "ardupilot"]

_AUTOPILOT: dict[str, tuple[int, int]] = {
    # flavour: (MAV_AUTOPILOT, custom_mode reported while flying guided)
    # A generic autopilot has no custom-mode table; MAVProxy/mavutil read a generic quadrotor's custom_mode
    # with ArduCopter's, where 4 is GUIDED (0 would show as STABILIZE).
    "generic": (mavlink2.MAV_AUTOPILOT_GENERIC, pm.ARDUPILOT_COPTER_GUIDED),
    "px4": (mavlink2.MAV_AUTOPILOT_PX4, pm.PX4_CUSTOM_MODE_OFFBOARD),
    "ardupilot": (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, pm.ARDUPILOT_COPTER_GUIDED),
}


@dataclass(frozen=True)
class BatteryModel:
    """A constant-voltage pack drained by the UAV's edge power P_k = kappa f^3 + p_tm (MODEL.md §1.10).

    Current = power / voltage. Propulsion is left out by default (`base_power_w = 0`): what the
    telemetry shows is the processing and offloading load the Lyapunov controller trades off.
    Defaults: a 6S 16 Ah LiPo, 22.2 V x 16 Ah = 355.2 Wh.
    """

    capacity_wh: float = 355.2
    voltage_v: float = 22.2
    base_power_w: float = 0.0
    """constant extra draw (e.g. hover power), W."""


@dataclass(frozen=True)
class TelemetryRates:
    """Stream rates of `due_telemetry`, Hz (0 turns a stream off)."""

    heartbeat_hz: float = 1.0
    position_hz: float = 5.0
    """LOCAL_POSITION_NED, GLOBAL_POSITION_INT and POSITION_TARGET_LOCAL_NED."""
    status_hz: float = 1.0
    """SYS_STATUS and BATTERY_STATUS."""
    named_value_hz: float = 2.0
    """NAMED_VALUE_FLOAT queue_bits (and urgency)."""
    home_hz: float = 0.2
    """HOME_POSITION."""


PARAM_SYSID = "SYSID_THISMAV"
"""The one parameter the simulated controller reports (its system id), for ground stations' parameter fetch."""


class Received(NamedTuple):
    """What `receive_bytes` made of a datagram."""

    replies: list[bytes]
    """encoded replies (COMMAND_ACK, requested messages) to send back to the sender."""
    accepted: int
    """messages that parsed and passed the signature check (whatever they asked for)."""


class _Target:
    """The active setpoint, NED metres and the feed-forward it came with."""

    __slots__ = ("d", "e", "n", "type_mask", "vd", "ve", "vn")

    def __init__(self, n: float, e: float, d: float, vn: float = 0.0, ve: float = 0.0, vd: float = 0.0,
                 type_mask: int = pm.TYPE_MASK_POSITION) -> None:
        self.n, self.e, self.d, self.vn, self.ve, self.vd, self.type_mask = n, e, d, vn, ve, vd, type_mask


class SimulatedFlightController:
    """One UAV's autopilot: accepts SET_POSITION_TARGET_LOCAL_NED, flies there, reports telemetry.

    `system_id` is k = 1..K (the twin's UAV index is k - 1). Times are seconds on the twin's clock
    (`now_s`, used for time_boot_ms and stream scheduling); `advance(dt_s)` moves the vehicle.
    With `signing_key`, `receive_bytes` rejects unsigned or wrongly signed packets and all outgoing
    telemetry is signed.
    """

    def __init__(self, system_id: int, area: Area | None = None, *, max_speed_m_s: float = 3.2,
                 vertical_speed_m_s: float = 2.0, area_tolerance_m: float = 1.0, min_alt_m: float = 0.0,
                 max_alt_m: float = 500.0, battery: BatteryModel | None = None,
                 rates: TelemetryRates | None = None, signing_key: bytes | None = None, link_id: int = 0,
                 autopilot: AutopilotFlavour = "generic", setpoint_timeout_s: float | None = None) -> None:
        if not 1 <= system_id <= 250:
            raise ValueError(f"system_id must be in 1..250, got {system_id}")
        if max_speed_m_s <= 0 or vertical_speed_m_s <= 0:
            raise ValueError("speeds must be positive")
        self.system_id = system_id
        self.area = area if area is not None else Area()
        self.origin = pm.GeoOrigin.from_area(self.area)
        self.max_speed_m_s = float(max_speed_m_s)
        self.vertical_speed_m_s = float(vertical_speed_m_s)
        self.area_tolerance_m = float(area_tolerance_m)
        self.min_alt_m, self.max_alt_m = float(min_alt_m), float(max_alt_m)
        self.battery = battery if battery is not None else BatteryModel()
        self.rates = rates if rates is not None else TelemetryRates()
        self.setpoint_timeout_s = setpoint_timeout_s
        self._autopilot, self._custom_mode = _AUTOPILOT[autopilot]
        self.mav = pm.new_mavlink(system_id, pm.COMP_AUTOPILOT)
        """packs this vehicle's telemetry and parses what it receives (`receive_bytes`)."""
        self.signed = signing_key is not None
        if signing_key is not None:
            pm.enable_signing(self.mav, signing_key, link_id=link_id)
        self._n = self._e = self._d = 0.0
        self._vn = self._ve = self._vd = 0.0
        self._heading_deg = 0.0
        self._home: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._target: _Target | None = None
        self.armed = True
        self.edge_power_w = 0.0
        self.queue_bits = 0.0
        self.urgency: float | None = None
        self.energy_j = self.battery.capacity_wh * 3600.0
        self.consumed_j = 0.0
        self.setpoint_count = 0
        """accepted setpoints."""
        self._rejected: dict[str, int] = {}
        self.ignored_other_target = 0
        """setpoints and commands addressed to another system or component."""
        self.bad_packets = 0
        self.timeouts = 0
        self.last_setpoint_s: float | None = None
        self.last_companion_heartbeat_s: float | None = None
        self._next_due: dict[str, float] = {}

    # ---- state -------------------------------------------------------------------------

    @property
    def position_m(self) -> tuple[float, float, float]:
        """(x_m, y_m, alt_m) in twin ground coordinates."""
        return self._n, self._e, -self._d

    @property
    def velocity_m_s(self) -> tuple[float, float, float]:
        """(v_north, v_east, v_down) over the last `advance`."""
        return self._vn, self._ve, self._vd

    @property
    def target_m(self) -> tuple[float, float, float] | None:
        """(x_m, y_m, alt_m) of the active target, None before any."""
        t = self._target
        return None if t is None else (t.n, t.e, -t.d)

    @property
    def rejected(self) -> dict[str, int]:
        """Rejected setpoints (and, from `receive_bytes`, packets failing the signature check) by reason."""
        return dict(self._rejected)

    @property
    def battery_pct(self) -> int:
        """Remaining charge, 0..100."""
        cap = self.battery.capacity_wh * 3600.0
        return round(100.0 * self.energy_j / cap) if cap > 0 else 0

    @property
    def battery_current_a(self) -> float:
        """Current drawn at the pack: (P_k + base power) / voltage."""
        return self._power_w() / self.battery.voltage_v if self.battery.voltage_v > 0 else 0.0

    def _power_w(self) -> float:
        return self.edge_power_w + self.battery.base_power_w if self.energy_j > 0 else 0.0

    # ---- inputs from the twin ------------------------------------------------------------

    def teleport(self, x_m: float, y_m: float, alt_m: float) -> None:
        """Place the vehicle (initial placement, epoch reset) and hold there; the first call sets home."""
        self._n, self._e, self._d = float(x_m), float(y_m), -float(alt_m)
        self._vn = self._ve = self._vd = 0.0
        if self._target is None:
            self._home = (self._n, self._e, 0.0)
        self._target = _Target(self._n, self._e, self._d)

    def fly_to(self, x_m: float, y_m: float, alt_m: float) -> None:
        """Fly to a twin-given target (ground coordinates), as for an agent that does not speak MAVLink.

        Not a MAVLink setpoint: not validated against the area, not counted in `setpoint_count`; the
        echo shows it as a position-only target.
        """
        self._target = _Target(float(x_m), float(y_m), -float(alt_m))

    def hold(self) -> None:
        """Stop where the vehicle is (its agent is gone, a setpoint was bad, or the setpoint stream timed out)."""
        self._target = _Target(self._n, self._e, self._d)

    def set_edge_power(self, power_w: float) -> None:
        """The UAV's edge power P_k = kappa f^3 + p_tm this slot, W (drains the battery in `advance`)."""
        self.edge_power_w = max(float(power_w), 0.0)

    def set_queue_bits(self, queue_bits: float) -> None:
        """The UAV's edge queue Q_k, bits (reported as NAMED_VALUE_FLOAT "queue_bits")."""
        self.queue_bits = float(queue_bits)

    def set_urgency(self, urgency: float | None) -> None:
        """Network urgency (mean sensor staleness), reported as NAMED_VALUE_FLOAT "urgency" when set."""
        self.urgency = None if urgency is None else float(urgency)

    # ---- MAVLink in ----------------------------------------------------------------------

    def receive_bytes(self, data: bytes, now_s: float) -> Received:
        """Parse one datagram (signature-checked when signing), handle its messages, return the encoded replies."""
        dec = pm.decode(self.mav, data)
        self.bad_packets += dec.bad
        if dec.rejected_signature:
            self._rejected["signature"] = self._rejected.get("signature", 0) + dec.rejected_signature
        out: list[bytes] = []
        for msg in dec.messages:
            out.extend(pm.encode(self.mav, r) for r in self.handle(msg, now_s))
        return Received(out, len(dec.messages))

    def handle(self, msg: pm.MAVLinkMessage, now_s: float) -> list[pm.MAVLinkMessage]:
        """Take one parsed message; return the replies to send back (COMMAND_ACK and requested messages)."""
        t = pm.msg_type(msg)
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            sp = pm.parse_setpoint(msg)
            if sp is not None and self._addressed(sp.target_system, sp.target_component):
                self._take_setpoint(sp, now_s)
            return []
        if t == "COMMAND_LONG":
            cmd = cast(mavlink2.MAVLink_command_long_message, msg)
            if not self._addressed(int(cmd.target_system), int(cmd.target_component)):
                return []
            return self._command(cmd, now_s)
        if t == "HEARTBEAT" and pm.source(msg) == (self.system_id, pm.COMP_COMPANION):
            self.last_companion_heartbeat_s = now_s
            return []
        if t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "MISSION_REQUEST_LIST"):
            # Ground stations (QGroundControl, MAVProxy) fetch parameters and the mission on connecting;
            # a one-parameter table and an empty mission let them finish instead of retrying.
            if not self._addressed(int(getattr(msg, "target_system", 0)), int(getattr(msg, "target_component", 0))):
                return []
            if t == "MISSION_REQUEST_LIST":
                src_sys, src_comp = pm.source(msg)
                return [mavlink2.MAVLink_mission_count_message(src_sys, src_comp, 0,
                                                               int(getattr(msg, "mission_type", 0)))]
            if t == "PARAM_REQUEST_READ":
                raw: object = getattr(msg, "param_id", b"")
                name = raw if isinstance(raw, str) else bytes(cast(bytes, raw)).decode("ascii", errors="replace")
                if int(getattr(msg, "param_index", -1)) != 0 and name.rstrip("\x00") != PARAM_SYSID:
                    return []  # an unknown parameter: autopilots stay silent
            return [self._param_value()]
        return []

    def _param_value(self) -> mavlink2.MAVLink_param_value_message:
        return mavlink2.MAVLink_param_value_message(PARAM_SYSID.encode("ascii"), float(self.system_id),
                                                    mavlink2.MAV_PARAM_TYPE_REAL32, 1, 0)

    def _addressed(self, target_system: int, target_component: int) -> bool:
        if target_system == self.system_id and target_component in (0, pm.COMP_AUTOPILOT):
            return True
        self.ignored_other_target += 1
        return False

    def _reject(self, reason: str) -> None:
        self._rejected[reason] = self._rejected.get(reason, 0) + 1
        self.hold()

    def setpoint_problem(self, sp: pm.Setpoint) -> str | None:
        """Why a setpoint would be rejected (a reason of the module docstring), None if it is acceptable."""
        if sp.frame != pm.FRAME_LOCAL_NED:
            return "frame"
        if not sp.uses_position:
            return "type_mask"
        values = [sp.north_m, sp.east_m, sp.down_m]
        if sp.uses_velocity:
            values += [sp.vn_m_s, sp.ve_m_s, sp.vd_m_s]
        if not all(math.isfinite(v) for v in values):
            return "non_finite"
        tol = self.area_tolerance_m
        if not (-tol <= sp.north_m <= self.area.width_m + tol and -tol <= sp.east_m <= self.area.height_m + tol):
            return "out_of_area"
        if not self.min_alt_m <= sp.alt_m <= self.max_alt_m:
            return "altitude"
        if not self.armed:
            return "disarmed"
        return None

    def _take_setpoint(self, sp: pm.Setpoint, now_s: float) -> None:
        problem = self.setpoint_problem(sp)
        if problem is not None:
            self._reject(problem)
            return
        # Targets within the tolerance band are flown to the nearest point of the area.
        n = min(max(sp.north_m, 0.0), self.area.width_m)
        e = min(max(sp.east_m, 0.0), self.area.height_m)
        if sp.uses_velocity:
            self._target = _Target(n, e, sp.down_m, sp.vn_m_s, sp.ve_m_s, sp.vd_m_s, sp.type_mask)
        else:
            self._target = _Target(n, e, sp.down_m, type_mask=sp.type_mask)
        self.setpoint_count += 1
        self.last_setpoint_s = now_s

    def _command(self, cmd: mavlink2.MAVLink_command_long_message, now_s: float) -> list[pm.MAVLinkMessage]:
        c = int(cmd.command)
        src_sys, src_comp = pm.source(cmd)
        result = mavlink2.MAV_RESULT_ACCEPTED
        extra: list[pm.MAVLinkMessage] = []
        if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = float(cmd.param1) >= 0.5
            if not self.armed:
                self.hold()
        elif c == mavlink2.MAV_CMD_DO_SET_MODE:
            pass  # the simulated vehicle is always in guided/offboard; any mode request is acknowledged
        elif c == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            pass  # fixed stream rates; acknowledged so that clients do not retry
        elif c == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            requested = int(cmd.param1)
            if requested == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
                extra.append(self._home_message())
            elif requested == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                extra.append(self._autopilot_version())
            else:
                result = mavlink2.MAV_RESULT_UNSUPPORTED
        elif c == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra.append(self._autopilot_version())
        else:
            result = mavlink2.MAV_RESULT_UNSUPPORTED
        return [pm.command_ack(c, result, src_sys, src_comp), *extra]

    # ---- time ----------------------------------------------------------------------------

    def advance(self, dt_s: float, now_s: float | None = None) -> None:
        """Fly for `dt_s` seconds toward the active target and drain the battery.

        With `now_s` and a `setpoint_timeout_s`, a vehicle whose setpoint stream went quiet holds.
        """
        if dt_s <= 0:
            return
        if (now_s is not None and self.setpoint_timeout_s is not None and self.last_setpoint_s is not None
                and now_s - self.last_setpoint_s > self.setpoint_timeout_s):
            self.hold()
            self.timeouts += 1
            self.last_setpoint_s = None
        n0, e0, d0 = self._n, self._e, self._d
        t = self._target
        if t is not None and self.armed:
            dn, de = t.n - n0, t.e - e0
            dist = math.hypot(dn, de)
            step = self.max_speed_m_s * dt_s
            if dist <= step + 1e-9:
                self._n, self._e = t.n, t.e
            else:
                self._n, self._e = n0 + dn * step / dist, e0 + de * step / dist
            dd = t.d - d0
            vstep = self.vertical_speed_m_s * dt_s
            self._d = t.d if abs(dd) <= vstep + 1e-9 else d0 + math.copysign(vstep, dd)
        self._vn, self._ve, self._vd = (self._n - n0) / dt_s, (self._e - e0) / dt_s, (self._d - d0) / dt_s
        if self._vn or self._ve:
            self._heading_deg = math.degrees(math.atan2(self._ve, self._vn)) % 360.0
        drained = min(self._power_w() * dt_s, self.energy_j)
        self.energy_j -= drained
        self.consumed_j += drained

    # ---- MAVLink out ---------------------------------------------------------------------

    def heartbeat(self) -> mavlink2.MAVLink_heartbeat_message:
        """HEARTBEAT: quadrotor, CUSTOM|GUIDED (|ARMED while armed), ACTIVE (STANDBY while disarmed)."""
        status = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        return pm.heartbeat_autopilot(armed=self.armed, guided=True, custom_mode=self._custom_mode,
                                      autopilot=self._autopilot, system_status=status)

    def _echo(self, now_s: float) -> mavlink2.MAVLink_position_target_local_ned_message:
        t = self._target if self._target is not None else _Target(self._n, self._e, self._d)
        sp = pm.Setpoint(0, 0, t.n, t.e, t.d, t.vn, t.ve, t.vd, t.type_mask, pm.FRAME_LOCAL_NED, 0)
        return pm.position_target_local_ned(sp, pm.time_boot_ms(now_s))

    def _home_message(self) -> mavlink2.MAVLink_home_position_message:
        return pm.home_position(self.origin, *self._home)

    def _autopilot_version(self) -> mavlink2.MAVLink_autopilot_version_message:
        caps = (mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
        return mavlink2.MAVLink_autopilot_version_message(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                          self.system_id)

    def _position_msgs(self, ms: int) -> list[pm.MAVLinkMessage]:
        n, e, d, vn, ve, vd = self._n, self._e, self._d, self._vn, self._ve, self._vd
        return [pm.local_position_ned(ms, n, e, d, vn, ve, vd),
                pm.global_position_int(self.origin, ms, n, e, d, vn, ve, vd, self._heading_deg)]

    def _status_msgs(self) -> list[pm.MAVLinkMessage]:
        v, i, pct = self.battery.voltage_v, self.battery_current_a, self.battery_pct
        p = self._power_w()
        remaining_s = int(self.energy_j / p) if p > 0 else 0
        return [pm.sys_status(v, i, pct),
                pm.battery_status(v, i, pct, self.consumed_j / (3.6 * v) if v > 0 else 0.0, self.consumed_j,
                                  remaining_s)]

    def _named_msgs(self, ms: int) -> list[pm.MAVLinkMessage]:
        out: list[pm.MAVLinkMessage] = [pm.named_value_float(pm.NAME_QUEUE_BITS, self.queue_bits, ms)]
        if self.urgency is not None:
            out.append(pm.named_value_float(pm.NAME_URGENCY, self.urgency, ms))
        return out

    def telemetry(self, now_s: float) -> list[pm.MAVLinkMessage]:
        """Every telemetry message once: HEARTBEAT, LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
        POSITION_TARGET_LOCAL_NED, SYS_STATUS, BATTERY_STATUS, NAMED_VALUE_FLOAT (queue_bits, urgency)."""
        ms = pm.time_boot_ms(now_s)
        return [self.heartbeat(), *self._position_msgs(ms), self._echo(now_s), *self._status_msgs(),
                *self._named_msgs(ms)]

    def due_telemetry(self, now_s: float) -> list[pm.MAVLinkMessage]:
        """The messages whose stream is due at `now_s` under `rates` (all streams are due on the first call)."""
        ms = pm.time_boot_ms(now_s)
        out: list[pm.MAVLinkMessage] = []
        r = self.rates
        if self._due("heartbeat", r.heartbeat_hz, now_s):
            out.append(self.heartbeat())
        if self._due("position", r.position_hz, now_s):
            out.extend(self._position_msgs(ms))
            out.append(self._echo(now_s))
        if self._due("status", r.status_hz, now_s):
            out.extend(self._status_msgs())
        if self._due("named", r.named_value_hz, now_s):
            out.extend(self._named_msgs(ms))
        if self._due("home", r.home_hz, now_s):
            out.append(self._home_message())
        return out

    def _due(self, stream: str, rate_hz: float, now_s: float) -> bool:
        if rate_hz <= 0:
            return False
        nxt = self._next_due.get(stream)
        if nxt is not None and now_s < nxt:
            return False
        period = 1.0 / rate_hz
        # Keep the phase, but never queue a burst after a stall.
        self._next_due[stream] = now_s + period if nxt is None or now_s - nxt >= period else nxt + period
        return True

    def telemetry_bytes(self, now_s: float, *, due_only: bool = True) -> bytes:
        """Due (or all) telemetry packed back to back with this vehicle's identity, signed when signing."""
        msgs = self.due_telemetry(now_s) if due_only else self.telemetry(now_s)
        return pm.encode_all(self.mav, msgs)


class FlightControllerBank:
    """K simulated flight controllers, system ids 1..K; index i is the twin's UAV i = k - 1.

    A plain loop over vehicles: MAVLink is per-vehicle I/O and K <= 250.
    """

    def __init__(self, controllers: Sequence[SimulatedFlightController]) -> None:
        ids = [fc.system_id for fc in controllers]
        if ids != list(range(1, len(ids) + 1)):
            raise ValueError(f"controllers must have system ids 1..K in order, got {ids}")
        self.controllers = list(controllers)

    @classmethod
    def create(cls, count: int, area: Area | None = None, **kwargs: Any) -> FlightControllerBank:
        """`count` controllers sharing the keyword arguments of `SimulatedFlightController`."""
        return cls([SimulatedFlightController(k, area, **kwargs) for k in range(1, count + 1)])

    @classmethod
    def from_scenario(cls, scn: Scenario, **kwargs: Any) -> FlightControllerBank:
        """K = fleet.count controllers flying at the path speed step_m / (slots_per_step * slot_s)."""
        speed = pm.path_speed_m_s(scn.fleet.step_m, scn.fleet.slots_per_step, scn.slot_s)
        kwargs.setdefault("max_speed_m_s", speed)
        return cls.create(scn.fleet.count, scn.area, **kwargs)

    def __len__(self) -> int:
        return len(self.controllers)

    def __iter__(self) -> Iterator[SimulatedFlightController]:
        return iter(self.controllers)

    def __getitem__(self, i: int) -> SimulatedFlightController:
        """By UAV index i = 0..K-1."""
        return self.controllers[i]

    def by_system_id(self, k: int) -> SimulatedFlightController | None:
        return self.controllers[k - 1] if 1 <= k <= len(self.controllers) else None

    def teleport(self, xy_m: ArrayLike, alt_m: ArrayLike) -> None:
        """Place every vehicle: xy_m (K, 2) ground positions, alt_m (K,) or one altitude."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(len(self), 2)
        alt = np.broadcast_to(np.asarray(alt_m, dtype=np.float64), (len(self),))
        for fc, (x, y), a in zip(self.controllers, xy, alt, strict=True):
            fc.teleport(float(x), float(y), float(a))

    def advance(self, dt_s: float, now_s: float | None = None) -> None:
        for fc in self.controllers:
            fc.advance(dt_s, now_s)

    def set_edge_power(self, power_w: ArrayLike) -> None:
        """P_k for every UAV, shape (K,), W."""
        for fc, p in zip(self.controllers, np.asarray(power_w, dtype=np.float64).reshape(len(self)), strict=True):
            fc.set_edge_power(float(p))

    def set_queue_bits(self, queue_bits: ArrayLike) -> None:
        """Q_k for every UAV, shape (K,), bits."""
        for fc, q in zip(self.controllers, np.asarray(queue_bits, dtype=np.float64).reshape(len(self)), strict=True):
            fc.set_queue_bits(float(q))

    def set_urgency(self, urgency: float | None) -> None:
        for fc in self.controllers:
            fc.set_urgency(urgency)

    def positions_m(self) -> FloatArray:
        """(K, 3): x_m, y_m, alt_m of every vehicle."""
        return np.array([fc.position_m for fc in self.controllers], dtype=np.float64).reshape(len(self), 3)

    def hold(self, i: int) -> None:
        """UAV i's agent is gone: hold position."""
        self.controllers[i].hold()
