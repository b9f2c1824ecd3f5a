"""An agent killed mid-run (real time): the run goes on, `uavmec up` restarts the agent, it rejoins
with the latest weights and its queue (the twin hands it back), and no bit is lost."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from servicerun import Services

from uavmec.bus import Endpoints, free_port
from uavmec.launcher import uavmec_command
from uavmec.runlog import RunLog

pytestmark = pytest.mark.timeout(240)


def _agent_pid(run_id: str, k: int) -> int | None:
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            words = [w.decode() for w in (p / "cmdline").read_bytes().split(b"\0") if w]
        except OSError:
            continue
        if "agent" in words and run_id in words and words[words.index("--id") + 1] == str(k):
            return int(p.name)
    return None


def test_killed_agent_restarts_and_no_bit_is_lost(tmp_path: Path) -> None:
    run_id, out, slots, kill_at = "crash", tmp_path / "up", 160, 40
    locator = f"tcp/127.0.0.1:{free_port()}"
    services = Services(tmp_path / "logs")
    seen: list[int] = []
    try:
        services.start("router", ["router", "--listen", locator])
        with zenoh.open(Endpoints(mode="client", connect=(locator,)).config()) as watcher:
            sub = watcher.declare_subscriber(f"uavmec/{run_id}/twin/slot",
                                             lambda s: seen.append(json.loads(s.payload.to_bytes())["slot"]))
            up = subprocess.Popen([*uavmec_command(), "up", "--uavs", "2", "--slots", str(slots), "--realtime",
                                   "--speed", "4", "--connect", locator, "--run-id", run_id, "--out", str(out),
                                   "--no-pictures", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True)
            deadline = time.monotonic() + 150
            while not seen or max(seen) < kill_at:
                assert up.poll() is None and time.monotonic() < deadline, up.communicate()[1][-3000:]
                time.sleep(0.05)
            pid = _agent_pid(run_id, 1)
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            _, err = up.communicate(timeout=200)
            del sub
    finally:
        if "up" in locals() and up.poll() is None:
            up.kill()
        services.stop()
    assert up.returncode == 0, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["agent_rejoins"] == 1, s
    assert "agent-1 exited with code -9: restarting it (1)" in err, err[-2000:]
    # the accounting identity over the whole run, the crashed UAV's queue included
    imbalance = s["generated_bits"] - (s["sensor_buffer_bits"] + s["queue_bits_end"] + s["processed_bits"]
                                       + s["offloaded_bits"])
    assert imbalance == 0 and s["books_balanced"], imbalance
    twin = (out / "logs" / "twin.log").read_text()
    assert "agent 1 (re)joins at slot" in twin, twin[-2000:]
    assert s["restored_bits"] > 0, s  # the queue the killed agent held, handed to its successor
    log = RunLog.load_npz(out / "runlog.npz")
    assert log.slots == slots and (log.collected_bits[-40:, 1] > 0).any()  # agent 1 collects again
    assert np.isfinite(log.urgency).all()
