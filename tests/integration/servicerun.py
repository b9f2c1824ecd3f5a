"""Running uavmec command lines as local processes, the way `uavmec up` starts its children."""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path

from uavmec.launcher import Child, _die_with_parent, stop_children, uavmec_command


class Services:
    """Child processes started from `uavmec ...` argument lists, each logging to logs/<name>.log."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.children: dict[str, Child] = {}
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, argv: list[str]) -> Child:
        """argv without the leading `uavmec`."""
        f = open(self.log_dir / f"{name}.log", "wb")  # closed by stop_children
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen([*uavmec_command(), *argv], stdout=f, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, preexec_fn=_die_with_parent)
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
