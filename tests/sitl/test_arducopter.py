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
import time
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


def test_three_vehicles_fly_a_200_slot_run(tmp_path: Path) -> None:
    """K = 3 SITL vehicles through `up` (python -m uavmec.sitl), lock-step on their clocks: books balanced,
    every vehicle flying then landed, no failsafe, each agent's step-end error p95 <= 3 m."""
    import json
    import re

    from uavmec.engine import RunOptions
    from uavmec.launcher import UpOptions
    from uavmec.sitl import up_with_sitl

    binary = _binary()
    speedup = float(os.environ.get("UAVMEC_SITL_SPEEDUP", "4"))
    out = tmp_path / "run"
    t0 = time.monotonic()
    up_with_sitl(Scenario().with_(fleet={"count": 3}),
                 UpOptions(run=RunOptions(slots=200, policy="random", learn=False, progress=False), out=out,
                           pictures=False, timeout_s=900.0), binary, speedup)
    summary = json.loads((out / "summary.json").read_text())
    print(f"\nK = 3 SITL at --speedup {speedup:g}: 200 slots in {time.monotonic() - t0:.0f} s wall")
    assert summary["slots"] == 200 and summary["books_balanced"] and summary["agent_rejoins"] == 0
    for k in range(3):
        log = (out / "logs" / f"agent-{k}.log").read_text()
        assert "landed and disarmed" in log and "leaves the run" not in log, log[-3000:]
        m = re.search(r"'fc_step_error_p50_mm': (\d+), 'fc_step_error_p95_mm': (\d+)", log)
        assert m is not None, log[-3000:]
        p50, p95 = int(m.group(1)) / 1000, int(m.group(2)) / 1000
        print(f"agent {k}: step-end error median {p50:.2f} m, p95 {p95:.2f} m")
        assert p95 <= P95_TARGET_M
