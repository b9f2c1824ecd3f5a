"""A twin that restarts refuses to join its run again (it holds the world and is not checkpointed)."""

from __future__ import annotations

import subprocess

import pytest

from protocol.keys import Keys
from runtime.bus import Bus, Endpoints, free_port
from uavmec.launcher import uavmec_command

pytestmark = pytest.mark.timeout(120)


def test_restarted_twin_refuses_a_run_under_way() -> None:
    hub = f"tcp/127.0.0.1:{free_port()}"
    with Bus(Keys("underway"), Endpoints(mode="peer", listen=(hub,)), "agent-0") as bus:
        bus.announce()  # an agent that joined the run (agents announce only after the run's metadata)
        res = subprocess.run([*uavmec_command(), "twin", "--run-id", "underway", "--connect", hub, "--uavs", "1",
                              "--slots", "5"], capture_output=True, text=True, timeout=90)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "already under way (agent-0 joined it)" in res.stderr and "--run-id" in res.stderr
