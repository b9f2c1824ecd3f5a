"""Running uavmec command lines as local processes, the way `uavmec up` starts its children."""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path

from runtime.lifeline import PARENT_ENV
from uavmec.launcher import Child, stop_children, uavmec_command


class Services:
    """Child processes started from `uavmec ...` argument lists, each logging to logs/<name>.log."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.children: dict[str, Child] = {}
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, argv: list[str]) -> Child:
        """argv without the leading `uavmec`."""
        f = open(self.log_dir / f"{name}.log", "wb")  # closed by stop_children
        env = {**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid())}  # ends with the tests
        proc = subprocess.Popen([*uavmec_command(), *argv], stdout=f, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        child = Child(name, argv, proc, f)
        self.children[name] = child
        return child

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def wait(self, names: Iterable[str], timeout_s: float) -> dict[str, int | None]:
        """Wait for these children to exit (or the timeout); their return codes (None: still running)."""
        names = list(names)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(self.children[n].proc.poll() is None for n in names):
            failed = [n for n in names if self.children[n].proc.poll() not in (None, 0)]
            if failed:
                break
            time.sleep(0.1)
        return {n: self.children[n].proc.poll() for n in names}

    def stop(self) -> None:
        stop_children(list(self.children.values()), grace_s=5.0)

    def describe(self, names: Iterable[str]) -> str:
        return "\n".join(f"--- {n} ---\n{self.log(n)[-3000:]}" for n in names)


def service_pid(run_id: str, service: str, uav: int | None = None) -> int | None:
    """The PID of `uavmec <service> ... --run-id <run_id>` (an agent: with `--id <uav>`), from /proc."""
    from uavmec.loadtest import run_pids

    name = service if uav is None else f"{service}{uav}"
    return next((pid for pid, n in run_pids(run_id).items() if n == name), None)


def up_killing(tmp_path: Path, run_id: str, up_args: list[str], kills: list[tuple[int, str, int | None]],
               timeout_s: float = 200, slow_twin_until: str | None = None,
               killed_at: list[int] | None = None) -> tuple[int, str, Path]:
    """`uavmec up` through a router on loopback; for each (slot, service, uav) of `kills`, once the
    twin's clock passes that slot, SIGKILL the service (an agent: uav's), as a crash would; `killed_at`
    gets the twin's newest slot heard just after each signal (a fast lock-step run goes on for a path step
    or two between the slot that triggers a kill and the kill). With
    `slow_twin_until` "service: text", the twin then runs a quarter of the time (SIGSTOP/SIGCONT) until
    that service's log holds that text: a lock-step run without a cloud runs faster than a restarted
    cloud imports torch on a loaded machine, and the race is not what the test is about. Returns up's
    exit code, its stderr and its output folder."""
    import json
    import signal

    import zenoh

    from runtime.bus import Endpoints, free_port

    out, locator = tmp_path / "up", f"tcp/127.0.0.1:{free_port()}"
    services = Services(tmp_path / "logs")
    seen: list[int] = []
    up = None
    try:
        services.start("router", ["router", "--listen", locator])
        with zenoh.open(Endpoints(mode="client", connect=(locator,)).config()) as watcher:
            sub = watcher.declare_subscriber(f"uavmec/{run_id}/twin/slot",
                                             lambda s: seen.append(json.loads(s.payload.to_bytes())["slot"]))
            up = subprocess.Popen([*uavmec_command(), "up", *up_args, "--connect", locator, "--run-id", run_id,
                                   "--out", str(out), "--no-pictures", "--quiet"], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + timeout_s
            for slot, service, uav in sorted(kills, key=lambda k: k[0]):
                while not seen or max(seen) < slot:
                    assert up.poll() is None and time.monotonic() < deadline, up.communicate()[1][-3000:]
                    time.sleep(0.05)
                pid = service_pid(run_id, service, uav)
                assert pid is not None, f"no {service} process of run {run_id}"
                os.kill(pid, signal.SIGKILL)
                if killed_at is not None:
                    killed_at.append(max(seen))
            if slow_twin_until is not None:
                _slow_twin(run_id, out / "logs", slow_twin_until, up, deadline)
            _, err = up.communicate(timeout=timeout_s)
            del sub
    finally:
        if up is not None and up.poll() is None:
            up.kill()
        services.stop()
    return up.returncode, err, out


def _slow_twin(run_id: str, logs: Path, until: str, up: subprocess.Popen[str], deadline: float) -> None:
    import signal

    service, text = until.split(": ", 1)
    twin = service_pid(run_id, "twin")
    assert twin is not None, f"no twin process of run {run_id}"
    log = logs / f"{service}.log"
    try:  # short stops: the twin's Zenoh session still sends its keep-alives (lease 10 s)
        while up.poll() is None and time.monotonic() < deadline and text not in log.read_text(errors="replace"):
            os.kill(twin, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(twin, signal.SIGCONT)
            time.sleep(0.1)
    finally:
        os.kill(twin, signal.SIGCONT)


def books_imbalance(summary: dict[str, int]) -> int:
    """generated - (sensor buffers + edge queues + processed + offloaded): 0 when no bit was lost."""
    return summary["generated_bits"] - (summary["sensor_buffer_bits"] + summary["queue_bits_end"]
                                        + summary["processed_bits"] + summary["offloaded_bits"])
