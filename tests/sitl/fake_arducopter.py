"""A stand-in for ArduCopter SITL on the command line `uavmec.sitl` gives it (for the plumbing tests that run
without the real binary): the same options (-I, --speedup, --home, --sysid, --base-port, --defaults), TCP
SERIAL0 on base port + 10 * instance, an autopilot clock at --speedup, an "EKF" that refuses to arm for its
first 8 s ("PreArm: Need Position Estimate") and takes an origin only before its 4th second, GUIDED,
NAV_TAKEOFF, position+velocity targets (followed exactly, or off by a steady "wind" of FAKE_ARDUCOPTER_WIND_M
= "north,east" metres), DO_CHANGE_SPEED, NAV_LAND (then disarmed). Every LOCAL_POSITION_NED it sends is also
written to telemetry.csv in its working folder (time_boot_ms, north, east, down as sent: float32), so that
tests can compare what the twin did with what the vehicle reported. FAKE_ARDUCOPTER_MODE_CHANGE = "I:T:MODE":
instance I switches itself to custom mode MODE T s (of its clock) after its first position target (someone
else taking control, or a failsafe's LAND). Stops on SIGTERM. Not a flight model: it
checks messages and timing, not tracking.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import sys
import time

import numpy as np

from protocol import mavlink as pm
from protocol.mavlink import autopilot as ap
from protocol.mavlink import mavlink2

WARM_UP_S, ORIGIN_UNTIL_S = 8.0, 4.0


class Vehicle:
    def __init__(self, sysid: int, home: pm.GeoOrigin, speedup: float) -> None:
        self.mav = pm.new_mavlink(sysid, pm.COMP_AUTOPILOT)
        self.sysid, self.home, self.speedup = sysid, home, speedup
        self.t0 = time.monotonic()
        self.origin: pm.GeoOrigin | None = None
        self.mode, self.armed = 0, False
        self.ne = [0.0, 0.0]  # metres from home
        self.alt = 0.0
        self.climb_to: float | None = None
        self.vel = (0.0, 0.0)
        self.last_t = 0.0
        wind = os.environ.get("FAKE_ARDUCOPTER_WIND_M", "0,0").split(",")
        self.wind = (float(wind[0]), float(wind[1]))
        self.log = open("telemetry.csv", "w")  # for the process's life
        self.mode_change: tuple[float, int] | None = None
        self.first_target_s: float | None = None
        change = os.environ.get("FAKE_ARDUCOPTER_MODE_CHANGE", "").split(":")
        if len(change) == 3 and int(change[0]) == sysid - 1:
            self.mode_change = (float(change[1]), int(change[2]))

    def now(self) -> float:
        return (time.monotonic() - self.t0) * self.speedup

    def step(self) -> None:
        t = self.now()
        dt, self.last_t = t - self.last_t, t
        self.ne[0] += self.vel[0] * dt
        self.ne[1] += self.vel[1] * dt
        if self.climb_to is not None:
            self.alt += max(-5.0 * dt, min(5.0 * dt, self.climb_to - self.alt))
        if self.mode_change is not None and self.first_target_s is not None \
                and t >= self.first_target_s + self.mode_change[0]:
            self.mode, self.vel, self.mode_change = self.mode_change[1], (0.0, 0.0), None
        if self.origin is None and t > ORIGIN_UNTIL_S:
            self.origin = self.home  # the EKF takes its own from GPS

    def local(self) -> tuple[float, float, float]:
        o = self.origin or self.home
        hn, he, hd = pm.geodetic_to_ned(o, self.home.lat_deg, self.home.lon_deg, self.home.alt_m)
        return hn + self.ne[0], he + self.ne[1], hd - self.alt

    def telemetry(self) -> list[pm.MAVLinkMessage]:
        ms = int(self.now() * 1000)
        n, e, d = self.local()
        self.log.write(",".join([str(ms), *(repr(float(np.float32(v))) for v in (n, e, d))]) + "\n")
        self.log.flush()
        return [pm.heartbeat_autopilot(armed=self.armed, guided=self.mode == 4, custom_mode=self.mode,
                                       autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA),
                pm.local_position_ned(ms, n, e, d, self.vel[0], self.vel[1], 0.0)]

    def answer(self, m: pm.MAVLinkMessage) -> list[pm.MAVLinkMessage]:
        t = pm.msg_type(m)
        if t == "SET_GPS_GLOBAL_ORIGIN":
            if self.origin is None:
                self.origin = pm.GeoOrigin(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000)
            return [self.origin_msg()]
        if t == "SET_POSITION_TARGET_LOCAL_NED" and self.armed and self.mode == 4:
            o = self.origin or self.home
            hn, he, hd = pm.geodetic_to_ned(o, self.home.lat_deg, self.home.lon_deg, self.home.alt_m)
            if self.first_target_s is None:
                self.first_target_s = self.now()
            self.ne = [m.x - hn + self.wind[0], m.y - he + self.wind[1]]
            self.climb_to = hd - m.z
            ignore_vel = m.type_mask & 0x38 == 0x38
            self.vel = (0.0, 0.0) if ignore_vel else (m.vx, m.vy)
            return []
        return self.command(m) if t == "COMMAND_LONG" else []

    def command(self, m: pm.MAVLinkMessage) -> list[pm.MAVLinkMessage]:
        c, res, out = int(m.command), mavlink2.MAV_RESULT_ACCEPTED, []
        if c == mavlink2.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            if self.origin is not None:
                out.append(self.origin_msg())
        elif c == mavlink2.MAV_CMD_DO_SET_MODE:
            if self.now() < WARM_UP_S:
                res = mavlink2.MAV_RESULT_FAILED
            else:
                self.mode = int(m.param2)
        elif c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            if self.now() < WARM_UP_S:
                res = mavlink2.MAV_RESULT_FAILED
                out.append(mavlink2.MAVLink_statustext_message(2, b"PreArm: Need Position Estimate"))
            else:
                self.armed = m.param1 == 1
        elif c == mavlink2.MAV_CMD_NAV_TAKEOFF:
            self.climb_to = float(m.param7)
        elif c == mavlink2.MAV_CMD_NAV_LAND:
            self.mode, self.armed, self.alt, self.climb_to, self.vel = ap.COPTER_LAND, False, 0.0, None, (0.0, 0.0)
        return [*out, pm.command_ack(c, res)]

    def origin_msg(self) -> pm.MAVLinkMessage:
        o = self.origin or self.home
        return mavlink2.MAVLink_gps_global_origin_message(round(o.lat_deg * 1e7), round(o.lon_deg * 1e7),
                                                          round(o.alt_m * 1000))


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("-I", "--instance", type=int, default=0)
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--home", required=True)
    p.add_argument("--sysid", type=int, default=1)
    p.add_argument("--base-port", type=int, default=None)
    p.add_argument("--model")
    p.add_argument("--defaults")
    p.add_argument("--sim-address")
    a = p.parse_args()
    lat, lon, alt, _ = (float(v) for v in a.home.split(","))
    v = Vehicle(a.sysid, pm.GeoOrigin(lat, lon, alt), a.speedup)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", a.base_port if a.base_port is not None else 5760 + 10 * a.instance))
    srv.listen(1)
    print(f"fake arducopter {a.instance} on {srv.getsockname()}", flush=True)
    conn, _ = srv.accept()
    v.t0 = time.monotonic()  # the clock from the agent's connection (a real SITL's runs from its start)
    conn.settimeout(0.01)
    rx = ap.StreamDecoder(pm.new_mavlink(255, 0))
    t_next = 0.0
    while True:
        v.step()
        now = time.monotonic()
        if now >= t_next:  # telemetry at 10 Hz of the autopilot's clock
            t_next = now + 0.1 / v.speedup
            conn.sendall(b"".join(pm.encode(v.mav, m) for m in v.telemetry()))
        try:
            data = conn.recv(65536)
        except TimeoutError:
            continue
        if not data:
            return 0
        for m in rx.feed(data).messages:
            out = v.answer(m)
            if out:
                conn.sendall(b"".join(pm.encode(v.mav, r) for r in out))
        if math.isnan(v.alt):
            return 1
    return 0


if __name__ == "__main__":
    try:
        code = main()
    except OSError:  # the agent went away
        code = 0
    if code == 0:
        signal.pause()  # like SITL: keep running until stopped (SIGTERM)
    raise SystemExit(code)
