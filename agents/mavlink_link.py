"""An agent's MAVLink link to its flight controller (simulated by the twin, or a real autopilot).

The agent is UAV k's companion computer: system id k, component MAV_COMP_ID_ONBOARD_COMPUTER (191),
talking to the autopilot (k, 1). `FlightControllerLink`:

* `goto(x, y, alt)` at each path step sends SET_POSITION_TARGET_LOCAL_NED (local NED: north = x,
  east = y, down = -alt) with a velocity feed-forward toward the target at the path speed;
* `tick()` (called by the agent's loop, or by `start()`'s small thread) re-sends the active setpoint
  at `setpoint_rate_hz` (>= 2 Hz: PX4 leaves OFFBOARD when the stream stops for 0.5 s, ArduPilot's
  GUIDED stops after 3 s without one), sends its own HEARTBEAT at 1 Hz and parses the controller's
  telemetry (latest LOCAL_POSITION_NED -> `position_m`, HEARTBEAT -> `armed`/`guided`, the
  POSITION_TARGET_LOCAL_NED echo, SYS_STATUS/BATTERY_STATUS, NAMED_VALUE_FLOAT, COMMAND_ACK).

The socket is non-blocking, and garbage never raises (`bad_packets`). Addresses:
`"udpout:HOST:PORT"` / `"HOST:PORT"` / `(HOST, PORT)` sends to the controller (the twin's vehicles
listen like an autopilot's udpin; so do ArduPilot SITL's and mavlink-router's ports); `"udpin:HOST:PORT"`
listens there and replies to whoever sends vehicle k's autopilot messages (PX4 SITL's onboard link
sends to 14540 + instance); `"tcp:HOST:PORT"` connects to a TCP server (ArduPilot SITL's SERIAL0 on
5760 + 10 * instance, mavlink-router's TCP port), retrying until it answers; a TCP link that closes
stays closed (`link_lost`).

A real autopilot is brought up by `agents.autopilot.AutopilotSupervisor`: while it is not flying guided, or
after it stopped (a link drop, a mode change, a failsafe), `setpoints_enabled` is off and `goto` only
records the target. `frame_offset_ned` maps between the area frame and the autopilot's EKF frame when
its origin is not the area's corner (positions and setpoints shift by it; zero for the twin's).

Pointed at a real autopilot nothing else changes, but a real one also wants, before setpoints move it:
a GPS/EKF origin (local NED is relative to the EKF origin, not our area corner: set it with
SET_GPS_GLOBAL_ORIGIN or map coordinates), the guided mode (ArduCopter GUIDED, custom mode 4; PX4
OFFBOARD, accepted only while setpoints already stream), arming, and for ArduCopter a takeoff
(MAV_CMD_NAV_TAKEOFF) before position targets are flown. `request_guided_and_arm()` sends those
COMMAND_LONGs; the simulated controller is already armed and guided and just ACKs them.
"""

from __future__ import annotations

import errno
import math
import socket
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import NamedTuple, cast

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from protocol.mavlink.addresses import Address, split_udp_spec
from protocol.mavlink.autopilot import StreamDecoder

_MAX_DATAGRAM = 65535


class LinkAddress(NamedTuple):
    """Where the controller is: `send_to` (udpout) or `listen_on` (udpin), exactly one set; `tcp`: send_to
    is a TCP server."""

    send_to: Address | None
    listen_on: Address | None
    tcp: bool = False


TCP_PREFIX = "tcp:"
TCP_RETRY_S = 1.0
"""How often a TCP link that is not connected yet tries again."""


def parse_link_address(spec: str | Address) -> LinkAddress:
    """`(HOST, PORT)`, "HOST:PORT", "udpout:HOST:PORT", "udp:HOST:PORT" (send), "udpin:HOST:PORT" (listen)
    or "tcp:HOST:PORT" (connect)."""
    if isinstance(spec, tuple):
        return LinkAddress((str(spec[0]), int(spec[1])), None)
    if spec.startswith(TCP_PREFIX):
        _, addr = split_udp_spec(spec[len(TCP_PREFIX):])
        return LinkAddress(addr, None, tcp=True)
    prefix, addr = split_udp_spec(spec)
    return LinkAddress(None, addr) if prefix == "udpin:" else LinkAddress(addr, None)


class FlightControllerLink:
    """UAV k's companion-computer side of the MAVLink link to its autopilot (system k, component 1).

    Positions are twin ground coordinates (x_m north, y_m east, alt_m up) in metres. Times
    (`now_s`) are seconds of `clock` (default `time.monotonic`) and may be omitted.
    """

    def __init__(self, sysid: int, fc_address: str | Address, signing_key: bytes | None = None, *,
                 speed_m_s: float = 3.2, vertical_speed_m_s: float = 2.0, setpoint_rate_hz: float = 4.0,
                 heartbeat_rate_hz: float = 1.0, feed_forward_horizon_s: float = 0.5,
                 bind: Address | None = None, link_id: int = 1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not 1 <= sysid <= 250:
            raise ValueError(f"system id must be in 1..250, got {sysid}")
        if setpoint_rate_hz < 2.0:
            raise ValueError("setpoints must be re-sent at >= 2 Hz (offboard/guided timeouts)")
        self.sysid = sysid
        self.speed_m_s = float(speed_m_s)
        self.vertical_speed_m_s = float(vertical_speed_m_s)
        self.setpoint_period_s = 1.0 / setpoint_rate_hz
        self.heartbeat_period_s = 1.0 / heartbeat_rate_hz if heartbeat_rate_hz > 0 else math.inf
        self.feed_forward_horizon_s = float(feed_forward_horizon_s)
        self._clock = clock
        self._t0 = clock()
        self.mav = pm.new_mavlink(sysid, pm.COMP_COMPANION)
        if signing_key is not None:
            pm.enable_signing(self.mav, signing_key, link_id=link_id)
        addr = parse_link_address(fc_address)
        self._fc: Address | None = addr.send_to
        self.tcp = addr.tcp
        self._stream = StreamDecoder(self.mav) if addr.tcp else None
        self.tcp_connected = False
        self.link_lost: str | None = None
        """why a TCP link closed (None while it is open or not yet connected)."""
        self._next_connect_s = -math.inf
        self._bind = bind
        loopback = addr.send_to is not None and addr.send_to[0] in ("127.0.0.1", "localhost")
        local = addr.listen_on or bind or ("127.0.0.1" if loopback else "0.0.0.0", 0)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM if addr.tcp else socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            if not addr.tcp:
                self.sock.bind(local)
        except BaseException:
            self.sock.close()
            raise
        self.setpoints_enabled = True
        """off while a real autopilot is not flying guided (see `agents.autopilot`): `goto` only records."""
        self.feed_forward = True
        """send the velocity feed-forward (the twin's controller); off: position-only targets, the autopilot
        shapes the velocity itself at the speed set by MAV_CMD_DO_CHANGE_SPEED."""
        self.trajectory = False
        """fly each path step as a trajectory on the autopilot's clock (`goto(..., duration_s=)`): the target
        moves from the previous waypoint to the new one at constant speed over the step, with its velocity
        as feed-forward (ArduCopter GUIDED position+velocity targets), so the vehicle is at the waypoint at
        the step's end instead of chasing it. The altitude is a plain target (the autopilot's climb limits)."""
        self._segment: tuple[tuple[float, float], tuple[float, float], float, float] | None = None
        """(from xy, to xy, start on the autopilot's clock s, duration s) of the trajectory being flown."""
        self.frame_offset_ned = (0.0, 0.0, 0.0)
        """the area-frame NED of the autopilot's local origin: area = local + offset."""
        self.listeners: list[Callable[[pm.MAVLinkMessage, float], None]] = []
        """called with each message of our autopilot (under the link's lock)."""
        self.on_tick: list[Callable[[float], None]] = []
        """called at the end of each `tick` with its time (under the link's lock)."""
        self._lock = threading.RLock()
        self._target: tuple[float, float, float] | None = None
        self._next_setpoint_s = math.inf
        self._next_heartbeat_s = -math.inf
        self.local_position: pm.LocalPosition | None = None
        self.global_position: pm.GlobalPosition | None = None
        self.heartbeat: pm.Heartbeat | None = None
        self.echoed_target: pm.Setpoint | None = None
        self.power: pm.PowerStatus | None = None
        self.battery: pm.PowerStatus | None = None
        self.named_values: dict[str, float] = {}
        self.acks: dict[int, int] = {}
        """command id -> the last MAV_RESULT the autopilot answered."""
        self.last_heartbeat_s: float | None = None
        self.last_position_s: float | None = None
        self.bad_packets = 0
        self.rejected_signature = 0
        self.messages_in = 0
        self.setpoints_sent = 0
        self.send_errors = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ---- state -------------------------------------------------------------------------

    @property
    def local_address(self) -> Address:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def fc_address(self) -> Address | None:
        """Where setpoints go (None in udpin mode until the autopilot has been heard)."""
        return self._fc

    @property
    def position_m(self) -> tuple[float, float, float] | None:
        """(x_m, y_m, alt_m) in the area frame from the latest LOCAL_POSITION_NED, None before any."""
        lp = self.local_position
        if lp is None:
            return None
        on, oe, od = self.frame_offset_ned
        return pm.ned_to_ground(lp.north_m + on, lp.east_m + oe, lp.down_m + od)

    @property
    def target_m(self) -> tuple[float, float, float] | None:
        """The active setpoint (x_m, y_m, alt_m), None before `goto`."""
        return self._target

    @property
    def armed(self) -> bool:
        return self.heartbeat is not None and self.heartbeat.armed

    @property
    def guided(self) -> bool:
        return self.heartbeat is not None and self.heartbeat.guided

    @property
    def queue_bits(self) -> float | None:
        """The controller's NAMED_VALUE_FLOAT "queue_bits" (the twin's view of Q_k), None before any."""
        return self.named_values.get(pm.NAME_QUEUE_BITS)

    def connected(self, now_s: float | None = None, timeout_s: float = 3.0) -> bool:
        """Whether an autopilot HEARTBEAT arrived within `timeout_s`."""
        now = self._now(now_s)
        return self.last_heartbeat_s is not None and now - self.last_heartbeat_s <= timeout_s

    def _now(self, now_s: float | None) -> float:
        return self._clock() if now_s is None else now_s

    def _boot_ms(self, now: float) -> int:
        return pm.time_boot_ms(now - self._t0)

    # ---- out ---------------------------------------------------------------------------

    def send(self, msg: pm.MAVLinkMessage) -> bool:
        """Send one message to the autopilot now (False when there is nowhere to send it yet)."""
        with self._lock:
            return self._send(msg)

    def _send(self, msg: pm.MAVLinkMessage) -> bool:
        if self._fc is None:
            return False
        if self.tcp:
            return self._send_tcp(pm.encode(self.mav, msg))
        try:
            self.sock.sendto(pm.encode(self.mav, msg), self._fc)
            return True
        except OSError:
            self.send_errors += 1
            return False

    def _send_tcp(self, data: bytes) -> bool:
        if not self.tcp_connected:
            return False
        try:
            self.sock.sendall(data)  # small packets; a full send buffer raises instead of blocking
            return True
        except (BlockingIOError, InterruptedError):
            self.send_errors += 1
            return False
        except OSError as err:
            self._tcp_lost(f"send failed: {err}")
            return False

    def _tcp_lost(self, why: str) -> None:
        if self.tcp_connected:
            self.tcp_connected = False
            self.link_lost = why
            self.send_errors += 1

    def _tcp_connect(self, now: float) -> None:
        """Not connected yet (never after a loss): try again every TCP_RETRY_S, without blocking."""
        if self.tcp_connected or self.link_lost is not None or now < self._next_connect_s or self._fc is None:
            return
        self._next_connect_s = now + TCP_RETRY_S
        err = self.sock.connect_ex(self._fc)
        if err in (0, errno.EISCONN):  # connected (EISCONN: an earlier in-progress connect finished)
            self.tcp_connected = True
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return
        if err in (errno.EINPROGRESS, errno.EALREADY, errno.EWOULDBLOCK):  # under way: ask again next tick
            self._next_connect_s = now
            return
        self.sock.close()  # refused: a fresh socket for the next try
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setblocking(False)

    def feed_forward_m_s(self, now_s: float | None = None) -> tuple[float, float, float]:
        """Velocity feed-forward (v_north, v_east, v_down) toward the target from the latest position.

        Horizontal: the path speed along the line to the target, tapering to 0 over the last
        speed * horizon metres so that it vanishes on arrival; vertical: the remaining climb over the
        horizon, capped at the vertical speed. Zero before any position telemetry.
        """
        del now_s
        t, pos = self._target, self.position_m
        if t is None or pos is None:
            return 0.0, 0.0, 0.0
        dn, de = t[0] - pos[0], t[1] - pos[1]
        dist = math.hypot(dn, de)
        h = max(self.feed_forward_horizon_s, 1e-3)
        speed = min(self.speed_m_s, dist / h)
        vn, ve = (dn / dist * speed, de / dist * speed) if dist > 1e-6 else (0.0, 0.0)
        climb = t[2] - pos[2]
        vd = -max(-self.vertical_speed_m_s, min(self.vertical_speed_m_s, climb / h))
        return vn, ve, vd

    def autopilot_time_s(self) -> float | None:
        """The autopilot's clock (time_boot_ms of its latest LOCAL_POSITION_NED), seconds; None before any."""
        lp = self.local_position
        return None if lp is None else lp.time_boot_ms / 1000.0

    def _segment_point(self) -> tuple[float, float, float, float] | None:
        """(x, y, v_north, v_east) of the trajectory now, None without one or without the autopilot's clock."""
        seg, tb = self._segment, self.autopilot_time_s()
        if seg is None or tb is None:
            return None
        (x0, y0), (x1, y1), t0, dur = seg
        frac = min(max((tb - t0) / dur, 0.0), 1.0)
        if frac >= 1.0:
            return x1, y1, 0.0, 0.0
        return x0 + (x1 - x0) * frac, y0 + (y1 - y0) * frac, (x1 - x0) / dur, (y1 - y0) / dur

    def _send_setpoint(self, now: float) -> None:
        t = self._target
        if t is None or not self.setpoints_enabled:
            return
        n, e, d = pm.ground_to_ned(*t)
        on, oe, od = self.frame_offset_ned
        seg = self._segment_point() if self.trajectory else None
        if seg is not None:
            n, e = seg[0], seg[1]
        n, e, d = n - on, e - oe, d - od
        if seg is not None:
            vn, ve, vd = seg[2], seg[3], 0.0
            mask = pm.TYPE_MASK_POSITION_VELOCITY
        elif self.feed_forward:
            vn, ve, vd = self.feed_forward_m_s(now)
            mask = pm.TYPE_MASK_POSITION_VELOCITY
        else:
            vn = ve = vd = 0.0
            mask = pm.TYPE_MASK_POSITION
        msg = pm.setpoint_local_ned(self.sysid, pm.COMP_AUTOPILOT, n, e, d, vn, ve, vd,
                                    time_boot_ms=self._boot_ms(now), type_mask=mask)
        if self._send(msg):
            self.setpoints_sent += 1

    def goto(self, x_m: float, y_m: float, alt_m: float, now_s: float | None = None,
             duration_s: float | None = None) -> None:
        """Make (x_m, y_m, alt_m) the active target and send it now (a path step); `tick` keeps re-sending it.

        With `trajectory` on and `duration_s` (the path step's length on the autopilot's clock), the target
        moves there from the previous one (or the vehicle's position) over that time."""
        with self._lock:
            now = self._now(now_s)
            start = self._target or self.position_m
            tb = self.autopilot_time_s()
            self._segment = None
            if self.trajectory and duration_s is not None and duration_s > 0 and start is not None and tb is not None:
                self._segment = ((start[0], start[1]), (float(x_m), float(y_m)), tb, float(duration_s))
            self._target = (float(x_m), float(y_m), float(alt_m))
            self._send_setpoint(now)
            self._next_setpoint_s = now + self.setpoint_period_s

    def hold(self, now_s: float | None = None) -> None:
        """Make the last reported position the target (stop where the vehicle is)."""
        pos = self.position_m
        if pos is not None:
            self.goto(*pos, now_s=now_s)

    def request_guided_and_arm(self, *, custom_mode: int | None = None, takeoff_alt_m: float | None = None) -> None:
        """Ask a real autopilot for guided flight: DO_SET_MODE, COMPONENT_ARM_DISARM(1), optionally NAV_TAKEOFF.

        The mode number depends on the autopilot (from its last HEARTBEAT unless `custom_mode` is given):
        ArduPilot GUIDED = 4, PX4 OFFBOARD = main mode 6 (param2; PX4 accepts it only while setpoints
        stream, so call `goto` first). ArduCopter needs `takeoff_alt_m` after arming. Not needed for the
        simulated controller (always armed and guided); answers arrive in `acks`.
        """
        with self._lock:
            mode = custom_mode
            if mode is None:
                ap = self.heartbeat.autopilot if self.heartbeat is not None else mavlink2.MAV_AUTOPILOT_GENERIC
                mode = 6 if ap == mavlink2.MAV_AUTOPILOT_PX4 else pm.ARDUPILOT_COPTER_GUIDED
            self._send(pm.set_mode_command(self.sysid, mode))
            self._send(pm.arm_command(self.sysid, True))
            if takeoff_alt_m is not None:
                self._send(pm.command_long(self.sysid, pm.COMP_AUTOPILOT, mavlink2.MAV_CMD_NAV_TAKEOFF,
                                           [0, 0, 0, math.nan, math.nan, math.nan, takeoff_alt_m]))

    # ---- in ----------------------------------------------------------------------------

    def _receive(self, now: float) -> int:
        if self.tcp:
            return self._receive_tcp(now)
        n = 0
        while True:
            try:
                data, addr = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return n
            except (ConnectionRefusedError, ConnectionResetError):
                self.send_errors += 1  # ICMP port unreachable from an earlier send: nobody listens yet
                continue
            except OSError:
                self.send_errors += 1
                return n
            n += 1
            dec = pm.decode(self.mav, data)
            self.bad_packets += dec.bad
            self.rejected_signature += dec.rejected_signature
            ours = False
            for msg in dec.messages:
                if pm.source(msg) != (self.sysid, pm.COMP_AUTOPILOT):
                    continue  # another vehicle's or component's traffic
                ours = True
                self.messages_in += 1
                self._take(msg, now)
            if ours and self._fc is None:
                self._fc = (str(addr[0]), int(addr[1]))  # udpin: answer the autopilot we heard

    def _receive_tcp(self, now: float) -> int:
        self._tcp_connect(now)
        if not self.tcp_connected or self._stream is None:
            return 0
        n = 0
        while True:
            try:
                data = self.sock.recv(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError as err:
                self._tcp_lost(f"receive failed: {err}")
                return n
            if not data:
                self._tcp_lost("the autopilot closed the TCP connection")
                return n
            n += 1
            self._take_all(self._stream.feed(data), now)

    def _take_all(self, dec: pm.Decoded, now: float) -> None:
        self.bad_packets += dec.bad
        self.rejected_signature += dec.rejected_signature
        for msg in dec.messages:
            if pm.source(msg) != (self.sysid, pm.COMP_AUTOPILOT):
                continue
            self.messages_in += 1
            self._take(msg, now)

    def _take(self, msg: pm.MAVLinkMessage, now: float) -> None:
        t = pm.msg_type(msg)
        if t == "LOCAL_POSITION_NED":
            self.local_position = pm.parse_local_position(msg)
            self.last_position_s = now
        elif t == "HEARTBEAT":
            self.heartbeat = pm.parse_heartbeat(msg)
            self.last_heartbeat_s = now
        elif t == "GLOBAL_POSITION_INT":
            self.global_position = pm.parse_global_position(msg)
        elif t == "POSITION_TARGET_LOCAL_NED":
            self.echoed_target = pm.parse_setpoint(msg)
        elif t == "SYS_STATUS":
            self.power = pm.parse_power(msg)
        elif t == "BATTERY_STATUS":
            self.battery = pm.parse_power(msg)
        elif t == "NAMED_VALUE_FLOAT":
            nv = pm.parse_named_value(msg)
            if nv is not None:
                self.named_values[nv.name] = nv.value
        elif t == "COMMAND_ACK":
            ack = cast(mavlink2.MAVLink_command_ack_message, msg)
            self.acks[int(ack.command)] = int(ack.result)
        for listener in self.listeners:
            listener(msg, now)

    def tick(self, now_s: float | None = None) -> None:
        """Read all waiting telemetry; re-send the setpoint and the HEARTBEAT when due. Never blocks."""
        with self._lock:
            now = self._now(now_s)
            self._receive(now)
            if now >= self._next_heartbeat_s:
                self._send(pm.heartbeat_companion())
                self._next_heartbeat_s = now + self.heartbeat_period_s
            if self._target is not None and now >= self._next_setpoint_s:
                self._send_setpoint(now)
                self._next_setpoint_s = now + self.setpoint_period_s
            for hook in self.on_tick:
                hook(now)

    def wait_for(self, predicate: Callable[[FlightControllerLink], bool], timeout_s: float,
                 poll_s: float = 0.01) -> bool:
        """Tick until `predicate(self)` holds or `timeout_s` passes (wall time); return whether it held."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self._thread is None:
                self.tick()
            with self._lock:
                if predicate(self):
                    return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    # ---- background thread and life ----------------------------------------------------

    def start(self, period_s: float = 0.02) -> None:
        """Run `tick` every `period_s` in a daemon thread (for agent loops that block elsewhere)."""
        if self._thread is not None:
            return
        self._stop.clear()

        def run() -> None:
            while not self._stop.wait(period_s):
                self.tick()

        self._thread = threading.Thread(target=run, name=f"mavlink-link-{self.sysid}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None

    def close(self) -> None:
        self.stop()
        self.sock.close()

    def __enter__(self) -> FlightControllerLink:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
