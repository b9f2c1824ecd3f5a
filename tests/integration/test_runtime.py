"""The distributed runtime over real processes and real Zenoh on loopback.

- `uavmec up` in lock-step gives `uavmec sim`'s run, slot for slot, with learning on (peers, the
  embedded default).
- The same through a Zenoh router with client sessions, while a stranger injects malformed and
  out-of-range messages into the run's key space: every service keeps running, counts what it
  refused, and the run's results stay equal to the clean reference.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from servicerun import Services
from uavmec.bus import Endpoints, free_port
from uavmec.launcher import uavmec_command

pytestmark = pytest.mark.timeout(240)

ARGS = ["--uavs", "3", "--seed", "7", "--policy", "dqn", "--no-pictures", "--quiet"]


def _sim(out: Path, slots: int) -> None:
    from uavmec.cli import main

    assert main(["sim", *ARGS, "--slots", str(slots), "--out", str(out)]) == 0


def _up(out: Path, slots: int, *extra: str, timeout_s: float = 200) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*uavmec_command(), "up", *ARGS, "--slots", str(slots), "--out", str(out),
                           "--answer-timeout", "60", *extra], capture_output=True, text=True, timeout=timeout_s)


def _same_run(sim: Path, up: Path) -> None:
    a, b = (sim / "timeseries.csv").read_text(), (up / "timeseries.csv").read_text()
    if a != b:
        rows = [(i, x, y) for i, (x, y) in enumerate(zip(a.splitlines(), b.splitlines(), strict=False)) if x != y]
        pytest.fail(f"first differing row {rows[0] if rows else 'length'}; {len(rows)} rows differ")
    s, u = json.loads((sim / "summary.json").read_text()), json.loads((up / "summary.json").read_text())
    for key in ("mean_urgency", "mean_queue_bits", "mean_power_w", "generated_bits", "sensor_buffer_bits",
                "queue_bits_end", "processed_bits", "offloaded_bits", "collected_bits"):
        assert s[key] == u[key], key
    assert u["books_balanced"] and u["runtime"] == "distributed" and u["mode"] == "lockstep"


def test_up_lockstep_agrees_with_sim(tmp_path: Path) -> None:
    slots = 250  # past the replay warm-up (32) and 50 path steps of learning
    _sim(tmp_path / "sim", slots)
    res = _up(tmp_path / "up", slots)
    assert res.returncode == 0, res.stderr[-3000:]
    _same_run(tmp_path / "sim", tmp_path / "up")
    summary = json.loads((tmp_path / "up" / "summary.json").read_text())
    assert summary["rejected_inputs"] == {}, summary["rejected_inputs"]
    assert summary["train_steps"] == json.loads((tmp_path / "sim" / "summary.json").read_text())["train_steps"] > 0


def _wait_for_text(services: Services, name: str, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in services.log(name):
        assert services.children[name].proc.poll() is None, services.log(name)
        assert time.monotonic() < deadline, f"{name}: no {text!r}"
        time.sleep(0.05)


BAD = {  # key below the run root -> payload; each must be refused with the kind named
    "cloud/alloc": [b"\x00\xff not json", b'{"schema_version":99,"slot":1}',
                    b'{"schema_version":1,"slot":2,"scheme":"lyapunov","f_hz":[1e999,1,1],"p_w":[0,0,0],'
                    b'"share":[0.3,0.3,0.3],"live":[true,true,true],"objective":0}'],
    "uav/1/telemetry": [b'{"schema_version":1,"slot":3,"uav_id":2}'],  # uav 2's data under uav 1's key
    "uav/2/action": [b'{"schema_version":1,"step":1,"uav_id":2,"action":42,"target_x_m":0,"target_y_m":0,'
                     b'"epsilon":0,"weights_version":0}'],
    "uav/9/action": [b'{"schema_version":1,"step":1,"uav_id":9,"action":0,"target_x_m":1,"target_y_m":1,'
                     b'"epsilon":0,"weights_version":0}'],  # a UAV the run does not have
}


def test_router_clients_and_bad_input(tmp_path: Path) -> None:
    slots = 120
    _sim(tmp_path / "sim", slots)
    port = free_port()
    locator = f"tcp/127.0.0.1:{port}"
    services = Services(tmp_path / "logs")
    try:
        services.start("router", ["router", "--listen", locator])
        _wait_for_text(services, "router", "router listening", 30)
        run_id = "injected"
        up = subprocess.Popen([*uavmec_command(), "up", *ARGS, "--slots", str(slots), "--out", str(tmp_path / "up"),
                               "--connect", locator, "--run-id", run_id, "--answer-timeout", "60"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        conf = Endpoints(mode="client", connect=(locator,)).config()
        sent = 0
        with zenoh.open(conf) as session:
            started = []
            sub = session.declare_subscriber(f"uavmec/{run_id}/twin/slot", lambda s: started.append(1))
            deadline = time.monotonic() + 120
            while not started:
                assert up.poll() is None, up.communicate()[1][-3000:]
                assert time.monotonic() < deadline, "the run never started"
                time.sleep(0.05)
            for _ in range(3):  # while the run goes on
                for rel, payloads in BAD.items():
                    for p in payloads:
                        session.put(f"uavmec/{run_id}/{rel}", p)
                        sent += 1
                time.sleep(0.2)
            out, err = up.communicate(timeout=200)
            del sub
        assert up.returncode == 0, err[-3000:]
    finally:
        if "up" in locals() and up.poll() is None:
            up.kill()
        services.stop()
    _same_run(tmp_path / "sim", tmp_path / "up")
    rejected = json.loads((tmp_path / "up" / "summary.json").read_text())["rejected_inputs"]
    print(f"sent {sent} bad messages; refused: {rejected}")
    agents = [rejected.get(f"agent-{k}", {}) for k in range(3)]
    for a in agents:  # every agent hears cloud/alloc
        assert a.get("malformed", 0) >= 3 and a.get("version", 0) >= 3 and a.get("non_finite", 0) >= 3, rejected
    twin = rejected.get("twin", {})
    assert twin.get("range", 0) + twin.get("schema", 0) >= 3 and twin.get("unknown_uav", 0) >= 3, rejected
    cloud = rejected.get("cloud", {})
    assert cloud.get("spoofed", 0) + cloud.get("schema", 0) >= 3, rejected
    assert not math.isnan(json.loads((tmp_path / "up" / "summary.json").read_text())["mean_urgency"])
