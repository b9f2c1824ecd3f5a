"""Bringing a real autopilot (ArduPilot; PX4 by the same steps) into guided flight, and watching it fly.

`AutopilotBringUp` is a pure state machine: `handle(msg, now_s)` takes the autopilot's messages, `poll(now_s)`
returns what to send now (commands re-sent until answered). No sockets, no clock of its own, so unit tests
drive it with scripted messages. `agents.mavlink_link.FlightControllerLink` is its socket shell
(`AutopilotSupervisor` below runs the bring-up over a link).

Phases (`Phase`), in order:

1. WAIT_HEARTBEAT: the vehicle's HEARTBEAT (system k + 1, component 1). ArduPilot or PX4 go on; any
   other autopilot type holds (one line: "not ArduPilot or PX4").
2. CONFIGURE: stream requests (MAV_CMD_SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
   HEARTBEAT, SYS_STATUS, HOME_POSITION), the EKF origin at the area's georeference (SET_GPS_GLOBAL_ORIGIN)
   and a GPS_GLOBAL_ORIGIN request, until the autopilot reports its origin. ArduPilot takes a new origin
   only before its EKF has one (before it uses GPS): when it already had one, the link maps between the
   two frames (`frame_offset_ned`, the area-frame NED of the autopilot's origin) instead.
3. ARMING: GUIDED (ArduCopter custom mode 4; PX4 OFFBOARD) and MAV_CMD_COMPONENT_ARM_DISARM every
   `retry_s` until the HEARTBEAT says armed in that mode. Refusals (COMMAND_ACK, STATUSTEXT such as
   "PreArm: Need Position Estimate": the EKF warming up) are logged once each; after `arm_timeout_s` the
   bring-up fails with one line naming the last reason the autopilot gave.
4. TAKEOFF: home on the ground under the vehicle (MAV_CMD_DO_SET_HOME), MAV_CMD_NAV_TAKEOFF to the region's
   altitude, until the vehicle is within `takeoff_tolerance` of it (PX4: a position setpoint up instead).
5. SPEED: MAV_CMD_DO_CHANGE_SPEED to the path speed (8 m per 2.5 s = 3.2 m/s at the defaults).
6. FLYING: setpoints allowed. Watched: the link (no HEARTBEAT for `link_timeout_s`), the mode (changed
   by anyone else: a ground station or the pilot taking control), disarming, failsafes (a STATUSTEXT
   naming one, or system_status CRITICAL/EMERGENCY). Any of them -> HOLDING.
7. LANDING (`land()` at the run's end): LAND until the HEARTBEAT says disarmed -> LANDED.

HOLDING and FAILED are final: no more setpoints (`setpoints_allowed` false), `reason` says why, once.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from agents.mavlink_link import FlightControllerLink
from protocol import mavlink as pm
from protocol.mavlink import autopilot as ap
from protocol.mavlink import mavlink2


class Phase(enum.Enum):
    WAIT_HEARTBEAT = "waiting for the autopilot's heartbeat"
    CONFIGURE = "requesting streams and setting the EKF origin"
    ARMING = "switching to guided and arming"
    TAKEOFF = "taking off"
    SPEED = "setting the path speed"
    FLYING = "flying"
    LANDING = "landing"
    LANDED = "landed and disarmed"
    HOLDING = "holding (no setpoints)"
    FAILED = "failed to bring the vehicle up"


STREAMS_HZ: dict[int, float] = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
"""What the agent asks the autopilot to stream (STATUSTEXT and COMMAND_ACK always come)."""

_FAILSAFE_WORDS = ("failsafe", "fence breach", "crash", "ekf variance", "radio fs", "battery fs")
_STATE_FAILSAFE = (mavlink2.MAV_STATE_CRITICAL, mavlink2.MAV_STATE_EMERGENCY)


@dataclass
class BringUpOptions:
    heartbeat_timeout_s: float = 30.0
    """no HEARTBEAT from the vehicle within this -> FAILED."""
    origin_timeout_s: float = 30.0
    """no GPS_GLOBAL_ORIGIN within this after the first HEARTBEAT -> go on without an origin check
    (the EKF sets its own from GPS: its origin is asked for again when arming succeeded)."""
    arm_timeout_s: float = 120.0
    """refusing guided/arming longer than this -> FAILED with the autopilot's last reason (EKF warm-up
    takes about 45 s of autopilot time in ArduCopter SITL)."""
    takeoff_timeout_s: float = 180.0
    land_timeout_s: float = 240.0
    retry_s: float = 1.0
    """re-send interval of an unanswered command."""
    link_timeout_s: float = 3.0
    """no HEARTBEAT this long while flying: the link dropped."""
    takeoff_tolerance: float = 0.95
    """takeoff done at this fraction of the altitude."""
    speed_factor: float = 2.5
    """the speed limit set (MAV_CMD_DO_CHANGE_SPEED) as a multiple of the path speed: the trajectory moves at
    the path speed, the limit above it lets the vehicle catch up after a turn (at 1, ArduCopter SITL's
    step-end error was p95 10.7 m; at 2.5 with agile tuning, 1.6 m)."""


@dataclass
class BringUpLog:
    """What happened, for the operator (each line once) and for tests."""

    lines: list[str] = field(default_factory=list)
    seen: set[str] = field(default_factory=set)

    def once(self, line: str) -> bool:
        if line in self.seen:
            return False
        self.seen.add(line)
        self.lines.append(line)
        return True


class AutopilotBringUp:
    """Vehicle `sysid`'s bring-up and flight watch (see the module doc). Positions are area-frame
    (x north, y east, alt up, metres) through `position_m`, the caller's view of the vehicle."""

    def __init__(self, sysid: int, origin: pm.GeoOrigin, takeoff_alt_m: Callable[[], float], speed_m_s: float,
                 options: BringUpOptions | None = None, *, position_m: Callable[[], tuple[float, float, float] | None],
                 on_line: Callable[[str], None] | None = None) -> None:
        self.sysid = sysid
        self.origin = origin
        self.takeoff_alt_m = takeoff_alt_m
        self.speed_m_s = float(speed_m_s)
        self.opt = options or BringUpOptions()
        self.position_m = position_m
        self.on_line = on_line
        self.phase = Phase.WAIT_HEARTBEAT
        self.reason: str | None = None
        """why it holds or failed (None otherwise)."""
        self.log = BringUpLog()
        self.heartbeat: pm.Heartbeat | None = None
        self.autopilot = mavlink2.MAV_AUTOPILOT_GENERIC
        self.ekf_origin: pm.GeoOrigin | None = None
        self.home_set = False
        self.speed_set = False
        self.takeoff_target_m: float | None = None
        self.takeoff_accepted = False
        self.last_refusal: str | None = None
        self.last_failsafe_text: tuple[float, str] | None = None
        self.t_start: float | None = None
        self.t_heartbeat: float | None = None
        self.t_phase: float = 0.0
        self.t_armed: float | None = None
        """when the vehicle first reported armed (the EKF warm-up ends about then)."""
        self.t_flying: float | None = None
        self._last_heartbeat_s: float | None = None
        self._next_send: dict[str, float] = {}
        self._streams_acked: set[int] = set()
        self._origin_sent = False

    # ---- the autopilot's view -----------------------------------------------------------------

    @property
    def is_px4(self) -> bool:
        return self.autopilot == ap.AUTOPILOT_PX4

    @property
    def guided_mode(self) -> int:
        return pm.PX4_CUSTOM_MODE_OFFBOARD if self.is_px4 else ap.COPTER_GUIDED

    def in_guided(self) -> bool:
        hb = self.heartbeat
        if hb is None:
            return False
        if self.is_px4:
            return (hb.custom_mode >> 16) & 0xFF == 6
        return hb.custom_mode == ap.COPTER_GUIDED

    @property
    def armed(self) -> bool:
        return self.heartbeat is not None and self.heartbeat.armed

    @property
    def setpoints_allowed(self) -> bool:
        """Whether the agent may send position setpoints now (FLYING only; PX4 also before OFFBOARD)."""
        return self.phase is Phase.FLYING or (self.is_px4 and self.phase in (Phase.ARMING, Phase.TAKEOFF))

    @property
    def done(self) -> bool:
        return self.phase in (Phase.LANDED, Phase.HOLDING, Phase.FAILED)

    @property
    def frame_offset_ned(self) -> tuple[float, float, float]:
        """Area-frame NED of the autopilot's EKF origin: area = local + offset (zero when it took ours)."""
        if self.ekf_origin is None:
            return 0.0, 0.0, 0.0
        return pm.geodetic_to_ned(self.origin, *self.ekf_origin)

    def _say(self, line: str) -> None:
        if self.log.once(line) and self.on_line is not None:
            self.on_line(line)

    def _enter(self, phase: Phase, now: float) -> None:
        self.phase = phase
        self.t_phase = now
        self._next_send.clear()

    def _stop(self, phase: Phase, reason: str, now: float) -> None:
        if self.done:
            return
        self.reason = reason
        self._enter(phase, now)
        self._say(f"vehicle {self.sysid}: {reason}")

    # ---- in -----------------------------------------------------------------------------------

    def handle(self, msg: pm.MAVLinkMessage, now_s: float) -> None:
        """One message from the vehicle's autopilot (system `sysid`, component 1)."""
        if self.t_start is None:
            self.t_start = now_s
        t = pm.msg_type(msg)
        if t == "HEARTBEAT":
            hb = pm.parse_heartbeat(msg)
            if hb is not None:
                self._take_heartbeat(hb, now_s)
        elif t == "STATUSTEXT":
            st = ap.parse_statustext(msg)
            if st is not None:
                self._take_statustext(st, now_s)
        elif t == "COMMAND_ACK":
            ack = ap.parse_command_ack(msg)
            if ack is not None:
                self._take_ack(ack, now_s)
        elif t == "GPS_GLOBAL_ORIGIN":
            org = ap.parse_gps_global_origin(msg)
            if org is not None:
                first = self.ekf_origin is None
                self.ekf_origin = org
                if first:
                    n, e, d = self.frame_offset_ned
                    where = ("the area's georeference" if math.hypot(n, e) < 0.5 and abs(d) < 0.5 else
                             f"{n:.1f} m north, {e:.1f} m east, {-d:.1f} m up of the area's corner (mapped)")
                    self._say(f"vehicle {self.sysid}: EKF origin at {where}")

    def _take_heartbeat(self, hb: pm.Heartbeat, now: float) -> None:
        if self.phase is Phase.WAIT_HEARTBEAT:
            if hb.autopilot not in (ap.AUTOPILOT_ARDUPILOT, ap.AUTOPILOT_PX4):
                name = ap.AUTOPILOT_NAMES.get(hb.autopilot, f"type {hb.autopilot}")
                self.heartbeat = hb
                self._stop(Phase.HOLDING, f"autopilot is {name}, not ArduPilot or PX4: not flying it", now)
                return
            self.autopilot = hb.autopilot
            self.t_heartbeat = now
            self._say(f"vehicle {self.sysid}: {ap.AUTOPILOT_NAMES[hb.autopilot]} autopilot, mode "
                      f"{ap.mode_name(hb.autopilot, hb.custom_mode)}, {'armed' if hb.armed else 'disarmed'}")
            self._enter(Phase.CONFIGURE, now)
        prev, self.heartbeat = self.heartbeat, hb
        self._last_heartbeat_s = now
        if self.phase is Phase.FLYING:
            if not hb.armed:
                self._stop(Phase.HOLDING, "disarmed by someone else", now)
            elif not self.in_guided():
                mode = ap.mode_name(self.autopilot, hb.custom_mode)
                fs = self._recent_failsafe(now)
                why = f"failsafe ({fs}): mode {mode}" if fs else \
                    f"mode changed to {mode} by someone else (a ground station or the pilot took control)"
                self._stop(Phase.HOLDING, why, now)
            elif hb.system_status in _STATE_FAILSAFE:
                fs = self._recent_failsafe(now)
                self._stop(Phase.HOLDING, f"failsafe: system status {hb.system_status}" + (f" ({fs})" if fs else ""),
                           now)
        elif self.phase is Phase.LANDING and not hb.armed and prev is not None:
            self._enter(Phase.LANDED, now)
            self._say(f"vehicle {self.sysid}: landed and disarmed")

    def _recent_failsafe(self, now: float) -> str | None:
        if self.last_failsafe_text is not None and now - self.last_failsafe_text[0] <= 5.0:
            return self.last_failsafe_text[1]
        return None

    def _take_statustext(self, st: ap.StatusText, now: float) -> None:
        low = st.text.lower()
        if any(w in low for w in _FAILSAFE_WORDS):
            self.last_failsafe_text = (now, st.text)
            self._say(f"vehicle {self.sysid} says: {st.text}")
            if self.phase is Phase.FLYING and st.severity <= ap.SEVERITY_WARNING:
                self._stop(Phase.HOLDING, f"failsafe: {st.text}", now)
            return
        if self.phase in (Phase.CONFIGURE, Phase.ARMING, Phase.TAKEOFF) and (
                low.startswith(("prearm", "arm:", "mode change")) or "fail" in low or "need" in low):
            self.last_refusal = st.text
            self._say(f"vehicle {self.sysid} refuses: {st.text}")
        elif st.severity <= ap.SEVERITY_WARNING:
            self._say(f"vehicle {self.sysid} says: {st.text}")

    def _take_ack(self, ack: ap.CommandAck, now: float) -> None:
        c = ack.command
        if c == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._streams_acked.add(-1)  # answered (which one is not said): stop re-sending all at once
            return
        if c == mavlink2.MAV_CMD_DO_CHANGE_SPEED and self.phase is Phase.SPEED:
            self.speed_set = ack.accepted
            if not ack.accepted:
                self._say(f"vehicle {self.sysid}: speed change {ack.result_name}; flying at its own speed")
            self._fly(now)
            return
        if c == mavlink2.MAV_CMD_NAV_TAKEOFF and ack.accepted:
            self.takeoff_accepted = True
            return
        if c == mavlink2.MAV_CMD_DO_SET_HOME:
            self.home_set = self.home_set or ack.accepted
            return
        if ack.accepted or ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
            return
        what = {mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: "arming", mavlink2.MAV_CMD_DO_SET_MODE: "guided mode",
                mavlink2.MAV_CMD_NAV_TAKEOFF: "takeoff", mavlink2.MAV_CMD_NAV_LAND: "landing"}.get(c)
        if what is not None and self.phase in (Phase.ARMING, Phase.TAKEOFF, Phase.LANDING):
            line = f"{what} {ack.result_name}"
            if self.last_refusal is None or not self.last_refusal.startswith(("PreArm", "Arm")):
                self.last_refusal = line
            self._say(f"vehicle {self.sysid} refuses: {line}")

    # ---- out ----------------------------------------------------------------------------------

    def _due(self, key: str, now: float, period: float | None = None) -> bool:
        if now < self._next_send.get(key, -math.inf):
            return False
        self._next_send[key] = now + (self.opt.retry_s if period is None else period)
        return True

    def poll(self, now_s: float) -> list[pm.MAVLinkMessage]:
        """What to send now; moves on timeouts. Call often (every 20-100 ms)."""
        if self.t_start is None:
            self.t_start = now_s
        ph = self.phase
        if ph is Phase.WAIT_HEARTBEAT:
            if now_s - self.t_start > self.opt.heartbeat_timeout_s:
                self._stop(Phase.FAILED, f"no heartbeat from the autopilot within {self.opt.heartbeat_timeout_s:.0f} s",
                           now_s)
            return []
        if ph in (Phase.FLYING, Phase.TAKEOFF, Phase.SPEED, Phase.ARMING, Phase.LANDING):
            last = self._last_heartbeat_s
            if last is not None and now_s - last > self.opt.link_timeout_s:
                self._stop(Phase.HOLDING if ph is not Phase.ARMING else Phase.FAILED,
                           f"link lost: no heartbeat for {now_s - last:.1f} s", now_s)
                return []
        step = {Phase.CONFIGURE: self._poll_configure, Phase.ARMING: self._poll_arming,
                Phase.TAKEOFF: self._poll_takeoff, Phase.SPEED: self._poll_speed,
                Phase.LANDING: self._poll_landing}.get(ph)
        return step(now_s) if step is not None else []

    def _poll_configure(self, now: float) -> list[pm.MAVLinkMessage]:
        out: list[pm.MAVLinkMessage] = []
        s = self.sysid
        if -1 not in self._streams_acked and self._due("streams", now, 2.0):
            out += [ap.set_message_interval(s, mid, hz) for mid, hz in STREAMS_HZ.items()]
        if self._due("origin", now, 2.0):
            if not self._origin_sent or self.ekf_origin is None:
                out.append(ap.set_gps_global_origin(s, self.origin))
                self._origin_sent = True
            out.append(ap.request_message(s, mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
        if self.ekf_origin is not None or now - self.t_phase > self.opt.origin_timeout_s:
            if self.ekf_origin is None:
                self._say(f"vehicle {self.sysid}: no EKF origin reported yet; asking again once armed")
            self._enter(Phase.ARMING, now)
            return out + self._poll_arming(now)
        return out

    def _poll_arming(self, now: float) -> list[pm.MAVLinkMessage]:
        if self.armed and self.in_guided():
            self.t_armed = now
            self._say(f"vehicle {self.sysid}: armed in guided after {now - (self.t_heartbeat or now):.1f} s")
            self._enter(Phase.TAKEOFF, now)
            self.takeoff_target_m = float(self.takeoff_alt_m())
            return self._poll_takeoff(now)
        if now - self.t_phase > self.opt.arm_timeout_s:
            why = self.last_refusal or "no answer"
            self._stop(Phase.FAILED, f"refused to arm in guided for {self.opt.arm_timeout_s:.0f} s: {why}", now)
            return []
        out: list[pm.MAVLinkMessage] = []
        if self._due("arm", now, max(self.opt.retry_s, 2.0)):
            if not self.in_guided():
                out.append(pm.set_mode_command(self.sysid, self.guided_mode))
            if not self.armed:
                out.append(pm.arm_command(self.sysid, True))
        return out

    def _poll_takeoff(self, now: float) -> list[pm.MAVLinkMessage]:
        out: list[pm.MAVLinkMessage] = []
        s = self.sysid
        alt = self.takeoff_target_m or 0.0
        if self.ekf_origin is None and self._due("origin", now, 2.0):
            out.append(ap.request_message(s, mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
        pos = self.position_m()
        if not self.home_set and pos is not None and self._due("home", now, 2.0):
            # home on the area's ground under the vehicle (not "here": that would put it in the air)
            out.append(ap.set_home_command(s, pm.GeoOrigin(*pm.ned_to_geodetic(self.origin, pos[0], pos[1], 0.0))))
        if not self.is_px4 and not self.takeoff_accepted and self._due("takeoff", now, 3.0):
            out.append(ap.takeoff_command(s, alt))
        if pos is not None and pos[2] >= self.opt.takeoff_tolerance * alt:
            self._say(f"vehicle {self.sysid}: at {pos[2]:.1f} m after {now - self.t_phase:.1f} s of climb")
            self._enter(Phase.SPEED, now)
            return out + self._poll_speed(now)
        if not self.armed and now - self.t_phase > 2.0:
            self._stop(Phase.HOLDING, "disarmed during takeoff" + (f" ({self.last_refusal})"
                                                                   if self.last_refusal else ""), now)
        elif now - self.t_phase > self.opt.takeoff_timeout_s:
            self._stop(Phase.HOLDING, f"not at {alt:.0f} m within {self.opt.takeoff_timeout_s:.0f} s", now)
        return out

    def _poll_speed(self, now: float) -> list[pm.MAVLinkMessage]:
        out: list[pm.MAVLinkMessage] = []
        if self._due("speed", now):
            out.append(ap.change_speed_command(self.sysid, self.speed_m_s * self.opt.speed_factor))
        if now - self.t_phase > 5 * self.opt.retry_s:  # no answer: fly at the autopilot's own speed
            self._say(f"vehicle {self.sysid}: no answer to the speed change; flying at its own speed")
            self._fly(now)
        return out

    def _fly(self, now: float) -> None:
        self._enter(Phase.FLYING, now)
        self.t_flying = now
        self._say(f"vehicle {self.sysid}: flying guided" + (f" at {self.speed_m_s:.2f} m/s, limit "
                                                            f"{self.speed_m_s * self.opt.speed_factor:.2f} m/s"
                                                            if self.speed_set else ""))

    def _poll_landing(self, now: float) -> list[pm.MAVLinkMessage]:
        out: list[pm.MAVLinkMessage] = []
        if self._due("land", now, 3.0):
            out.append(ap.land_command(self.sysid) if not self.is_px4
                       else pm.set_mode_command(self.sysid, ap.PX4_AUTO_LAND))
        if now - self.t_phase > self.opt.land_timeout_s:
            self._stop(Phase.HOLDING, f"not landed within {self.opt.land_timeout_s:.0f} s", now)
        return out

    def land(self, now_s: float) -> None:
        """The run is over: land where it is and disarm (only from flight; a held vehicle is left alone)."""
        if self.phase in (Phase.FLYING, Phase.TAKEOFF, Phase.SPEED):
            self._enter(Phase.LANDING, now_s)
            self._say(f"vehicle {self.sysid}: run over, landing")
        elif self.phase in (Phase.WAIT_HEARTBEAT, Phase.CONFIGURE, Phase.ARMING):
            self._stop(Phase.FAILED, "run over before the vehicle was flying", now_s)

    def warm_up_s(self) -> float | None:
        """From the first HEARTBEAT to armed in guided (mostly the EKF's warm-up), seconds of `now_s`."""
        if self.t_armed is None or self.t_heartbeat is None:
            return None
        return self.t_armed - self.t_heartbeat


# ---- the socket shell ---------------------------------------------------------------------------

class AutopilotSupervisor:
    """Runs an `AutopilotBringUp` over a `FlightControllerLink`: feeds it the link's messages, sends what it
    asks for on each `tick`, and gates the link's setpoints (`setpoints_enabled`) and frame offset.

    Attach before the link's thread starts (`attach`); `wait_flying` blocks until the vehicle flies
    guided, holds or failed; `finish` lands and disarms it at the run's end.
    """

    def __init__(self, link: FlightControllerLink, origin: pm.GeoOrigin, takeoff_alt_m: Callable[[], float],
                 options: BringUpOptions | None = None, *, on_line: Callable[[str], None] | None = None) -> None:
        self.link = link
        self.bringup = AutopilotBringUp(link.sysid, origin, takeoff_alt_m, link.speed_m_s, options,
                                        position_m=lambda: link.position_m, on_line=on_line)
        self.sent = 0

    def attach(self) -> AutopilotSupervisor:
        lk = self.link
        lk.setpoints_enabled = False
        lk.feed_forward = False  # no taper: path steps are trajectories on the autopilot's clock
        lk.trajectory = True
        lk.listeners.append(self.bringup.handle)
        lk.on_tick.append(self.on_tick)
        return self

    def on_tick(self, now: float) -> None:
        b, lk = self.bringup, self.link
        if lk.link_lost is not None and not b.done and b.phase is not Phase.WAIT_HEARTBEAT:
            b._stop(Phase.HOLDING if b.phase is not Phase.ARMING else Phase.FAILED,
                    f"link lost: {lk.link_lost}", now)
        for msg in b.poll(now):
            if lk._send(msg):
                self.sent += 1
        lk.frame_offset_ned = b.frame_offset_ned
        was = lk.setpoints_enabled
        lk.setpoints_enabled = b.setpoints_allowed
        if b.is_px4 and b.phase in (Phase.ARMING, Phase.TAKEOFF) and lk.position_m is not None:
            x, y, _ = lk.position_m  # PX4 takes OFFBOARD only while setpoints stream: climb by one
            alt = b.takeoff_target_m if b.takeoff_target_m is not None else float(b.takeoff_alt_m())
            if lk.target_m is None or lk.target_m[2] != alt:
                lk._target = (x, y, alt)
                lk._next_setpoint_s = now
        if was and not lk.setpoints_enabled:
            lk._next_setpoint_s = math.inf  # held: the autopilot keeps its last target, we send nothing

    @property
    def flying(self) -> bool:
        return self.bringup.phase is Phase.FLYING

    def wait_flying(self, timeout_s: float | None = None) -> bool:
        """Block (ticking the link when it has no thread) until flying guided, held or failed; True if flying."""
        o = self.bringup.opt
        limit = timeout_s if timeout_s is not None else (o.heartbeat_timeout_s + o.origin_timeout_s
                                                         + o.arm_timeout_s + o.takeoff_timeout_s + 30.0)
        self.link.wait_for(lambda _lk: self.bringup.phase is Phase.FLYING or self.bringup.done, limit, poll_s=0.05)
        return self.flying

    def finish(self, timeout_s: float | None = None) -> bool:
        """Land and disarm (from flight); True once the vehicle reported disarmed."""
        with self.link._lock:
            self.bringup.land(self.link._clock())
        if self.bringup.phase is not Phase.LANDING:
            return self.bringup.phase is Phase.LANDED
        limit = timeout_s if timeout_s is not None else self.bringup.opt.land_timeout_s + 5.0
        self.link.wait_for(lambda _lk: self.bringup.phase is not Phase.LANDING, limit, poll_s=0.05)
        return self.bringup.phase is Phase.LANDED
