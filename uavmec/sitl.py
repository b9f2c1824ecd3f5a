"""ArduCopter SITL vehicles for the twin: start one instance per UAV, each in its own working folder, at
the UAV's start position in the area, and stop it by its PID.

The binary is ArduPilot's `build/sitl/bin/arducopter` (ArduCopter for the `sitl` board, built from an
ArduPilot source tree as ArduPilot's documentation describes); `UAVMEC_ARDUCOPTER` names it for the tests. It needs
its default parameters, `Tools/autotest/default_params/copter.parm` in that tree (found beside the binary,
or named by `UAVMEC_ARDUCOPTER_DEFAULTS`).

Instance k (`-I k`) serves MAVLink on TCP 5760 + 10 k (SERIAL0, the agent's link) and 5762 + 10 k
(SERIAL1, a ground station such as MAVProxy), and listens on every address: connect through 127.0.0.1.
Its system id is k + 1 (`--sysid`), like the twin's vehicles.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from protocol import mavlink as pm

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
    extra_params: dict[str, float] = field(default_factory=dict)
    proc: subprocess.Popen[bytes] | None = None
    started_s: float | None = None

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def agent_port(self) -> int:
        return BASE_PORT + PORTS_PER_INSTANCE * self.instance

    @property
    def gcs_port(self) -> int:
        return BASE_PORT + 2 + PORTS_PER_INSTANCE * self.instance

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
