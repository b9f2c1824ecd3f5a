"""A real ArduCopter SITL flown by the agent's link and bring-up (opt-in: `pytest -m sitl`).

UAVMEC_ARDUCOPTER names the SITL binary (ArduPilot's build/sitl/bin/arducopter); asked for without it,
these tests fail with a message saying so (they never pass silently). UAVMEC_SITL_SPEEDUP sets SITL's
--speedup (default 4). The vehicle starts at an area position, the bring-up sets its EKF origin to the
area's corner, arms it in GUIDED, takes it to its region's altitude and sets the path speed; then 20
path steps (8 m each, 2.5 s of the autopilot's clock) are flown as the agents fly them, and each step's
end position is compared with its planned waypoint. Prints the error distribution and the warm-up.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from agents.autopilot import AutopilotSupervisor, BringUpOptions, Phase
from agents.mavlink_link import FlightControllerLink
from agents.service import terrain_of
from core.config import Scenario
from core.kinematics import action_vectors, clip_to_area
from core.terrain import altitude_at
from protocol import mavlink as pm
from uavmec.sitl import AGILE_PARAMS, ENV_BINARY, SitlVehicle, default_params, home_of

pytestmark = pytest.mark.sitl

STEPS = 20
P95_TARGET_M = 3.0


def _binary() -> Path:
    path = os.environ.get(ENV_BINARY)
    if not path:
        pytest.fail(f"-m sitl needs {ENV_BINARY}=/path/to/ardupilot/build/sitl/bin/arducopter (ArduCopter SITL, "
                    "built from an ArduPilot source tree as ArduPilot's documentation describes)", pytrace=False)
    p = Path(path)
    if not p.is_file() or not os.access(p, os.X_OK):
        pytest.fail(f"{ENV_BINARY}={path} is not an executable file", pytrace=False)
    if default_params(p) is None:
        pytest.fail(f"no copter.parm found beside {p}: set UAVMEC_ARDUCOPTER_DEFAULTS to "
                    "Tools/autotest/default_params/copter.parm of its ArduPilot tree", pytrace=False)
    return p


def _boot_s(link: FlightControllerLink) -> float | None:
    lp = link.local_position
    return None if lp is None else lp.time_boot_ms / 1000.0


def _wait_autopilot_s(link: FlightControllerLink, until_s: float, wall_limit_s: float) -> bool:
    """Wait until the autopilot's own clock (time_boot_ms) reaches `until_s`."""
    deadline = time.monotonic() + wall_limit_s
    while time.monotonic() < deadline:
        t = _boot_s(link)
        if t is not None and t >= until_s:
            return True
        time.sleep(0.005)
    return False


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q))


def test_one_vehicle_armed_and_flown_through_20_path_steps(tmp_path: Path) -> None:
    binary = _binary()
    speedup = float(os.environ.get("UAVMEC_SITL_SPEEDUP", "4"))
    scn = Scenario()
    terrain = terrain_of(scn)
    origin = pm.GeoOrigin.from_area(scn.area)
    # start in the lowest region, 40 m inside the area
    start = np.array([200.0, 150.0])
    for x in np.arange(40.0, scn.area.width_m - 40.0, 20.0):
        for y in np.arange(40.0, scn.area.height_m - 40.0, 20.0):
            if altitude_at(terrain, np.array([[x, y]]))[0] < altitude_at(terrain, start[None])[0]:
                start = np.array([x, y])
    alt = float(altitude_at(terrain, start[None])[0])
    speed = pm.path_speed_m_s(scn.fleet.step_m, scn.fleet.slots_per_step, scn.slot_s)
    step_s = scn.fleet.slots_per_step * scn.slot_s
    lines: list[str] = []
    params = {**AGILE_PARAMS, **{k: float(v) for k, v in (kv.split("=") for kv in
                                                         os.environ.get("UAVMEC_SITL_PARAMS", "").split(",") if kv)}}
    vehicle = SitlVehicle(binary, 0, home_of(origin, float(start[0]), float(start[1])), tmp_path / "sitl0",
                          speedup=speedup, extra_params=params)
    t_up = time.monotonic()
    rate = float(os.environ.get("UAVMEC_SITL_SETPOINT_HZ", "4"))
    with vehicle, FlightControllerLink(vehicle.sysid, vehicle.agent_address, speed_m_s=speed,
                                       setpoint_rate_hz=rate) as link:
        sup = AutopilotSupervisor(link, origin, lambda: float(altitude_at(terrain, start[None])[0]),
                                  BringUpOptions(arm_timeout_s=240.0 / min(speedup, 4.0) + 30.0,
                                                 speed_factor=float(os.environ.get("UAVMEC_SITL_SPEED_FACTOR", "2.5"))),
                                  on_line=lambda ln: lines.append(f"{time.monotonic() - t_up:6.1f} s  {ln}")).attach()
        link.start(0.01)
        flying = sup.wait_flying()
        print("\n".join(["", "bring-up:", *lines]))
        assert vehicle.running(), f"SITL exited:\n{vehicle.log_tail()}"
        assert flying, f"not flying: {sup.bringup.reason}\n{vehicle.log_tail()}"
        b = sup.bringup
        t_flying = time.monotonic() - t_up
        boot = _boot_s(link) or 0.0
        pos = link.position_m
        assert pos is not None
        here = np.array(pos[:2])
        assert math.dist(here, start) < 2.0, f"the vehicle is at {pos}, started at {start}: frames differ"
        rng = np.random.default_rng(7)
        psi = action_vectors(scn.fleet.step_m)
        planned = here.copy()
        errors_xy, errors_3d, path = [], [], []
        for _step in range(STEPS):
            a = int(rng.integers(0, 8))
            planned = clip_to_area(planned + psi[a], scn.area)
            target_alt = float(altitude_at(terrain, planned[None])[0])
            t0 = _boot_s(link) or 0.0
            link.goto(float(planned[0]), float(planned[1]), target_alt, duration_s=step_s)
            assert _wait_autopilot_s(link, t0 + step_s, wall_limit_s=10 * step_s), "autopilot clock stopped"
            p = link.position_m
            assert p is not None
            errors_xy.append(math.dist(p[:2], planned))
            errors_3d.append(math.dist(p, (planned[0], planned[1], target_alt)))
            path.append((planned[0], planned[1], p[0], p[1], p[2]))
            assert b.phase is Phase.FLYING, f"stopped flying: {b.reason}"
        t_steps = time.monotonic() - t_up - t_flying
        landed = sup.finish()
        ex, e3 = np.array(errors_xy), np.array(errors_3d)
        real = (_boot_s(link) or boot) - boot
        print(f"SITL --speedup {speedup:g}, altitude {alt:.1f} m, path speed {speed:.2f} m/s, {STEPS} path steps, "
              f"params {params}, speed limit x{b.opt.speed_factor:g}")
        print(f"warm-up: first heartbeat -> armed in guided {b.warm_up_s():.1f} s wall, up -> flying "
              f"{t_flying:.1f} s wall (autopilot clock at {boot:.1f} s); 20 steps took {t_steps:.1f} s wall")
        print(f"waypoint error (horizontal) m: min {ex.min():.2f} median {_pct(ex, 50):.2f} p95 {_pct(ex, 95):.2f} "
              f"max {ex.max():.2f}")
        print(f"waypoint error (3-D) m: median {_pct(e3, 50):.2f} p95 {_pct(e3, 95):.2f} max {e3.max():.2f}")
        print(f"landed and disarmed: {landed} ({sup.bringup.reason or 'ok'}); autopilot seconds in the "
              f"test {real:.0f}")
        assert landed, sup.bringup.reason
        assert _pct(ex, 95) <= P95_TARGET_M, f"p95 {_pct(ex, 95):.2f} m > {P95_TARGET_M} m: {path}"
    assert not vehicle.running()


class GroundStation:
    """MAVProxy, headless, attached to SITL instance 0's SERIAL1 (TCP 5762) once it listens; its telemetry log
    says what a ground station saw. Stopped by its PID."""

    def __init__(self, folder: Path, port: int = 5762) -> None:
        self.folder, self.port = folder, port
        self.proc: subprocess.Popen[bytes] | None = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._attach, daemon=True)

    def _attach(self) -> None:
        exe = shutil.which("mavproxy.py")
        assert exe is not None
        while not self.stop.is_set():
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    break
            time.sleep(0.2)
        else:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen([exe, f"--master=tcp:127.0.0.1:{self.port}", "--non-interactive",
                                      "--logfile", str(self.folder / "gcs.tlog")], cwd=self.folder,
                                     stdin=subprocess.DEVNULL, stdout=(self.folder / "mavproxy.log").open("wb"),
                                     stderr=subprocess.STDOUT)

    def __enter__(self) -> GroundStation:
        if shutil.which("mavproxy.py") is None:
            pytest.fail("-m sitl attaches MAVProxy as a ground station: pip install --no-deps mavproxy pyserial "
                        "lxml fastcrc", pytrace=False)
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(10)
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)

    def saw(self) -> tuple[int, int]:
        """(HEARTBEATs of vehicle 1 armed in GUIDED, GLOBAL_POSITION_INTs of vehicle 1) in its log."""
        from pymavlink import mavutil

        log = self.folder / "gcs.tlog"
        if not log.is_file():
            return 0, 0
        m = mavutil.mavlink_connection(str(log))
        guided = positions = 0
        while (msg := m.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"])) is not None:
            if msg.get_srcSystem() != 1:
                continue
            if msg.get_type() == "HEARTBEAT":
                guided += msg.custom_mode == 4 and bool(msg.base_mode & 128)
            else:
                positions += 1
        return guided, positions


def _log_time(line: str) -> float:
    """The wall time (Unix seconds) of a service log line ("2026-12-16 21:44:01,123 name LEVEL ...")."""
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()


def _first(log: str, needle: str) -> str:
    line = next((ln for ln in log.splitlines() if needle in ln), None)
    assert line is not None, f"no {needle!r} in:\n{log[-3000:]}"
    return line


def test_three_vehicles_fly_a_200_slot_run(tmp_path: Path) -> None:
    """K = 3 SITL vehicles through `up --sitl` (the twin follows them), lock-step on their clocks: books
    balanced, every vehicle flying then landed, no failsafe or held vehicle, each agent's step-end error
    p95 <= 3 m, MAVProxy attached as a ground station; prints the error distribution and the time from `up`
    to the first slot with its EKF warm-up."""
    import json
    import re

    from uavmec.engine import RunOptions
    from uavmec.launcher import UpOptions
    from uavmec.sitl import up_with_sitl

    binary = _binary()
    speedup = float(os.environ.get("UAVMEC_SITL_SPEEDUP", "4"))
    out = tmp_path / "run"
    t0 = time.time()
    with GroundStation(tmp_path / "gcs") as gcs:
        result = up_with_sitl(Scenario().with_(fleet={"count": 3}),
                              UpOptions(run=RunOptions(slots=200, policy="random", learn=False, progress=False),
                                        out=out, run_id=f"sitl-{os.getpid()}", pictures=False, timeout_s=900.0),
                              binary, speedup)
    wall = time.time() - t0
    summary = json.loads((out / "summary.json").read_text())
    twin = (out / "logs" / "twin.log").read_text()
    first_slot_s = _log_time(_first(twin, "first slot:")) - t0
    print(f"\nK = 3 SITL at --speedup {speedup:g}: 200 slots in {wall:.0f} s wall; up -> first slot "
          f"{first_slot_s:.1f} s")
    assert summary["slots"] == 200 and summary["books_balanced"] and summary["agent_rejoins"] == 0
    assert result["sitl"]["exited_early"] == [] and "has not reported" not in twin and "is gone" not in twin
    all_p95 = []
    for k in range(3):
        log = (out / "logs" / f"agent-{k}.log").read_text()
        assert "landed and disarmed" in log and "leaves the run" not in log, log[-3000:]
        assert "failsafe" not in log.lower(), log[-3000:]
        hb, armed = _log_time(_first(log, "autopilot, mode")), _log_time(_first(log, "armed in guided after"))
        flying = _log_time(_first(log, "flying guided at"))
        m = re.search(r"'fc_step_errors': (\d+), 'fc_step_error_p50_mm': (\d+), 'fc_step_error_p95_mm': (\d+), "
                      r"'fc_step_error_max_mm': (\d+)", log)
        assert m is not None, log[-3000:]
        n, p50, p95, mx = int(m.group(1)), int(m.group(2)) / 1000, int(m.group(3)) / 1000, int(m.group(4)) / 1000
        all_p95.append(p95)
        print(f"agent {k}: up -> first heartbeat {hb - t0:.1f} s, EKF warm-up (heartbeat -> armed in guided) "
              f"{armed - hb:.1f} s, takeoff {flying - armed:.1f} s; step-end error over {n} steps: median {p50:.2f} m, "
              f"p95 {p95:.2f} m, max {mx:.2f} m")
    guided, positions = gcs.saw()
    print(f"MAVProxy on instance 0's SERIAL1: {guided} heartbeats armed in GUIDED, {positions} GLOBAL_POSITION_INT")
    assert guided > 0 and positions > 0
    assert max(all_p95) <= P95_TARGET_M
