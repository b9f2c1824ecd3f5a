"""MAVLink in the loop of a real `uavmec up`: twin, cloud and agents as processes, Zenoh, UDP on loopback.

* a pymavlink ground station (`up --gcs`) sees a HEARTBEAT from every vehicle 1..K (and its companion
  computer) and a POSITION_TARGET_LOCAL_NED per vehicle and slot that is the waypoint of the action the
  agent chose (timeseries.csv), at the altitude of the region under it; the run equals `uavmec sim`;
* the real MAVProxy, headless, is the ground station and forwards the fleet to a port the test reads;
* with a signing key, the signed run still equals `uavmec sim`, and unsigned, wrongly signed,
  non-finite, out-of-area, wrongly addressed and garbage datagrams sent to a vehicle are rejected and
  counted by reason while the run goes on.
"""

from __future__ import annotations

import ast
import csv
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agents.service import terrain_of
from core.config import load_scenario
from core.kinematics import waypoints
from core.terrain import altitude_at
from protocol import mavlink as pm  # first: sets MAVLINK20=1 before mavutil picks its dialect
from protocol.mavlink import mavlink2
from twin.mavlink_endpoint import free_udp_ports
from uavmec.launcher import uavmec_command

REPO = Path(__file__).resolve().parents[2]
SLOT_MS = 500


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}


def _up_argv(out: Path, uavs: int, slots: int, *extra: str) -> list[str]:
    return [*uavmec_command(), "up", "--uavs", str(uavs), "--slots", str(slots), "--out", str(out), "--no-pictures",
            "--quiet", "--answer-timeout", "60", *extra]


def _sim(out: Path, uavs: int, slots: int, *extra: str) -> None:
    from uavmec.cli import main  # in this process: its imports are paid already

    assert main(["sim", "--uavs", str(uavs), "--slots", str(slots), "--out", str(out), "--no-pictures", "--quiet",
                 *extra]) == 0


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "timeseries.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _same_run(a: Path, b: Path) -> None:
    assert (a / "timeseries.csv").read_text() == (b / "timeseries.csv").read_text()


class Listener:
    """A pymavlink ground station on a loopback UDP port: files what it hears in a thread."""

    def __init__(self, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.port = int(self.sock.getsockname()[1])
        self.mav = pm.new_mavlink(pm.GCS_SYSTEM_ID, 0)
        self.heartbeats: dict[tuple[int, int], pm.Heartbeat] = {}
        self.targets: dict[int, dict[int, pm.Setpoint]] = {}
        self.globals: dict[int, pm.GlobalPosition] = {}
        self.named: dict[int, dict[str, float]] = {}
        self.bad = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            dec = pm.decode(self.mav, data)
            self.bad += dec.bad
            for m in dec.messages:
                self._take(m)

    def _take(self, m: pm.MAVLinkMessage) -> None:
        src = pm.source(m)
        t = pm.msg_type(m)
        if t == "HEARTBEAT":
            hb = pm.parse_heartbeat(m)
            assert hb is not None
            self.heartbeats[src] = hb
        elif t == "POSITION_TARGET_LOCAL_NED":
            sp = pm.parse_setpoint(m)
            assert sp is not None
            self.targets.setdefault(src[0], {})[sp.time_boot_ms] = sp
        elif t == "GLOBAL_POSITION_INT":
            gp = pm.parse_global_position(m)
            assert gp is not None
            self.globals[src[0]] = gp
        elif t == "NAMED_VALUE_FLOAT":
            nv = pm.parse_named_value(m)
            assert nv is not None
            self.named.setdefault(src[0], {})[nv.name] = nv.value

    def autopilots(self) -> set[int]:
        return {s for (s, c), hb in self.heartbeats.items() if c == pm.COMP_AUTOPILOT and hb.is_autopilot}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


@pytest.fixture
def listener() -> Iterator[Listener]:
    gcs = Listener()
    yield gcs
    gcs.close()


def test_ground_station_sees_every_vehicle_and_the_chosen_actions(tmp_path: Path, listener: Listener) -> None:
    k, slots = 3, 60
    up, sim = tmp_path / "up", tmp_path / "sim"
    planner = ("--policy", "learned")  # the default planner: its actions are what the setpoints fly
    subprocess.run(_up_argv(up, k, slots, *planner, "--gcs", f"udpout:127.0.0.1:{listener.port}"), check=True,
                   cwd=REPO, env=_env(), timeout=240, capture_output=True)
    _sim(sim, k, slots, *planner)
    time.sleep(0.3)  # the last datagrams
    _same_run(sim, up)  # MAVLink in the loop changes nothing (lock-step)

    # Every vehicle's autopilot (quadrotor, guided, armed) and its companion computer, the agent.
    assert listener.autopilots() == {1, 2, 3}
    for s in (1, 2, 3):
        hb = listener.heartbeats[(s, pm.COMP_AUTOPILOT)]
        assert hb.mav_type == mavlink2.MAV_TYPE_QUADROTOR and hb.armed and hb.guided
        assert listener.heartbeats[(s, pm.COMP_COMPANION)].mav_type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    assert listener.bad == 0

    # Slot by slot: the echoed target of vehicle i + 1 during slot t (stamped with the slot's end) is the
    # waypoint of the action agent i chose for the slot's path step, at the altitude of its region.
    scn = load_scenario(up / "scenario.toml")
    terrain = terrain_of(scn)
    rows = _rows(up)
    assert len(rows) == slots
    for i in range(k):
        echo = listener.targets[i + 1]
        start = echo[0]  # the first telemetry (t = 0): the start position
        prev = np.array([start.north_m, start.east_m])
        for t, row in enumerate(rows):
            sp = echo[(t + 1) * SLOT_MS]
            xy = np.array([float(row[f"x{i}_m"]), float(row[f"y{i}_m"])])
            assert (sp.north_m, sp.east_m) == pytest.approx(tuple(xy), abs=1e-3), (i, t)
            assert -sp.down_m == pytest.approx(float(altitude_at(terrain, xy[None])[0]), abs=1e-3)
            assert sp.type_mask == pm.TYPE_MASK_POSITION_VELOCITY and sp.frame == pm.FRAME_LOCAL_NED
            if t % scn.fleet.slots_per_step == 0:  # a new path step: the action moved the target from prev
                action = np.array([int(row[f"action{i}"])])
                want = waypoints(prev[None], action, scn.fleet.step_m, scn.area)[0]
                assert (sp.north_m, sp.east_m) == pytest.approx(tuple(want), abs=2e-3), (i, t)
                prev = np.array([sp.north_m, sp.east_m])
    # Georeferenced positions and the queue length arrive too.
    origin = pm.GeoOrigin.from_area(scn.area)
    lat_max = pm.ned_to_geodetic(origin, scn.area.width_m, scn.area.height_m, 0.0)[:2]
    for s in (1, 2, 3):
        gp = listener.globals[s]
        assert origin.lat_deg <= gp.lat_deg <= lat_max[0] and origin.lon_deg <= gp.lon_deg <= lat_max[1]
        assert pm.NAME_QUEUE_BITS in listener.named[s]
    twin_log = (up / "logs" / "twin.log").read_text()
    counters = _mavlink_counters(twin_log)
    steps = math.ceil(slots / scn.fleet.slots_per_step)
    assert counters["mavlink_setpoints"] >= k * steps and counters["mavlink_late_setpoints"] == 0
    assert counters["mavlink_off_target"] == 0


def _mavlink_counters(twin_log: str) -> dict[str, int]:
    """The twin's final MAVLink counters (its last `MAVLink: {...}` log line)."""
    lines = re.findall(r"MAVLink: (\{'mavlink_.*\})", twin_log)
    assert lines, twin_log
    out: dict[str, int] = ast.literal_eval(lines[-1])
    return out


def _udp_bound(port: int) -> bool:
    """Whether some process has bound loopback UDP `port` (from /proc/net/udp, without touching it)."""
    want = f":{port:04X}"
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        if line.split()[1].endswith(want):
            return True
    return False


@pytest.mark.skipif(shutil.which("mavproxy.py") is None, reason="MAVProxy is not installed (pip install --no-deps "
                    "mavproxy pyserial lxml fastcrc)")
def test_mavproxy_headless_forwards_the_fleet(tmp_path: Path, listener: Listener) -> None:
    (master,) = free_udp_ports(1)
    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy is not None
    proxy = subprocess.Popen([mavproxy, f"--master=udpin:127.0.0.1:{master}",
                              f"--out=udpout:127.0.0.1:{listener.port}", "--non-interactive", "--no-state"],
                             cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, env=_env())
    try:
        deadline = time.monotonic() + 30
        while not _udp_bound(master):
            assert proxy.poll() is None and time.monotonic() < deadline, "MAVProxy did not start"
            time.sleep(0.1)
        subprocess.run(_up_argv(tmp_path / "up", 2, 20, "--policy", "random", "--gcs", f"udpout:127.0.0.1:{master}"),
                       check=True, cwd=REPO, env=_env(), timeout=240, capture_output=True)
        deadline = time.monotonic() + 5
        while (listener.autopilots() != {1, 2} or len(listener.globals) < 2) and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        proxy.send_signal(signal.SIGTERM)
        try:
            text, _ = proxy.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proxy.kill()
            text, _ = proxy.communicate()
    assert listener.autopilots() == {1, 2}, text
    scn = load_scenario(tmp_path / "up" / "scenario.toml")
    origin = pm.GeoOrigin.from_area(scn.area)
    for s in (1, 2):
        gp = listener.globals[s]
        north, east, _down = pm.geodetic_to_ned(origin, gp.lat_deg, gp.lon_deg, gp.alt_amsl_m)
        assert 0.0 - 0.05 <= north <= scn.area.width_m + 0.05 and -0.05 <= east <= scn.area.height_m + 0.05
        assert gp.relative_alt_m > 10.0
        assert listener.targets[s]
    assert b"Traceback" not in text


def _wait_for_ports(log: Path, proc: subprocess.Popen[Any], timeout_s: float) -> dict[int, int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if log.exists():
            m = re.search(r"MAVLink: vehicles (\{[^}]*\})", log.read_text())
            if m:
                ports: dict[int, int] = ast.literal_eval(m.group(1))
                return ports
        assert proc.poll() is None, "uavmec up ended before its twin listened"
        time.sleep(0.02)
    raise AssertionError("the twin never logged its vehicle ports")


def test_signed_run_agrees_and_bad_setpoints_are_rejected_and_counted(tmp_path: Path) -> None:
    k, slots = 2, 40
    key_file = tmp_path / "mavlink.key"
    key = pm.generate_key_file(key_file)
    up, sim = tmp_path / "up", tmp_path / "sim"
    proc = subprocess.Popen(_up_argv(up, k, slots, "--mavlink-key", str(key_file)), cwd=REPO, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        ports = _wait_for_ports(up / "logs" / "twin.log", proc, 120)
        assert sorted(ports) == [1, 2]
        # Sent now, before the agents have joined: the twin takes them on its first poll of the run.
        good = pm.new_mavlink(pm.GCS_SYSTEM_ID, 190)
        pm.enable_signing(good, key, link_id=9)
        wrong = pm.new_mavlink(pm.GCS_SYSTEM_ID, 190)
        pm.enable_signing(wrong, bytes(32), link_id=9)
        plain = pm.new_mavlink(pm.GCS_SYSTEM_ID, 190)
        bad = [
            pm.encode(plain, pm.setpoint_local_ned(1, 1, 10.0, 10.0, -80.0)),  # unsigned
            pm.encode(wrong, pm.setpoint_local_ned(1, 1, 10.0, 10.0, -80.0)),  # signed with another key
            pm.encode(good, pm.setpoint_local_ned(1, 1, math.nan, 10.0, -80.0)),  # non-finite
            pm.encode(good, pm.setpoint_local_ned(1, 1, 5000.0, 10.0, -80.0)),  # out of the area
            pm.encode(good, pm.setpoint_local_ned(2, 1, 10.0, 10.0, -80.0)),  # for vehicle 2, on vehicle 1's port
            b"\xfd\x09garbage",
        ]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for data in bad:
                tx.sendto(data, ("127.0.0.1", ports[1]))
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out.decode(errors="replace")
    _sim(sim, k, slots)
    _same_run(sim, up)  # signed MAVLink in the loop: still the same run

    c = _mavlink_counters((up / "logs" / "twin.log").read_text())
    assert c["mavlink_rejected_signature"] == 2
    assert c["mavlink_rejected_non_finite"] == 1 and c["mavlink_rejected_out_of_area"] == 1
    assert c["mavlink_ignored_other_target"] >= 1 and c["mavlink_bad_packets"] >= 1
    steps = math.ceil(slots / 5)
    assert c["mavlink_setpoints"] >= k * steps  # every agent's signed setpoints were taken
    assert c["mavlink_late_setpoints"] == 0 and c["mavlink_off_target"] == 0
    # The refusals reach the twin's Health (rejected) and so the run summary.
    refused = json.loads((up / "summary.json").read_text())["rejected_inputs"]["twin"]
    assert refused["mavlink_signature"] == 2 and refused["mavlink_non_finite"] == 1
    assert refused["mavlink_out_of_area"] == 1 and refused["mavlink_other_target"] >= 1
    for i in range(k):
        agent_log = (up / "logs" / f"agent-{i}.log").read_text()
        m = re.search(r"MAVLink: (\{'fallbacks'.*\})", agent_log)
        assert m, agent_log
        a = ast.literal_eval(m.group(1))
        assert a["mavlink_messages_in"] > 0 and a["mavlink_rejected_signature"] == 0  # signed telemetry verified
        assert a["fc_position_off"] == 0


def test_twin_flight_step_over_udp() -> None:
    """The twin's side alone, in-process over real UDP: one agent on MAVLink, one without, one gone."""
    from agents.mavlink_link import FlightControllerLink
    from core.config import Scenario
    from twin.mavlink_bridge import TwinMavlink, TwinMavlinkOptions

    scn = Scenario().with_(fleet={"count": 3})
    start = np.array([[100.0, 100.0], [200.0, 100.0], [300.0, 100.0]])
    alt = np.array([80.0, 80.0, 80.0])
    twin = TwinMavlink(scn, TwinMavlinkOptions(listen="udp:127.0.0.1:0", setpoint_wait_s=0.3), start, alt)
    try:
        with FlightControllerLink(1, ("127.0.0.1", twin.ports[1]), speed_m_s=3.2) as link:
            link.tick()  # HEARTBEAT: agent 0 flies by MAVLink
            twin.tick(0.0)
            assert twin.on_mavlink(0) and not twin.on_mavlink(1)
            target = start + np.array([[8.0, 0.0], [0.0, 8.0], [8.0, 8.0]])
            link.goto(108.0, 100.0, 80.0)
            assert twin.fly_step([0, 1], target, alt, wait=True) == []
            assert twin.bank[0].target_m == pytest.approx((108.0, 100.0, 80.0))
            assert twin.bank[1].target_m == pytest.approx((200.0, 108.0, 80.0))  # flown by the twin itself
            assert twin.bank[2].target_m == pytest.approx((300.0, 100.0, 80.0))  # its agent is gone: holds
            for t in range(1, 6):
                twin.slot_done(0.5 * t, 1.0)
            assert twin.bank.positions_m()[:2] == pytest.approx(np.array([[108.0, 100.0, 80.0], [200.0, 108.0, 80.0]]))
            assert link.wait_for(lambda lk: lk.position_m is not None and abs(lk.position_m[0] - 108.0) < 1e-4, 2.0)

            # A bad setpoint after the good one: rejected, counted, the vehicle holds; the step's wait
            # then runs out (counted late and off target) until the agent's next setpoint.
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                spoof = pm.new_mavlink(1, pm.COMP_COMPANION)
                link.goto(116.0, 100.0, 80.0)
                twin.poll()
                tx.sendto(pm.encode(spoof, pm.setpoint_local_ned(1, 1, math.inf, 100.0, -80.0)),
                          ("127.0.0.1", twin.ports[1]))
                tx.sendto(pm.encode(spoof, pm.setpoint_local_ned(3, 1, 50.0, 50.0, -80.0)),
                          ("127.0.0.1", twin.ports[1]))
                target2 = target + np.array([[8.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
                assert twin.fly_step([0, 1], target2, alt, wait=True) == [0]
            assert twin.bank[0].target_m == pytest.approx((108.0, 100.0, 80.0))  # held where it was
            assert twin.refused() == {"mavlink_non_finite": 1, "mavlink_other_target": 1}
            c = twin.counters()
            assert c["mavlink_late_setpoints"] == 1 and c["mavlink_off_target"] == 1
            assert c["mavlink_rejected_non_finite"] == 1 and c["mavlink_setpoints"] == 2
            time.sleep(link.setpoint_period_s)
            link.tick()  # the 4 Hz re-send repairs it
            assert twin.await_targets([0], target2, alt, timeout_s=2.0) == []
    finally:
        twin.close()
