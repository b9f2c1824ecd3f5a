"""Bringing up a real autopilot (agents.autopilot): the pure state machine fed scripted ArduPilot messages,
and its socket shell over TCP against a scripted vehicle on loopback."""

from __future__ import annotations

import math
import socket
import threading
import time
from typing import Any

import pytest

from agents.autopilot import AutopilotBringUp, AutopilotSupervisor, BringUpOptions, Phase
from agents.mavlink_link import FlightControllerLink, parse_link_address
from protocol import mavlink as pm
from protocol.mavlink import autopilot as ap
from protocol.mavlink import mavlink2

ORIGIN = pm.GeoOrigin(22.3364, 114.2655, 0.0)
ARDU = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
STABILIZE, GUIDED, LOITER, RTL = 0, 4, 5, 6


def hb(*, armed: bool = False, mode: int = STABILIZE, autopilot: int = ARDU,
       status: int = mavlink2.MAV_STATE_STANDBY) -> pm.MAVLinkMessage:
    return pm.heartbeat_autopilot(armed=armed, guided=mode == GUIDED, custom_mode=mode, autopilot=autopilot,
                                  system_status=status)


def text(t: str, severity: int = mavlink2.MAV_SEVERITY_CRITICAL) -> pm.MAVLinkMessage:
    return mavlink2.MAVLink_statustext_message(severity, t.encode())


def ack(cmd: int, result: int = mavlink2.MAV_RESULT_ACCEPTED) -> pm.MAVLinkMessage:
    return pm.command_ack(cmd, result)


def origin_msg(o: pm.GeoOrigin) -> pm.MAVLinkMessage:
    return mavlink2.MAVLink_gps_global_origin_message(round(o.lat_deg * 1e7), round(o.lon_deg * 1e7),
                                                      round(o.alt_m * 1000))


class Script:
    """A bring-up with a settable vehicle position and a record of everything sent."""

    def __init__(self, **opts: Any) -> None:
        self.pos: tuple[float, float, float] | None = (100.0, 50.0, 0.0)
        self.lines: list[str] = []
        self.b = AutopilotBringUp(1, ORIGIN, lambda: 30.0, 3.2, BringUpOptions(**opts), position_m=lambda: self.pos,
                                  on_line=self.lines.append)
        self.t = 0.0
        self.sent: list[pm.MAVLinkMessage] = []

    def feed(self, *msgs: pm.MAVLinkMessage, dt: float = 0.1) -> list[pm.MAVLinkMessage]:
        for m in msgs:
            self.b.handle(m, self.t)
        out = self.b.poll(self.t)
        self.sent += out
        self.t += dt
        return out

    def commands(self, out: list[pm.MAVLinkMessage]) -> list[int]:
        return [int(m.command) for m in out if pm.msg_type(m) == "COMMAND_LONG"]

    def to_flying(self) -> None:
        self.feed(hb())
        self.feed(origin_msg(ORIGIN), ack(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL))
        self.feed(hb(armed=True, mode=GUIDED))
        self.pos = (100.0, 50.0, 29.0)
        self.feed(hb(armed=True, mode=GUIDED))
        self.feed(ack(mavlink2.MAV_CMD_DO_CHANGE_SPEED))
        assert self.b.phase is Phase.FLYING


def test_full_bring_up_in_order() -> None:
    s = Script()
    assert s.feed() == [] and s.b.phase is Phase.WAIT_HEARTBEAT
    out = s.feed(hb())
    assert s.b.phase is Phase.CONFIGURE
    ids = [int(m.param1) for m in out if pm.msg_type(m) == "COMMAND_LONG"
           and m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert {mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT} <= set(ids)
    sgo = [m for m in out if pm.msg_type(m) == "SET_GPS_GLOBAL_ORIGIN"]
    assert len(sgo) == 1 and sgo[0].latitude == 223364000 and sgo[0].longitude == 1142655000
    assert mavlink2.MAV_CMD_REQUEST_MESSAGE in s.commands(out)
    out = s.feed(origin_msg(ORIGIN), ack(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL))
    assert s.b.phase is Phase.ARMING and s.b.frame_offset_ned == pytest.approx((0, 0, 0), abs=1e-6)
    assert s.commands(out) == [mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]
    assert next(m for m in out if m.command == mavlink2.MAV_CMD_DO_SET_MODE).param2 == GUIDED
    assert not s.b.setpoints_allowed
    out = s.feed(hb(armed=True, mode=GUIDED))
    assert s.b.phase is Phase.TAKEOFF
    takeoff = [m for m in out if pm.msg_type(m) == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_NAV_TAKEOFF]
    assert takeoff and takeoff[0].param7 == pytest.approx(30.0)
    home = next(m for m in out if pm.msg_type(m) == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_DO_SET_HOME)
    lat, lon, alt = pm.ned_to_geodetic(ORIGIN, 100.0, 50.0, 0.0)
    assert (home.param1, home.param5, home.param6, home.param7) == pytest.approx((0, lat, lon, alt))
    s.pos = (100.0, 50.0, 20.0)
    s.feed(hb(armed=True, mode=GUIDED))
    assert s.b.phase is Phase.TAKEOFF
    s.pos = (100.0, 50.0, 28.6)  # 95 % of 30 m
    out = s.feed(hb(armed=True, mode=GUIDED))
    assert s.b.phase is Phase.SPEED
    speed = [m for m in out if pm.msg_type(m) == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_DO_CHANGE_SPEED]
    assert speed and speed[0].param2 == pytest.approx(3.2 * 2.5) and speed[0].param1 == 1  # room to catch up
    s.feed(ack(mavlink2.MAV_CMD_DO_CHANGE_SPEED))
    assert s.b.phase is Phase.FLYING and s.b.setpoints_allowed and s.b.speed_set
    assert s.b.warm_up_s() == pytest.approx(0.2)
    # the end: land, then disarmed
    s.b.land(s.t)
    out = s.feed(hb(armed=True, mode=GUIDED))
    assert s.b.phase is Phase.LANDING and mavlink2.MAV_CMD_NAV_LAND in s.commands(out)
    assert not s.b.setpoints_allowed
    s.feed(hb(armed=False, mode=9))
    assert s.b.phase is Phase.LANDED and s.b.done and s.b.reason is None


def test_prearm_refusals_logged_once_then_timeout_names_the_reason() -> None:
    s = Script(arm_timeout_s=10.0)
    s.feed(hb())
    s.feed(origin_msg(ORIGIN))
    for _ in range(50):  # 5 s of refusals, every retry answered the same way
        s.feed(hb(), ack(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_RESULT_FAILED),
               text("PreArm: Need Position Estimate"))
    assert s.b.phase is Phase.ARMING
    refusals = [ln for ln in s.lines if "refuses" in ln]
    assert refusals == ["vehicle 1 refuses: arming failed", "vehicle 1 refuses: PreArm: Need Position Estimate"]
    arms = [m for m in s.sent
            if pm.msg_type(m) == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]
    assert 2 <= len(arms) <= 4  # re-sent every 2 s, not every poll
    for _ in range(60):
        s.feed(hb())
    assert s.b.phase is Phase.FAILED
    assert s.b.reason == "refused to arm in guided for 10 s: PreArm: Need Position Estimate"
    assert s.lines[-1] == "vehicle 1: " + s.b.reason and not s.b.setpoints_allowed


def test_not_ardupilot_or_px4_holds() -> None:
    s = Script()
    s.feed(hb(autopilot=mavlink2.MAV_AUTOPILOT_GENERIC))
    assert s.b.phase is Phase.HOLDING and "generic, not ArduPilot or PX4" in (s.b.reason or "")
    assert s.feed(hb(autopilot=mavlink2.MAV_AUTOPILOT_GENERIC)) == [] and len(s.lines) == 1


def test_no_heartbeat_fails() -> None:
    s = Script(heartbeat_timeout_s=2.0)
    for _ in range(25):
        s.feed()
    assert s.b.phase is Phase.FAILED and "no heartbeat" in (s.b.reason or "")


def test_origin_already_set_is_mapped() -> None:
    s = Script()
    s.feed(hb())
    n, e = 100.0, -20.0
    lat, lon, alt = pm.ned_to_geodetic(ORIGIN, n, e, -5.0)
    s.feed(origin_msg(pm.GeoOrigin(lat, lon, alt)))
    assert s.b.phase is Phase.ARMING
    assert s.b.frame_offset_ned == pytest.approx((n, e, -5.0), abs=0.02)
    assert any("mapped" in ln for ln in s.lines)


@pytest.mark.parametrize(("msgs", "why"), [
    ([hb(armed=True, mode=LOITER)], "mode changed to LOITER by someone else"),
    ([hb(armed=False, mode=GUIDED)], "disarmed by someone else"),
    ([text("Battery Failsafe"), hb(armed=True, mode=RTL)], "failsafe: Battery Failsafe"),
    ([hb(armed=True, mode=GUIDED, status=mavlink2.MAV_STATE_CRITICAL)], "failsafe: system status"),
])
def test_bad_input_while_flying_holds_once(msgs: list[pm.MAVLinkMessage], why: str) -> None:
    s = Script()
    s.to_flying()
    s.feed(*msgs)
    assert s.b.phase is Phase.HOLDING and (s.b.reason or "").startswith(why)
    assert not s.b.setpoints_allowed
    n = len(s.lines)
    s.feed(*msgs)
    s.feed(hb(armed=True, mode=GUIDED))  # back in guided: still held, nothing logged again
    assert s.b.phase is Phase.HOLDING and len(s.lines) == n


def test_link_lost_while_flying_holds() -> None:
    s = Script(link_timeout_s=1.0)
    s.to_flying()
    for _ in range(12):
        s.feed()
    assert s.b.phase is Phase.HOLDING and (s.b.reason or "").startswith("link lost")
    s.b.land(s.t)
    assert s.b.phase is Phase.HOLDING  # a held vehicle is left alone at the end


# ---- the link's TCP transport and the supervisor over it ---------------------------------------

def test_tcp_address() -> None:
    assert parse_link_address("tcp:127.0.0.1:5760") == (("127.0.0.1", 5760), None, True)
    assert parse_link_address("udpout:127.0.0.1:14550").tcp is False
    with pytest.raises(ValueError):
        parse_link_address("tcp:nowhere")


class FakeArduCopter:
    """An ArduCopter-like vehicle on a loopback TCP port: refuses to arm twice ("PreArm: ..."), then arms
    in GUIDED, climbs 10 m/s on NAV_TAKEOFF, flies position targets at once, lands and disarms on NAV_LAND.
    Its bytes go out in small pieces (a TCP stream, not datagrams)."""

    def __init__(self) -> None:
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = int(self.srv.getsockname()[1])
        self.mav = pm.new_mavlink(1, pm.COMP_AUTOPILOT)
        self.rx = pm.new_mavlink(255, 0)
        self.stream = ap.StreamDecoder(self.rx)
        self.mode, self.armed, self.refusals = STABILIZE, False, 2
        self.pos = [0.0, 0.0, 0.0]  # local NED
        self.climb_to: float | None = None
        self.origin: pm.GeoOrigin | None = None
        self.setpoints: list[tuple[float, float, float]] = []
        self.speed: float | None = None
        self.stop = threading.Event()
        self.drop_after_setpoints: int | None = None
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def send(self, conn: socket.socket, msg: pm.MAVLinkMessage) -> None:
        data = pm.encode(self.mav, msg)
        for i in range(0, len(data), 7):
            conn.sendall(data[i:i + 7])

    def run(self) -> None:
        conn, _ = self.srv.accept()
        conn.settimeout(0.02)
        with conn:
            try:
                self.serve(conn)
            except (ConnectionResetError, BrokenPipeError):
                return  # the supervisor hung up hard: a vehicle link going away, not a failure of the fake

    def serve(self, conn: socket.socket) -> None:
        t_next = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= t_next:
                t_next = now + 0.05
                if self.climb_to is not None:
                    self.pos[2] = max(self.pos[2] - 0.5, -self.climb_to)
                self.send(conn, hb(armed=self.armed, mode=self.mode))
                self.send(conn, pm.local_position_ned(0, *self.pos))
            try:
                data = conn.recv(4096)
            except TimeoutError:
                continue
            if not data:
                return
            for m in self.stream.feed(data).messages:
                self.answer(conn, m)
            if self.drop_after_setpoints is not None and len(self.setpoints) >= self.drop_after_setpoints:
                return

    def answer(self, conn: socket.socket, m: pm.MAVLinkMessage) -> None:
        t = pm.msg_type(m)
        if t == "SET_GPS_GLOBAL_ORIGIN":
            self.origin = pm.GeoOrigin(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000)
            self.send(conn, origin_msg(self.origin))
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append((m.x, m.y, m.z))
            self.pos = [m.x, m.y, m.z]
            self.climb_to = None
        elif t == "COMMAND_LONG":
            c = int(m.command)
            res = mavlink2.MAV_RESULT_ACCEPTED
            if c == mavlink2.MAV_CMD_DO_SET_MODE:
                self.mode = int(m.param2)
            elif c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                if self.refusals > 0:
                    self.refusals -= 1
                    res = mavlink2.MAV_RESULT_FAILED
                    self.send(conn, text("PreArm: Need Position Estimate"))
                else:
                    self.armed = m.param1 == 1
            elif c == mavlink2.MAV_CMD_NAV_TAKEOFF:
                self.climb_to = float(m.param7)
            elif c == mavlink2.MAV_CMD_DO_CHANGE_SPEED:
                self.speed = float(m.param2)
            elif c == mavlink2.MAV_CMD_NAV_LAND:
                self.mode, self.armed, self.pos[2] = 9, False, 0.0
            self.send(conn, ack(c, res))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.srv.close()


def test_supervisor_flies_a_vehicle_over_tcp() -> None:
    v = FakeArduCopter()
    lines: list[str] = []
    try:
        with FlightControllerLink(1, f"tcp:127.0.0.1:{v.port}", speed_m_s=3.2) as link:
            sup = AutopilotSupervisor(link, ORIGIN, lambda: 20.0, BringUpOptions(retry_s=0.1),
                                      on_line=lines.append).attach()
            link.start(0.01)
            assert link.wait_for(lambda _lk: sup.bringup.phase is Phase.ARMING, 5.0)
            link.goto(5.0, 5.0, 20.0)  # not flying yet: recorded, not sent
            assert link.setpoints_sent == 0
            link._target = None
            assert sup.wait_flying(10.0), lines
            assert v.origin == ORIGIN and v.speed == pytest.approx(8.0) and v.armed and v.mode == GUIDED
            assert v.setpoints == [] and link.position_m == pytest.approx((0.0, 0.0, 20.0), abs=1.0)
            assert sum("refuses: PreArm: Need Position Estimate" in ln for ln in lines) == 1
            link.goto(8.0, 0.0, 20.0)
            assert link.wait_for(lambda lk: lk.position_m is not None and math.dist(lk.position_m, (8, 0, 20)) < 1e-3,
                                 3.0)
            assert v.setpoints[-1] == pytest.approx((8.0, 0.0, -20.0))
            assert sup.finish(5.0) and not v.armed
            assert link.bad_packets == 0
    finally:
        v.close()


def test_supervisor_holds_when_the_tcp_link_drops() -> None:
    v = FakeArduCopter()
    v.refusals = 0
    try:
        with FlightControllerLink(1, f"tcp:127.0.0.1:{v.port}", speed_m_s=3.2) as link:
            sup = AutopilotSupervisor(link, ORIGIN, lambda: 10.0, BringUpOptions(retry_s=0.1)).attach()
            link.start(0.01)
            assert sup.wait_flying(10.0)
            v.drop_after_setpoints = 1
            link.goto(3.0, 0.0, 10.0)
            assert link.wait_for(lambda _lk: sup.bringup.phase is Phase.HOLDING, 5.0)
            assert (sup.bringup.reason or "").startswith("link lost")
            sent = link.setpoints_sent
            link.goto(6.0, 0.0, 10.0)
            time.sleep(0.3)
            assert link.setpoints_sent == sent and not link.setpoints_enabled
    finally:
        v.close()


def test_tcp_link_waits_for_the_server() -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there now
    with FlightControllerLink(1, f"tcp:127.0.0.1:{port}") as link:
        for _ in range(3):
            link.tick()
        assert not link.tcp_connected and link.link_lost is None


def test_trajectory_steps_on_the_autopilot_clock() -> None:
    with FlightControllerLink(1, ("127.0.0.1", 9), speed_m_s=3.2) as link:
        link.trajectory, link.feed_forward = True, False
        link.local_position = pm.LocalPosition(10_000, 100.0, 50.0, -30.0, 0.0, 0.0, 0.0)
        link.goto(108.0, 50.0, 30.0, duration_s=2.5)
        assert link._segment_point() == pytest.approx((100.0, 50.0, 3.2, 0.0))
        link.local_position = pm.LocalPosition(11_250, 104.0, 50.0, -30.0, 3.2, 0.0, 0.0)
        assert link._segment_point() == pytest.approx((104.0, 50.0, 3.2, 0.0))
        link.local_position = pm.LocalPosition(12_600, 107.9, 50.0, -30.0, 0.1, 0.0, 0.0)
        assert link._segment_point() == pytest.approx((108.0, 50.0, 0.0, 0.0))
        link.goto(108.0, 58.0, 30.0, duration_s=2.5)  # the next step starts at the last waypoint
        assert link._segment_point() == pytest.approx((108.0, 50.0, 0.0, 3.2))
        link.frame_offset_ned = (100.0, 0.0, 0.0)  # the autopilot's origin 100 m north of the area's corner
        link.local_position = pm.LocalPosition(13_850, 8.0, 54.0, -30.0, 0.0, 3.2, 0.0)
        assert link.position_m == pytest.approx((108.0, 54.0, 30.0))
