"""`uavmec.sitl` without the real binary: a stand-in (fake_arducopter.py) on SITL's command line and ports
checks the instance's options and ports, the bring-up through an EKF warm-up, flying path steps on the
vehicle's clock, landing, stopping by PID, and `up` with K vehicles. The real flights are test_arducopter.py
(`-m sitl`)."""

from __future__ import annotations

import json
import math
import re
import socket
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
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

        # At the waypoint once the trajectory's end reaches the vehicle. Not "by t0 + 3.0 on its clock": the
        # stand-in flies on at the last velocity until the link's next setpoint, and at speedup 8 a 62 ms
        # stall of the link's thread on a loaded machine is 0.5 s of its clock (overshot 1.9 m, 1 run in 14).
        assert link.wait_for(arrived, 5.0), link.position_m
        p = link.position_m
        assert p is not None and math.dist(p[:2], (128.0, 80.0)) < 0.6, p
        assert sup.finish(10.0)
        pid = v.proc.pid if v.proc else None
    assert pid is not None and not v.running()  # stopped by its PID


def _processes_with(*needles: str) -> list[str]:
    """Command lines of this machine's processes that contain any of `needles` (arguments joined by spaces)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if any(n in cmd for n in needles):
            found.append(f"{d.name}: {cmd}")
    return found


def _telemetry(out: Path, k: int) -> np.ndarray:
    """The stand-in k's LOCAL_POSITION_NED as sent: (time_boot_ms, north, east, down) rows."""
    return np.loadtxt(out / "sitl" / str(k) / "telemetry.csv", delimiter=",", ndmin=2)


def _up_with_stand_ins(tmp: Path, k: int, slots: int) -> tuple[dict[str, Any], Path, int, str]:
    from uavmec.engine import RunOptions
    from uavmec.launcher import UpOptions
    from uavmec.sitl import up_with_sitl

    out, base, run_id = tmp / "run", free_base_port(k), f"sitl-{tmp.name[-24:]}".replace(".", "-")
    summary = up_with_sitl(Scenario().with_(fleet={"count": k}),
                           UpOptions(run=RunOptions(slots=slots, policy="random", alloc="lyapunov", learn=False,
                                                    progress=False), out=out, run_id=run_id, pictures=False,
                                     answer_timeout_s=60.0, timeout_s=240.0),
                           fake_binary(tmp), speedup=8, base_port=base)
    return summary, out, base, run_id


def test_up_with_three_sitl_vehicles_the_twin_follows_them(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`up --sitl` with K = 3 stand-ins flying off their targets by a steady 'wind': the twin's UAV positions
    are, slot by slot, positions the vehicles reported (not the kinematic waypoints); books balanced; no
    process left."""
    monkeypatch.setenv("FAKE_ARDUCOPTER_WIND_M", "1.5,-1.0")
    t0 = time.monotonic()
    summary, out, base, run_id = _up_with_stand_ins(tmp_path, 3, 40)
    wall = time.monotonic() - t0
    assert summary["sitl"]["vehicles"] == 3 and summary["sitl"]["exited_early"] == []
    written = json.loads((out / "summary.json").read_text())
    assert written["slots"] == 40 and written["books_balanced"] and written["agent_rejoins"] == 0
    run = np.load(out / "runlog.npz")
    sps = Scenario().fleet.slots_per_step
    for k in range(3):
        log = (out / "logs" / f"agent-{k}.log").read_text()
        assert "flying guided" in log and "landed and disarmed" in log, log[-2000:]
        assert "Need Position Estimate" in log
        sent = _telemetry(out, k)
        rows = []
        for t in range(40):  # the twin's position of UAV k in slot t is one the vehicle sent, in time order
            hit = np.flatnonzero((sent[:, 1] == run["uav_x_m"][t, k]) & (sent[:, 2] == run["uav_y_m"][t, k]))
            assert hit.size, f"UAV {k} slot {t}: twin at {run['uav_x_m'][t, k]}, {run['uav_y_m'][t, k]}, never reported"
            rows.append(int(hit[-1]))
        assert rows == sorted(rows)
        xy = np.column_stack([run["uav_x_m"][:, k], run["uav_y_m"][:, k]])
        moved = [bool(np.any(xy[s:s + sps] != xy[s])) for s in range(0, 40, sps)]
        assert sum(moved) >= len(moved) // 2, moved  # the kinematic model jumps once per path step
        # The step-end error is the distance from the planned waypoint (not from the twin's picture, which
        # follows the vehicle): the wind's 1.80 m, give or take the stand-in's drift on its last setpoint's
        # velocity (4 Hz of wall time is 2 s of its clock at --speedup 8).
        m = re.search(r"'fc_step_error_p50_mm': (\d+)", log)
        assert m is not None and 1500 <= int(m.group(1)) <= 3500, log[-2000:]
    twin_log = (out / "logs" / "twin.log").read_text()
    assert "has not reported" not in twin_log and "'vehicles_wait_s'" in twin_log
    left = _processes_with(run_id, f"--base-port {base}", f"--base-port {base + 10}", f"--base-port {base + 20}")
    assert not left, left
    print(f"up --sitl with 3 stand-in vehicles, 40 slots: {wall:.1f} s wall")


def test_a_vehicle_taken_over_holds_and_the_run_goes_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Vehicle 1 leaves GUIDED by itself (a ground station taking control, a failsafe's LAND): its agent
    stops, logs why once and leaves like a crashed agent; its UAV holds and covers nothing; the run ends with
    the books balanced."""
    monkeypatch.setenv("FAKE_ARDUCOPTER_MODE_CHANGE", "1:5:9")  # LAND 5 s into its flight (10 slots)
    _, out, base, run_id = _up_with_stand_ins(tmp_path, 2, 60)
    written = json.loads((out / "summary.json").read_text())
    assert written["slots"] == 60 and written["books_balanced"]
    log = (out / "logs" / "agent-1.log").read_text()
    assert log.count("leaves the run like a crashed agent") == 1 and "mode" in log, log[-2000:]
    twin_log = (out / "logs" / "twin.log").read_text()
    assert twin_log.count("agent 1 is gone") == 1, twin_log[-2000:]
    run = np.load(out / "runlog.npz")
    x, y, bits = run["uav_x_m"], run["uav_y_m"], run["collected_bits"]
    assert (x[-30:, 1] == x[-1, 1]).all() and (y[-30:, 1] == y[-1, 1]).all()  # held where it was last seen
    assert bits[-30:, 1].sum() == 0 and bits[:, 0].sum() > 0 and len(set(x[-30:, 0])) > 1  # the other flies on
    assert not _processes_with(run_id, f"--base-port {base}", f"--base-port {base + 10}")


@pytest.mark.parametrize(("argv", "says"), [
    (["up", "--sitl", "/nonexistent/arducopter"], "--sitl /nonexistent/arducopter: no such executable"),
    (["up", "--sitl", "ARDUCOPTER", "--sitl-speedup", "0"], "--sitl-speedup must be > 0"),
    (["up", "--sitl", "ARDUCOPTER", "--gcs", "udpout:127.0.0.1:14550"], "attach the ground station to SITL"),
    (["twin", "--fleet-from-autopilots", "--gcs", "udpout:127.0.0.1:14550"], "drop --mavlink and --gcs"),
])
def test_bad_sitl_arguments_are_one_line(tmp_path: Path, argv: list[str], says: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from uavmec.cli import main

    argv = [str(fake_binary(tmp_path)) if a == "ARDUCOPTER" else a for a in argv]
    assert main([*argv, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not (tmp_path / "run").exists()
