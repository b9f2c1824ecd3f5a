"""ArduCopter SITL vehicles for the twin: start one instance per UAV, each in its own working folder, at
the UAV's start position in the area, and stop it by its PID.

The binary is ArduPilot's `build/sitl/bin/arducopter` (ArduCopter for the `sitl` board, built from an
ArduPilot source tree as ArduPilot's documentation describes); `UAVMEC_ARDUCOPTER` names it for the tests. It needs
its default parameters, `Tools/autotest/default_params/copter.parm` in that tree (found beside the binary,
or named by `UAVMEC_ARDUCOPTER_DEFAULTS`).

Instance k (`-I k`) serves MAVLink on TCP 5760 + 10 k (SERIAL0, the agent's link) and 5762 + 10 k
(SERIAL1, a ground station such as MAVProxy), and listens on every address: connect through 127.0.0.1.
Its system id is k + 1 (`--sysid`), like the twin's vehicles.

`uavmec up --sitl ARDUCOPTER` is `uavmec up` with one SITL vehicle per UAV (`up_with_sitl`), the twin
following the vehicles (twin.fleet).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from core.arrays import FloatArray
from core.config import Scenario
from core.kinematics import start_positions
from core.streams import Stream, rng
from protocol import mavlink as pm

if TYPE_CHECKING:
    from uavmec.launcher import UpOptions

log = logging.getLogger("uavmec.sitl")

AGILE_PARAMS: dict[str, float] = {"WPNAV_ACCEL": 1000.0, "PSC_JERK_XY": 20.0, "ANGLE_MAX": 4500.0}
"""ArduCopter tuning for the twin's paths (a new heading every 8 m / 2.5 s, reversals included): 10 m/s^2
horizontal acceleration, jerk 20 m/s^3, 45 degree lean. With the defaults (2.5 m/s^2, 30 degrees) one
vehicle's step-end error was p95 10.7 m at SITL --speedup 4; with these, 1.6 m (README)."""
ENV_BINARY = "UAVMEC_ARDUCOPTER"
ENV_DEFAULTS = "UAVMEC_ARDUCOPTER_DEFAULTS"
BASE_PORT = 5760
PORTS_PER_INSTANCE = 10


def default_params(binary: Path) -> Path | None:
    """copter.parm of the tree the binary was built in (build/sitl/bin/arducopter -> Tools/autotest/...)."""
    env = os.environ.get(ENV_DEFAULTS)
    if env:
        return Path(env)
    for up in binary.resolve().parents:
        cand = up / "Tools" / "autotest" / "default_params" / "copter.parm"
        if cand.is_file():
            return cand
    return None


def home_of(origin: pm.GeoOrigin, x_m: float, y_m: float, heading_deg: float = 0.0) -> str:
    """SITL's --home "lat,lon,alt,heading" for area position (x north, y east) on the area's ground."""
    lat, lon, alt = pm.ned_to_geodetic(origin, x_m, y_m, 0.0)
    return f"{lat:.8f},{lon:.8f},{alt:.2f},{heading_deg:.0f}"


@dataclass
class SitlVehicle:
    """One ArduCopter SITL process (instance `instance`, system id instance + 1)."""

    binary: Path
    instance: int
    home: str
    workdir: Path
    speedup: float = 4.0
    defaults: Path | None = None
    extra_params: dict[str, float] = field(default_factory=lambda: dict(AGILE_PARAMS))
    base_port: int = BASE_PORT
    """SITL's --base-port: instance k's SERIAL0 is base_port + 10 k."""
    proc: subprocess.Popen[bytes] | None = None
    started_s: float | None = None

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def agent_port(self) -> int:
        return self.base_port + PORTS_PER_INSTANCE * self.instance

    @property
    def gcs_port(self) -> int:
        return self.base_port + 2 + PORTS_PER_INSTANCE * self.instance

    @property
    def agent_address(self) -> str:
        return f"tcp:127.0.0.1:{self.agent_port}"

    def command(self) -> list[str]:
        defaults = self.defaults or default_params(self.binary)
        files = [str(defaults)] if defaults is not None else []
        if self.extra_params:
            extra = self.workdir / "uavmec.parm"
            extra.write_text("".join(f"{k} {v}\n" for k, v in self.extra_params.items()))
            files.append(str(extra))
        cmd = [str(self.binary), "--model", "+", "--speedup", f"{self.speedup:g}", "--sim-address=127.0.0.1",
               "-I", str(self.instance), "--home", self.home, "--sysid", str(self.sysid)]
        if files:
            cmd += ["--defaults", ",".join(files)]
        if self.base_port != BASE_PORT:  # SITL takes it as it is (no shift by -I): give this instance's
            cmd += ["--base-port", str(self.agent_port)]
        return cmd

    def start(self) -> SitlVehicle:
        if not self.binary.is_file() or not os.access(self.binary, os.X_OK):
            raise FileNotFoundError(f"no ArduCopter SITL binary at {self.binary}")
        self.workdir.mkdir(parents=True, exist_ok=True)
        log = (self.workdir / "arducopter.log").open("wb")
        self.proc = subprocess.Popen(self.command(), cwd=self.workdir, stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)
        log.close()
        self.started_s = time.monotonic()
        return self

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Stop this instance by its PID (SIGTERM, then SIGKILL); its exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout_s)
        return p.returncode

    def log_tail(self, lines: int = 20) -> str:
        path = self.workdir / "arducopter.log"
        if not path.is_file():
            return ""
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])

    def __enter__(self) -> SitlVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_positions_of(scn: Scenario) -> FloatArray:
    """The UAVs' start positions exactly as the twin draws them (its world's first state)."""
    return start_positions(scn.fleet.count, scn.area, rng(scn.seed, Stream.STARTS))


@dataclass
class SitlFleet:
    """K SITL vehicles, vehicle k at UAV k's start position, each in OUT/sitl/k (stopped by PID)."""

    binary: Path
    scn: Scenario
    out: Path
    speedup: float = 4.0
    base_port: int = BASE_PORT
    vehicles: list[SitlVehicle] = field(default_factory=list)

    def start(self) -> SitlFleet:
        origin = pm.GeoOrigin.from_area(self.scn.area)
        try:
            for k, (x, y) in enumerate(start_positions_of(self.scn)):
                v = SitlVehicle(self.binary, k, home_of(origin, float(x), float(y)), self.out / "sitl" / str(k),
                                speedup=self.speedup, base_port=self.base_port)
                self.vehicles.append(v.start())
        except BaseException:
            self.stop()
            raise
        return self

    def agent_args(self) -> tuple[tuple[str, ...], ...]:
        """Agent k's `--fc`: its vehicle's SERIAL0 (TCP, brought up by the agent)."""
        return tuple(("--fc", v.agent_address) for v in self.vehicles)

    def gcs_ports(self) -> list[int]:
        return [v.gcs_port for v in self.vehicles]

    def stop(self) -> dict[int, int | None]:
        return {v.instance: v.stop() for v in self.vehicles}

    def __enter__(self) -> SitlFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def check_sitl(binary: Path, speedup: float, gcs: str | None = None) -> None:
    """`up --sitl`'s arguments, before anything starts: one line saying what to fix."""
    if not speedup > 0:
        raise ValueError(f"--sitl-speedup must be > 0, not {speedup:g}")
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise FileNotFoundError(f"--sitl {binary}: no such executable (ArduPilot's build/sitl/bin/arducopter)")
    if gcs is not None:
        raise ValueError("--gcs streams the twin's simulated vehicles; with --sitl attach the ground station to SITL "
                         "vehicle k's own TCP port 5762 + 10 k (the console lists them)")


def up_with_sitl(scn: Scenario, opts: UpOptions, binary: Path, speedup: float = 4.0,
                 base_port: int = BASE_PORT) -> dict[str, Any]:
    """`uavmec up --sitl`: K ArduCopter SITL vehicles instead of the twin's simulated flight controllers.
    Agent k flies SITL instance k (brought up by the agent: EKF origin, guided, arm, takeoff, path speed;
    lands at the end) and relays its position every slot; the twin places UAV k there
    (`--fleet-from-autopilots`), so coverage, channels and the books follow the flight. Lock-step runs
    wait for each vehicle's clock. Every vehicle is stopped by its PID at the end, also on errors and
    SIGTERM."""
    from uavmec.launcher import preflight, sigterm_interrupts, up

    check_sitl(binary, speedup, opts.gcs)
    opts = replace(opts, mavlink=False, extra_args={**opts.extra_args, "twin": (
        *opts.extra_args.get("twin", ()), "--fleet-from-autopilots")})
    preflight(scn, opts)
    t0 = time.monotonic()
    with sigterm_interrupts(), SitlFleet(binary, scn, opts.out, speedup, base_port) as fleet:
        log.info("SITL: %d vehicles at --speedup %g; ground stations can attach to TCP %s", len(fleet.vehicles),
                 speedup, ", ".join(str(p) for p in fleet.gcs_ports()))
        summary = up(scn, replace(opts, agent_args=fleet.agent_args()))
        exited = [v.instance for v in fleet.vehicles if not v.running()]
    summary["sitl"] = {"vehicles": len(fleet.vehicles), "speedup": speedup, "binary": str(binary),
                       "pids": [v.proc.pid for v in fleet.vehicles if v.proc is not None],
                       "exited_early": exited, "wall_s": round(time.monotonic() - t0, 1)}
    return summary
