"""MAVLink over real UDP on 127.0.0.1 with ephemeral ports: twin endpoint, agent link, pymavlink GCS."""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

from agents.mavlink_link import FlightControllerLink, parse_link_address
from core.config import Scenario
from protocol import mavlink as pm  # first: sets MAVLINK20=1 before mavutil picks its dialect
from protocol.mavlink import mavlink2
from twin.flight_controller import FlightControllerBank
from twin.mavlink_endpoint import MavlinkEndpoint, parse_udp_address, serve

REPO = Path(__file__).resolve().parents[2]
KEY = bytes(range(100, 132))


class Fleet:
    """An in-process twin endpoint served in real time by a thread."""

    def __init__(self, count: int, signing_key: bytes | None = None, gcs: tuple[str, int] | None = None) -> None:
        self.bank = FlightControllerBank.from_scenario(Scenario().with_(fleet={"count": count}),
                                                       signing_key=signing_key)
        self.bank.teleport([[100.0 + 50 * i, 100.0] for i in range(count)], 80.0)
        self.endpoint = MavlinkEndpoint(self.bank, base_port=0, gcs=gcs, signing_key=signing_key)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=serve, args=(self.endpoint,), kwargs={"stop": self._stop,
                                                                                    "tick_s": 0.01})
        self._thread.start()

    def address(self, k: int) -> tuple[str, int]:
        return "127.0.0.1", self.endpoint.ports[k]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.endpoint.close()


@pytest.fixture
def fleet() -> Iterator[Fleet]:
    f = Fleet(2)
    yield f
    f.close()


def _gcs() -> mavutil.mavfile:
    """A pymavlink ground station listening on an ephemeral loopback port."""
    if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # mavutil was imported before MAVLINK20 was set
        mavutil.set_dialect(mavutil.current_dialect)
    return mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)


def _gcs_port(gcs: mavutil.mavfile) -> int:
    return int(gcs.port.getsockname()[1])


def test_gcs_sees_every_vehicle_from_the_cli_endpoint() -> None:
    k_count = 3
    gcs = _gcs()
    proc = subprocess.Popen(
        [sys.executable, "-m", "twin.mavlink_endpoint", "--count", str(k_count), "--base-port", "0",
         "--gcs", f"udpout:127.0.0.1:{_gcs_port(gcs)}", "--duration", "30"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 20.0)
        assert ready, "endpoint did not start"
        ports = {int(k): v for k, v in json.loads(proc.stdout.readline())["ports"].items()}
        assert sorted(ports) == [1, 2, 3] and len(set(ports.values())) == 3

        seen: dict[int, pm.Heartbeat] = {}
        deadline = time.monotonic() + 10.0
        while len(seen) < k_count and time.monotonic() < deadline:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.get_srcComponent() == pm.COMP_AUTOPILOT:
                hb = pm.parse_heartbeat(m)
                assert hb is not None
                seen[m.get_srcSystem()] = hb
        assert sorted(seen) == [1, 2, 3]
        assert all(hb.mav_type == mavlink2.MAV_TYPE_QUADROTOR and hb.armed and hb.guided for hb in seen.values())

        # The GCS may command a vehicle through the forwarding socket: an ACK and a moved target come back.
        gcs.write(b"\x00garbage\xfd\x09")  # and garbage must not hurt
        gcs.mav.command_long_send(2, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)
        assert ack is not None and ack.get_srcSystem() == 2 and ack.result == mavlink2.MAV_RESULT_ACCEPTED
        gcs.mav.send(pm.setpoint_local_ned(3, 1, 150.0, 123.0, -90.0))
        deadline = time.monotonic() + 5.0
        echo = None
        while time.monotonic() < deadline:
            m = gcs.recv_match(type="POSITION_TARGET_LOCAL_NED", blocking=True, timeout=0.5)
            if m is not None and m.get_srcSystem() == 3 and abs(m.y - 123.0) < 1e-3:
                echo = pm.parse_setpoint(m)
                break
        assert echo is not None and (echo.north_m, echo.down_m) == pytest.approx((150.0, -90.0))
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
        gcs.close()
    assert proc.returncode == 0, err
    stats = json.loads(err.strip().splitlines()[-1])
    assert stats["bad_packets"] >= 1  # the garbage was counted, not fatal


def test_agent_setpoint_is_echoed_and_flown(fleet: Fleet) -> None:
    with FlightControllerLink(1, fleet.address(1), speed_m_s=3.2) as link:
        assert link.wait_for(lambda lk: lk.position_m is not None and lk.connected(), 5.0)
        assert link.armed and link.guided and link.heartbeat is not None and link.heartbeat.is_autopilot
        assert link.position_m == pytest.approx((100.0, 100.0, 80.0))
        assert fleet.endpoint.peers[1] == ("127.0.0.1", link.local_address[1])
        start = time.monotonic()
        link.goto(108.0, 100.0, 80.0)
        assert link.wait_for(lambda lk: lk.echoed_target is not None and lk.echoed_target.north_m == 108.0, 3.0)
        echo = link.echoed_target
        assert echo is not None
        assert (echo.north_m, echo.east_m, echo.down_m) == (108.0, 100.0, -80.0)
        assert echo.type_mask == pm.TYPE_MASK_POSITION_VELOCITY and echo.frame == pm.FRAME_LOCAL_NED
        assert echo.vn_m_s == pytest.approx(3.2, abs=1e-6) and echo.ve_m_s == pytest.approx(0.0, abs=1e-6)
        # LOCAL_POSITION_NED moves toward the target at 3.2 m/s and arrives after about 2.5 s.
        assert link.wait_for(lambda lk: lk.position_m is not None and lk.position_m[0] > 101.0, 3.0)
        assert link.wait_for(lambda lk: lk.position_m == pytest.approx((108.0, 100.0, 80.0), abs=1e-4), 5.0)
        elapsed = time.monotonic() - start
        assert 2.4 < elapsed < 5.0
        assert link.setpoints_sent >= 8 and fleet.bank[0].setpoint_count >= 8  # re-sent at 4 Hz while flying
        assert link.queue_bits == 0.0 and link.power is not None and link.power.remaining_pct == 100
        # Velocity feed-forward vanishes on arrival; the other vehicle never moved.
        assert link.feed_forward_m_s() == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
        assert fleet.bank[1].position_m == (150.0, 100.0, 80.0)
        link.request_guided_and_arm()
        assert link.wait_for(lambda lk: len(lk.acks) == 2, 3.0)
        assert link.acks == {mavlink2.MAV_CMD_DO_SET_MODE: 0, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: 0}
    assert fleet.endpoint.bad_packets == 0


def test_garbage_never_crashes_either_side(fleet: Fleet) -> None:
    with FlightControllerLink(2, f"udpout:127.0.0.1:{fleet.endpoint.ports[2]}") as link, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
        assert link.wait_for(lambda lk: lk.position_m is not None, 5.0)
        for payload in (b"", b"\xfd", b"\xfe\x05\x00\x01\x01\x00junk", os.urandom(300), b"\xfd" * 40):
            junk.sendto(payload, fleet.address(2))
            junk.sendto(payload, ("127.0.0.1", link.local_address[1]))
        time.sleep(0.2)
        assert link.wait_for(lambda lk: lk.bad_packets >= 3, 2.0)
        assert fleet.endpoint.bad_packets >= 3
        # The garbage sender did not steal the telemetry stream, and both sides still work.
        assert fleet.endpoint.peers[2][1] == link.local_address[1]
        link.goto(150.0, 104.0, 80.0)
        assert link.wait_for(lambda lk: lk.position_m is not None and lk.position_m[1] > 101.0, 3.0)


def test_signed_link() -> None:
    fleet = Fleet(1, signing_key=KEY)
    try:
        with FlightControllerLink(1, fleet.address(1)) as unsigned:
            unsigned.goto(120.0, 100.0, 80.0)
            unsigned.wait_for(lambda lk: False, 0.5)
            assert unsigned.position_m is None  # the vehicle never answered an unauthenticated peer
        fc = fleet.bank[0]
        assert fc.rejected.get("signature", 0) >= 2 and fc.setpoint_count == 0 and 1 not in fleet.endpoint.peers
        with FlightControllerLink(1, fleet.address(1), signing_key=KEY) as signed:
            assert signed.wait_for(lambda lk: lk.position_m is not None, 5.0)
            signed.goto(104.0, 100.0, 80.0)
            assert signed.wait_for(lambda lk: lk.position_m is not None and lk.position_m[0] > 101.0, 3.0)
            assert signed.rejected_signature == 0 and fc.setpoint_count >= 1
    finally:
        fleet.close()


def test_udpin_mode_learns_the_autopilot_address() -> None:
    """An agent listening like PX4's onboard link (the controller sends first) learns where to reply."""
    with FlightControllerLink(1, "udpin:127.0.0.1:0") as link:
        fc = FlightControllerBank.create(1)[0]
        fc.teleport(10.0, 20.0, 30.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot:
            autopilot.bind(("127.0.0.1", 0))
            autopilot.settimeout(2.0)
            assert link.fc_address is None
            autopilot.sendto(fc.telemetry_bytes(0.0, due_only=False), link.local_address)
            assert link.wait_for(lambda lk: lk.fc_address is not None, 2.0)
            assert link.fc_address == autopilot.getsockname() and link.position_m == (10.0, 20.0, 30.0)
            link.goto(12.0, 20.0, 30.0)
            for _ in range(5):  # the link's HEARTBEAT may come first
                data, _addr = autopilot.recvfrom(65535)
                assert fc.receive_bytes(data, 0.1).accepted == 1
                if fc.setpoint_count:
                    break
            assert fc.target_m == (12.0, 20.0, 30.0)


def test_address_parsing() -> None:
    assert parse_udp_address("udpout:10.0.0.2:14550") == ("10.0.0.2", 14550)
    assert parse_link_address("udpin:0.0.0.0:14540").listen_on == ("0.0.0.0", 14540)
    assert parse_link_address("127.0.0.1:14541").send_to == ("127.0.0.1", 14541)
    assert parse_link_address(("h", 1)).send_to == ("h", 1)
    for bad in ("nohost", "udpout:host:", "host:99999"):
        with pytest.raises(ValueError):
            parse_link_address(bad)
        with pytest.raises(ValueError):
            parse_udp_address(bad)
    with pytest.raises(ValueError):
        FlightControllerLink(1, "127.0.0.1:1", setpoint_rate_hz=1.0)
    assert math.isfinite(pm.path_speed_m_s(8.0, 5, 0.5))


def test_vehicle_port_specs_and_free_ports() -> None:
    from twin.mavlink_endpoint import VehiclePorts, free_udp_ports, parse_vehicle_ports

    assert parse_vehicle_ports("udp:127.0.0.1:14540", 3) == VehiclePorts("127.0.0.1", 14540, None)
    assert parse_vehicle_ports("0.0.0.0:0", 3) == VehiclePorts("0.0.0.0", 0, None)
    assert parse_vehicle_ports("udpin:127.0.0.1:5001,5003,5002", 3) == VehiclePorts("127.0.0.1", 0,
                                                                                      {1: 5001, 2: 5003, 3: 5002})
    for bad in ("udp:127.0.0.1:1,2", "udp:127.0.0.1:1,1,2", "udp:127.0.0.1:0,1,2", "127.0.0.1", "udp:h:65534",
                "udp:h:x"):
        with pytest.raises(ValueError):
            parse_vehicle_ports(bad, 3)
    ports = free_udp_ports(4)
    assert len(set(ports)) == 4
    bank = FlightControllerBank.create(4)
    with MavlinkEndpoint(bank, ports=dict(enumerate(ports, start=1))) as ep:
        assert ep.ports == dict(enumerate(ports, start=1))
