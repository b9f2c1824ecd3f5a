"""The secure profile: authentication and access control on a real Zenoh router."""

from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh

from protocol.keys import Topic
from runtime.bus import free_port
from uavmec.launcher import uavmec_command
from uavmec.router import router_config
from uavmec.secure import write_profile

pytestmark = pytest.mark.timeout(240)


def _client(locator: str, extra: dict) -> zenoh.Session:
    conf = {"mode": "client", "connect": {"endpoints": [locator]}, "scouting": {"multicast": {"enabled": False}},
            **extra}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def test_only_the_owner_may_publish(tmp_path: Path) -> None:
    prof = write_profile(tmp_path / "secure", uavs=2)
    assert oct((tmp_path / "secure" / "credentials.txt").stat().st_mode & 0o777) == "0o600"
    locator = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(router_config([locator], json.loads(prof.router_config.read_text())))
    got: list[tuple[str, bytes]] = []
    sentinel = threading.Event()

    def on_sample(s: zenoh.Sample) -> None:
        got.append((str(s.key_expr), s.payload.to_bytes()))
        if s.payload.to_bytes() == b"last":
            sentinel.set()

    try:
        observer = _client(locator, prof.client_extra("observer"))
        sub = observer.declare_subscriber("uavmec/r/**", on_sample)
        agent1 = _client(locator, prof.client_extra("agent-1"))
        cloud = _client(locator, prof.client_extra("cloud"))
        twin = _client(locator, prof.client_extra("twin"))
        # A just-opened client's puts are not always routed at once: once, at load 5, all three of agent-1's
        # allowed puts below were lost, which would also pass its forbidden ones for the wrong reason. So each
        # session first repeats a probe on a key it may publish until the observer hears it.
        for s, key in ((agent1, "uav/1/telemetry"), (cloud, "cloud/policy"), (twin, "twin/slot")):
            until = time.monotonic() + 10.0
            while not any(k == f"uavmec/r/{key}" and v == b"probe" for k, v in got):
                assert time.monotonic() < until, f"the observer never heard {key}'s probe"
                s.put(f"uavmec/r/{key}", b"probe")
                time.sleep(0.05)
        # forbidden: another UAV's keys, the cloud's keys, the twin's per-UAV keys
        for key in ("uav/0/action", "uav/0/telemetry", "uav/0/planner-experience", Topic.ALLOC, Topic.WEIGHTS,
                    "uav/1/collect", Topic.WORLD_SLOT, Topic.PLANNER_VIEW, "health/cloud"):
            agent1.put(f"uavmec/r/{key}", b"forbidden")
        twin.put("uavmec/r/cloud/alloc", b"forbidden")
        cloud.put("uavmec/r/uav/1/action", b"forbidden")
        # allowed, in order on each session: the agent's own keys, the cloud's, the twin's
        agent1.put("uavmec/r/uav/1/action", b"ok")
        agent1.put("uavmec/r/uav/1/planner-experience", b"ok")
        twin.put("uavmec/r/uav/1/collect", b"ok")
        twin.put("uavmec/r/twin/planner", b"ok")
        cloud.put("uavmec/r/cloud/alloc", b"ok")
        for s in (agent1, twin):
            s.put(f"uavmec/r/{'uav/1/telemetry' if s is agent1 else 'twin/slot'}", b"ok")
        cloud.put("uavmec/r/cloud/policy", b"last")
        assert sentinel.wait(10), got
        assert agent1.get("uavmec/r/uav/1/telemetry")  # a query is allowed (it gets no answer here)
        for s in (agent1, cloud, twin):
            s.put("uavmec/r/cloud/done", b"after")  # only the cloud's may arrive
        twin.put("uavmec/r/twin/done", b"fin")
        deadline = threading.Event()
        while not any(v == b"fin" for _, v in got) and not deadline.wait(0.05):
            pass
        keys_ok = sorted(k for k, v in got if v == b"ok")
        assert keys_ok == ["uavmec/r/cloud/alloc", "uavmec/r/twin/planner", "uavmec/r/twin/slot",
                           "uavmec/r/uav/1/action", "uavmec/r/uav/1/collect", "uavmec/r/uav/1/planner-experience",
                           "uavmec/r/uav/1/telemetry"], got
        assert not [k for k, v in got if v == b"forbidden"], got
        # a wrong password does not get in
        wrong = prof.client_extra("agent-1")
        wrong["transport"]["auth"]["usrpwd"]["password"] = "guess"
        with pytest.raises(zenoh.ZError):
            _client(locator, wrong)
        del sub
        for s in (observer, agent1, cloud, twin):
            s.close()
    finally:
        router.close()


def test_secure_run_agrees_with_sim(tmp_path: Path) -> None:
    # the learned planner learning online: its PlannerView and PlannerExperience topics are admitted too
    args = ["--uavs", "2", "--slots", "40", "--seed", "3", "--policy", "learned", "--learn", "--no-pictures",
            "--quiet"]
    from uavmec.cli import main

    assert main(["sim", *args, "--out", str(tmp_path / "sim")]) == 0
    res = subprocess.run([*uavmec_command(), "up", *args, "--secure", "--out", str(tmp_path / "up")],
                         capture_output=True, text=True, timeout=200)
    assert res.returncode == 0, res.stderr[-3000:]
    assert (tmp_path / "sim" / "timeseries.csv").read_text() == (tmp_path / "up" / "timeseries.csv").read_text()
    logs = "".join(p.read_text() for p in (tmp_path / "up" / "logs").glob("*.log"))
    assert logs.count(", signed") == 3  # the twin and both agents sign and verify MAVLink
    assert (tmp_path / "up" / "secure" / "mavlink.key").stat().st_size == 32
