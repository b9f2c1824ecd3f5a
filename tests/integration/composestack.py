"""A real Docker engine, the offline base image and compose stacks of docker-compose.yml, for test_compose.py.

The engine is the one running (`docker info` answers); where none runs, as root, scripts/docker/install.sh
installs what is missing from the package registries and `dockerd` is started in the background, and
stopped again by its PID at the end. `UAVMEC_SKIP_DOCKER=1` opts out (the tests that need an engine skip);
otherwise, where no engine can be had, they fail and say why.

A stack runs as its own compose project (`-p`), with its own run id, router port and ground-station port,
beside whatever else the engine runs. The host side of a run is an `Observer`: a Zenoh client through
the router's published port that assembles the live summary the way `uavmec up` does, and a UDP ground
station that hears every vehicle's MAVLink.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = REPO / "scripts" / "docker"
OPT_OUT = "UAVMEC_SKIP_DOCKER"
"""=1: skip the tests that need a Docker engine instead of failing where none can be had."""
BASE_TAG = "python:3.11-slim"
BASE_LABEL = "uavmec.base"


class EngineUnavailable(RuntimeError):
    """No Docker engine answers, and none can be installed or started here."""


def _run(argv: Sequence[str], *, timeout: float, env: Mapping[str, str] | None = None,
         check: bool = False) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout,
                          env=dict(env) if env is not None else None, check=False)
    if check and proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def docker(*args: str, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess[str]:
    return _run(["docker", *args], timeout=timeout, check=check)


def _answers() -> bool:
    if shutil.which("docker") is None:
        return False
    try:
        return _run(["docker", "info", "--format", "{{.ServerVersion}}"], timeout=30).returncode == 0
    except subprocess.TimeoutExpired:
        return False


def _has_compose() -> bool:
    return shutil.which("docker") is not None and _run(["docker", "compose", "version"], timeout=30).returncode == 0


@dataclass
class Engine:
    """The Docker engine the tests use; `proc` is the dockerd this module started (None: one already ran)."""

    proc: subprocess.Popen[bytes] | None
    log: Path
    timings: dict[str, float] = field(default_factory=dict)

    @classmethod
    def obtain(cls, workdir: Path) -> Engine:
        log = workdir / "dockerd.log"
        timings: dict[str, float] = {}
        if _answers() and _has_compose():
            return cls(None, log, timings)
        if os.geteuid() != 0:
            raise EngineUnavailable(
                "no Docker engine answers (`docker info`) and this user is not root, so none can be installed or "
                f"started here; run the tests as root, start an engine, or set {OPT_OUT}=1 to skip them")
        t0 = time.monotonic()
        proc = _run(["bash", str(SCRIPTS / "install.sh")], timeout=900)
        timings["install_s"] = time.monotonic() - t0
        if proc.returncode != 0:
            raise EngineUnavailable(f"scripts/docker/install.sh failed ({proc.returncode}):\n"
                                    f"{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
        if _answers():
            return cls(None, log, timings)
        t0 = time.monotonic()
        with open(log, "wb") as out:
            dockerd = subprocess.Popen(["dockerd"], stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        engine = cls(dockerd, log, timings)
        deadline = time.monotonic() + 90
        while not _answers():
            if dockerd.poll() is not None or time.monotonic() > deadline:
                engine.stop()
                raise EngineUnavailable(f"dockerd did not come up (exit {dockerd.poll()}):\n{engine.log_tail()}")
            time.sleep(0.2)
        timings["engine_start_s"] = time.monotonic() - t0
        return engine

    def log_tail(self, n: int = 3000) -> str:
        return self.log.read_text(errors="replace")[-n:] if self.log.exists() else ""

    def stop(self) -> None:
        """Stop the dockerd this module started (SIGTERM, then SIGKILL), by its PID; it stops its containerd."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=30)


def build_base() -> tuple[float, str] | None:
    """The offline base image (scripts/docker/base-image.sh) unless `python:3.11-slim` is a registry's
    image already here (no uavmec.base label): the seconds it took and what it said, or None (kept)."""
    got = docker("image", "inspect", BASE_TAG, "--format", "{{json .Config.Labels}}", check=False)
    if got.returncode == 0 and BASE_LABEL not in (json.loads(got.stdout) or {}):
        return None  # a registry's python:3.11-slim: the Dockerfile takes torch from the PyTorch index
    t0 = time.monotonic()
    proc = _run(["bash", str(SCRIPTS / "base-image.sh")], timeout=900, check=True)
    return time.monotonic() - t0, proc.stdout


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 0))
        port: int = s.getsockname()[1]
        return port


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        port: int = s.getsockname()[1]
        return port


@dataclass
class Container:
    service: str
    id: str
    status: str
    exit_code: int
    restarts: int
    pid: int


class Stack:
    """One compose project of docker-compose.yml (plus override files), with its own run id and ports."""

    def __init__(self, workdir: Path, *, uavs: int = 3, slots: int = 200, env: Mapping[str, str] | None = None,
                 overrides: Sequence[Path] = (), name: str = "") -> None:
        tag = uuid.uuid4().hex[:6]
        self.project = f"uavmec-test-{name}-{tag}" if name else f"uavmec-test-{tag}"
        self.run_id = f"compose-{tag}"
        self.router_port = free_tcp_port()
        self.gcs_port = free_udp_port()
        self.uavs, self.slots = uavs, slots
        self.workdir = workdir
        self.files = [REPO / "docker-compose.yml", *overrides]
        self.env = {"UAVMEC_RUN_ID": self.run_id, "UAVMEC_UAVS": str(uavs), "UAVMEC_SLOTS": str(slots),
                    "UAVMEC_ROUTER_PORT": str(self.router_port),
                    "UAVMEC_GCS": f"host.docker.internal:{self.gcs_port}", **(env or {})}

    def compose(self, *args: str, timeout: float = 300, check: bool = True) -> subprocess.CompletedProcess[str]:
        argv = ["docker", "compose", "-p", self.project, "--project-directory", str(REPO)]
        for f in self.files:
            argv += ["-f", str(f)]
        return _run([*argv, *args], timeout=timeout, env={**os.environ, **self.env}, check=check)

    def services(self) -> list[str]:
        """The services `up` starts (no profile)."""
        return self.compose("config", "--services", timeout=60).stdout.split()

    def containers(self) -> dict[str, Container]:
        ids = self.compose("ps", "-a", "-q", timeout=60).stdout.split()
        if not ids:
            return {}
        out = {}
        for c in json.loads(docker("inspect", *ids, timeout=60).stdout):
            name = c["Config"]["Labels"]["com.docker.compose.service"]
            st = c["State"]
            out[name] = Container(name, c["Id"], st["Status"], int(st["ExitCode"]), int(c["RestartCount"]),
                                  int(st["Pid"]))
        return out

    def wait_exited(self, names: Sequence[str], timeout_s: float, on_wait: Any = None) -> dict[str, Container]:
        """Until every named container has exited for good (not restarting)."""
        deadline = time.monotonic() + timeout_s
        while True:
            cs = self.containers()
            if all(n in cs and cs[n].status == "exited" for n in names):
                return cs
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.project}: not exited after {timeout_s:.0f} s: "
                                   f"{ {n: c.status for n, c in cs.items()} }\n{self.logs()[-6000:]}")
            if on_wait is not None:
                on_wait(cs)
            time.sleep(0.5)

    def logs(self, *services: str) -> str:
        return self.compose("logs", "--no-color", "--no-log-prefix" if len(services) == 1 else "--timestamps",
                            *services, timeout=120, check=False).stdout

    def copy_out(self, container: Container, path: str, dest: Path) -> Path:
        docker("cp", f"{container.id}:{path}", str(dest), timeout=120)
        return dest

    def down(self) -> None:
        self.compose("down", "-v", "--remove-orphans", "-t", "5", timeout=180, check=False)


class RssSampler:
    """Peak resident memory (VmHWM) per service container, its processes summed, sampled from the host."""

    def __init__(self, stack: Stack, period_s: float = 1.0) -> None:
        self.stack, self.period_s = stack, period_s
        self.peak_kib: Counter[str] = Counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=30)

    def _loop(self) -> None:
        tick = 0
        ids: list[str] = []
        while not self._stop.is_set():
            with contextlib.suppress(Exception):
                if tick % 5 == 0:  # containers appear as the stack starts; a restart keeps its id
                    ids = self.stack.compose("ps", "-a", "-q", timeout=60).stdout.split()
                for c in json.loads(docker("inspect", *ids, timeout=60).stdout) if ids else []:
                    pid = int(c["State"]["Pid"])
                    if pid > 0:
                        name = c["Config"]["Labels"]["com.docker.compose.service"]
                        self.peak_kib[name] = max(self.peak_kib[name], _tree_hwm_kib(pid))
            tick += 1
            self._stop.wait(self.period_s)

    def table(self) -> str:
        return "\n".join(f"  {n:<10} {kib / 1024:7.1f} MiB" for n, kib in sorted(self.peak_kib.items()))


def _tree_hwm_kib(pid: int) -> int:
    total = 0
    todo = [pid]
    while todo:
        p = todo.pop()
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    total += int(line.split()[1])
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
    return total


class GroundStation:
    """A UDP ground station on the host: the vehicles (system ids) whose autopilot HEARTBEAT and
    GLOBAL_POSITION_INT it heard, as QGroundControl or MAVProxy on UDP 14550 would."""

    def __init__(self, port: int) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("0.0.0.0", port))
        self.sock.settimeout(0.2)
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True
        self.heard: Counter[tuple[int, str]] = Counter()
        self.datagrams = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            self.datagrams += 1
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_srcComponent() == 1:  # the autopilot (the agents' companion computers are 191)
                    self.heard[(msg.get_srcSystem(), msg.get_type())] += 1

    def vehicles(self, kind: str) -> set[int]:
        return {k for (k, t), n in self.heard.items() if t == kind and n > 0}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()


class Observer:
    """The run from the host, through the router's published port, as `uavmec up` watches its own: the
    run's messages filed into a RunAssembler, then the live summary.json (`summary()`). Announced as
    `observer`: the twin (`--wait-for observer`) starts the run once it listens."""

    def __init__(self, stack: Stack, timeout_s: float = 240) -> None:
        from protocol.keys import Keys, Topic, agent_service, health_topic
        from runtime.bus import Bus, Endpoints
        from runtime.mailbox import Mailbox
        from runtime.service import fetch_meta
        from uavmec.monitor import RunAssembler

        keys = Keys(stack.run_id)
        self.bus = Bus(keys, Endpoints(mode="client", connect=(f"tcp/127.0.0.1:{stack.router_port}",)), "observer")
        self.meta = fetch_meta(self.bus, timeout_s)  # the twin serves it while it waits for the services
        k = self.meta.uavs
        users = ["twin", "cloud", "recorder", *(agent_service(i) for i in range(k))]
        self.mail = Mailbox(self.bus, {Topic.WORLD_SLOT: "slot", Topic.TELEMETRY: "slot", Topic.DONE: None,
                                       Topic.URGENCY_MAP: None, **{health_topic(s): None for s in users}}, k)
        self.asm = RunAssembler(stack.slots, k)

        def on_message(topic: str, msg: Any) -> None:
            self.asm.on_message(topic, msg)
            self.mail.box[topic].clear()

        self.mail.on_message = on_message
        for key in (keys.world_slot, keys.uav("*", "telemetry"), keys.done, keys.urgency_map, keys.health_all):
            self.bus.subscribe(key)
        self.t0 = time.perf_counter()
        self.bus.announce()

    @property
    def slot(self) -> int:
        return int(self.asm.last_slot)

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.mail.pump(min(0.1, max(0.0, end - time.monotonic())))

    def complete(self) -> bool:
        """Every slot's clock and the twin's books arrived (the telemetry of a slot whose agent was down
        never comes; the services' last messages come before they exit: wait for that, pumping)."""
        return bool(self.asm.complete(every_telemetry=False))

    def summary(self) -> dict[str, Any]:
        from uavmec.report import summary_meta
        from uavmec.runlog import summarize

        lg, books = self.asm.result()
        out = summarize(lg, books, summary_meta(self.meta), time.perf_counter() - self.t0)
        out.update(self.asm.service_figures())
        return out

    def close(self) -> None:
        self.bus.close()


@contextlib.contextmanager
def watching(stack: Stack) -> Iterator[tuple[Observer, GroundStation]]:
    gcs = GroundStation(stack.gcs_port)
    obs: Observer | None = None
    try:
        obs = Observer(stack)
        yield obs, gcs
    finally:
        if obs is not None:
            obs.close()
        gcs.close()
