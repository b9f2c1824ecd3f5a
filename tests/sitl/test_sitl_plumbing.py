"""`uavmec.sitl` without the real binary: a stand-in (fake_arducopter.py) on SITL's command line and ports
checks the instance's options and ports, the bring-up through an EKF warm-up, flying path steps on the
vehicle's clock, landing, stopping by PID, and `up` with K vehicles. The real flights are test_arducopter.py
(`-m sitl`)."""

from __future__ import annotations

import json
import math
import socket
import sys
import time
from pathlib import Path

import pytest

from agents.autopilot import AutopilotSupervisor, BringUpOptions
from agents.mavlink_link import FlightControllerLink
from core.config import Scenario
from protocol import mavlink as pm
from uavmec.sitl import SitlVehicle, home_of, start_positions_of

FAKE = Path(__file__).with_name("fake_arducopter.py")


def fake_binary(tmp: Path) -> Path:
    exe = tmp / "arducopter"
    exe.write_text(f'#!/bin/sh\nexec "{sys.executable}" "{FAKE}" "$@"\n')
    exe.chmod(0o755)
    return exe


def free_base_port(n: int) -> int:
    """A base port with base + 10 k free for k < n (loopback)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = int(s.getsockname()[1])
        if base + 10 * n > 65535:
            continue
        ok = True
        for k in range(n):
            with socket.socket() as t:
                try:
                    t.bind(("127.0.0.1", base + 10 * k))
                except OSError:
                    ok = False
        if ok:
            return base
    pytest.skip("no free loopback ports")


def test_command_line_and_ports(tmp_path: Path) -> None:
    v = SitlVehicle(Path("/opt/ardupilot/build/sitl/bin/arducopter"), 2, "22.3,114.2,0.00,0", tmp_path, speedup=8)
    cmd = v.command()
    assert cmd[:3] == ["/opt/ardupilot/build/sitl/bin/arducopter", "--model", "+"]
    assert ["-I", "2"] == cmd[cmd.index("-I"):cmd.index("-I") + 2] and "--sim-address=127.0.0.1" in cmd
    assert cmd[cmd.index("--sysid") + 1] == "3" and cmd[cmd.index("--speedup") + 1] == "8"
    assert v.agent_address == "tcp:127.0.0.1:5780" and v.gcs_port == 5782 and "--base-port" not in cmd
    v2 = SitlVehicle(v.binary, 1, v.home, tmp_path, base_port=6000)
    assert v2.agent_port == 6010 and v2.command()[-2:] == ["--base-port", "6010"]
    with pytest.raises(FileNotFoundError, match="no ArduCopter SITL binary"):
        v.start()


def test_homes_are_the_twins_start_positions() -> None:
    scn = Scenario().with_(fleet={"count": 3})
    origin = pm.GeoOrigin.from_area(scn.area)
    xy = start_positions_of(scn)
    for x, y in xy:
        lat, lon, alt, hdg = (float(s) for s in home_of(origin, float(x), float(y)).split(","))
        n, e, d = pm.geodetic_to_ned(origin, lat, lon, alt)
        assert math.hypot(n - x, e - y) < 0.01 and d == 0 and hdg == 0


def test_bring_up_and_fly_a_sitl_instance(tmp_path: Path) -> None:
    base = free_base_port(1)
    origin = pm.GeoOrigin(22.3364, 114.2655, 0.0)
    lines: list[str] = []
    v = SitlVehicle(fake_binary(tmp_path), 0, home_of(origin, 120.0, 80.0), tmp_path / "v0", speedup=8,
                    base_port=base)
    with v, FlightControllerLink(1, v.agent_address, speed_m_s=3.2) as link:
        sup = AutopilotSupervisor(link, origin, lambda: 30.0, BringUpOptions(retry_s=0.2),
                                  on_line=lines.append).attach()
        link.start(0.005)
        assert sup.wait_flying(30.0), (lines, v.log_tail())
        assert sum("Need Position Estimate" in ln for ln in lines) == 1
        assert any("EKF origin at the area's georeference" in ln for ln in lines)
        assert (sup.bringup.warm_up_s() or 0) > 0.5  # 8 s of the autopilot's clock at speedup 8
        # at its takeoff altitude (the bring-up calls it flying a little below it, as ArduCopter does)
        link.wait_for(lambda lk: lk.position_m is not None and math.dist(lk.position_m, (120.0, 80.0, 30.0)) < 1.0,
                      5.0)
        pos = link.position_m
        assert pos is not None and math.dist(pos, (120.0, 80.0, 30.0)) < 1.0, pos
        t0 = link.autopilot_time_s() or 0.0
        link.goto(128.0, 80.0, 30.0, duration_s=2.5)
        assert link.wait_for(lambda lk: (lk.autopilot_time_s() or 0) >= t0 + 2.5, 5.0)

        def arrived(lk: FlightControllerLink) -> bool:
            q = lk.position_m
            return q is not None and math.dist(q[:2], (128.0, 80.0)) < 0.6

        # Arrived at the step's end, give or take one telemetry period of the stand-in on a loaded machine
        # (a run at load 15 read it 0.008 m short at exactly t0 + 2.5 s).
        assert link.wait_for(lambda lk: arrived(lk) or (lk.autopilot_time_s() or 0) >= t0 + 3.0, 5.0)
        p = link.position_m
        assert p is not None and math.dist(p[:2], (128.0, 80.0)) < 0.6, p
        assert sup.finish(10.0)
        pid = v.proc.pid if v.proc else None
    assert pid is not None and not v.running()  # stopped by its PID


def test_up_with_three_sitl_vehicles(tmp_path: Path) -> None:
    from uavmec.engine import RunOptions
    from uavmec.launcher import UpOptions
    from uavmec.sitl import up_with_sitl

    scn = Scenario().with_(fleet={"count": 3})
    out = tmp_path / "run"
    t0 = time.monotonic()
    summary = up_with_sitl(scn, UpOptions(run=RunOptions(slots=40, policy="random", alloc="lyapunov", learn=False,
                                                         progress=False), out=out, pictures=False,
                                          answer_timeout_s=60.0, timeout_s=240.0),
                           fake_binary(tmp_path), speedup=8, base_port=free_base_port(3))
    wall = time.monotonic() - t0
    assert summary["sitl"]["vehicles"] == 3 and summary["sitl"]["exited_early"] == []
    written = json.loads((out / "summary.json").read_text())
    assert written["slots"] == 40 and written["books_balanced"] and written["agent_rejoins"] == 0
    for k in range(3):
        log = (out / "logs" / f"agent-{k}.log").read_text()
        assert "flying guided" in log and "landed and disarmed" in log, log[-2000:]
        assert "Need Position Estimate" in log
    print(f"up with 3 stand-in SITL vehicles, 40 slots: {wall:.1f} s wall")
