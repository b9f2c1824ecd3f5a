"""The distributed runtime over real processes and real Zenoh on loopback.

- `uavmec up` in lock-step gives `uavmec sim`'s run, slot for slot, with learning on (peers, the
  embedded default).
- The same through a Zenoh router with client sessions, while a stranger injects malformed, oversized,
  wrong-version, non-finite, spoofed and unknown-UAV messages into the run's key space, and puts
  again every message it hears of the run (duplicates) and old ones later (replays, weight blobs
  included): every service keeps running, counts each refusal by kind, and the run's results stay
  equal to the clean reference.
"""

from __future__ import annotations

import json
import math
import queue
import re
import struct
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import zenoh
from servicerun import Services

from core.config import Fleet
from protocol.codec import MAX_GRID_JSON_BYTES, MAX_JSON_BYTES
from protocol.keys import Topic
from runtime.bus import Endpoints, free_port
from uavmec.launcher import uavmec_command

pytestmark = pytest.mark.timeout(240)
SLOTS_PER_STEP = Fleet().slots_per_step

UAVS = 3
ARGS = ["--uavs", str(UAVS), "--seed", "7", "--policy", "dqn", "--no-pictures", "--quiet"]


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
    # Every service reports its bus's drops (lock-step publishers block, so none are dropped).
    services = {"cloud", "twin", *(f"agent-{k}" for k in range(UAVS))}
    assert summary["bus_dropped"] == dict.fromkeys(sorted(services), 0), summary["bus_dropped"]
    assert summary["train_steps"] == json.loads((tmp_path / "sim" / "summary.json").read_text())["train_steps"] > 0


def _wait_for_text(services: Services, name: str, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in services.log(name):
        assert services.children[name].proc.poll() is None, services.log(name)
        assert time.monotonic() < deadline, f"{name}: no {text!r}"
        time.sleep(0.05)


OVERSIZED = b'{"schema_version":1,"pad":"' + b"x" * MAX_JSON_BYTES + b'"}'
BAD = {  # key below the run root -> payload; each must be refused with the kind named
    Topic.ALLOC: [b"\x00\xff not json", b'{"schema_version":99,"slot":1}',
                    b'{"schema_version":1,"slot":2,"scheme":"lyapunov","f_hz":[1e999,1,1],"p_w":[0,0,0],'
                    b'"share":[0.3,0.3,0.3],"live":[true,true,true],"objective":0}', OVERSIZED],
    "uav/1/telemetry": [b'{"schema_version":1,"slot":3,"uav_id":2}'],  # uav 2's data under uav 1's key
    "uav/0/telemetry": [OVERSIZED],
    "uav/2/action": [b'{"schema_version":1,"step":1,"uav_id":2,"action":42,"target_x_m":0,"target_y_m":0,'
                     b'"epsilon":0,"weights_version":0}'],
    "uav/9/action": [b'{"schema_version":1,"step":1,"uav_id":9,"action":0,"target_x_m":1,"target_y_m":1,'
                     b'"epsilon":0,"weights_version":0}'],  # a UAV the run does not have
    "uav/0/action": [OVERSIZED],
    "uav/0/square": [b"[" * (MAX_GRID_JSON_BYTES + 1)],  # over a grid message's cap
}
COPIED = (Topic.ALLOC, Topic.POLICY, Topic.WEIGHTS, Topic.WORLD_SLOT, Topic.COLLECT, Topic.SQUARE,
          Topic.ACTION, Topic.TELEMETRY, Topic.EXPERIENCE)
"""what the stranger hears of the run and puts again: every message at once (a duplicate), and
old ones later (a replay)."""
REPLAY_AGE_SLOTS = 15
"""a replayed message is this many slots older than the twin's clock: every service is done with it."""
QUIET_SLOTS = 25
"""no copies in the run's last slots: what is put must reach its services before their last report."""


def hearers(rel: str, uavs: int) -> list[str]:
    """The services subscribed to a key below the run root (serve_twin, serve_cloud, serve_agent)."""
    if rel.startswith("cloud/"):  # alloc, policy, weights
        return [f"agent-{i}" for i in range(uavs)]
    if rel == Topic.WORLD_SLOT:
        return ["cloud"]
    _, k, topic = rel.split("/")
    return {"collect": [f"agent-{k}"], "square": [f"agent-{k}"], "action": ["twin"],
            "telemetry": ["twin", "cloud"], "experience": ["cloud"]}[topic]


class Copier:
    """A stranger that puts again what it hears of a run: each message at once, some old ones later.

    Counts, per service that hears them, the duplicates and the replays it put.
    """

    def __init__(self, session: zenoh.Session, run_id: str, slots: int, uavs: int) -> None:
        self.session, self.root, self.slots, self.uavs = session, f"uavmec/{run_id}", slots, uavs
        self.now = -1  # the twin's clock as heard
        self.heard: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.old: dict[bool, list[tuple[str, bytes, int]]] = {False: [], True: []}  # by "is a weight blob"
        self.replayed: Counter[bool] = Counter()
        self.versions: list[int] = []  # of the weight blobs heard, in order
        self.dups: Counter[str] = Counter()  # by service that hears them
        self.replays: Counter[str] = Counter()
        self.topics: dict[str, set[str]] = {"duplicate": set(), "replay": set()}  # what was copied
        self.stop = threading.Event()
        self.subs = [session.declare_subscriber(f"{self.root}/{t}", self._on_sample) for t in COPIED]
        self.worker = threading.Thread(target=self._run, daemon=True)
        self.worker.start()

    def put(self, rel: str, payload: bytes) -> None:
        # BLOCK: as the services publish (a sample dropped on the way would be refused by no one);
        # REMOTE: our own subscribers do not hear it (they would copy the copies).
        self.session.put(f"{self.root}/{rel}", payload, congestion_control=zenoh.CongestionControl.BLOCK,
                         allowed_destination=zenoh.Locality.REMOTE)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if key.endswith("/twin/slot"):
            self.now = max(self.now, json.loads(payload)["slot"])
        self.heard.put((key[len(self.root) + 1:], payload))

    def _index(self, rel: str, payload: bytes) -> int:
        if rel == Topic.WEIGHTS:
            (n,) = struct.unpack("<I", payload[4:8])
            return int(json.loads(payload[8:8 + n])["version"])
        msg = json.loads(payload)
        return int(msg["slot"]) if "slot" in msg else int(msg["step"]) * SLOTS_PER_STEP

    def _copy(self, rel: str, payload: bytes, replay: bool) -> None:
        self.put(rel, payload)
        self.topics["replay" if replay else "duplicate"].add(re.sub(r"^uav/\d+/", "uav/*/", rel))
        for name in hearers(rel, self.uavs):
            (self.replays if replay else self.dups)[name] += 1

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                rel, payload = self.heard.get(timeout=0.05)
            except queue.Empty:
                continue
            if self.now >= self.slots - QUIET_SLOTS:
                continue
            index = self._index(rel, payload)
            weights = rel == Topic.WEIGHTS
            if weights:
                self.versions.append(index)
            self.old[weights].append((rel, payload, index))
            if not weights or index % 3 == 0:  # weight blobs are megabytes: a few are enough
                self._copy(rel, payload, replay=False)
            # Replay the oldest message every service is done with; a weight blob older than the one
            # before the newest (every agent holds that one: it acted on it before the newest was made).
            before_newest = self.versions[-2] if len(self.versions) > 1 else -1
            for w, below in ((False, self.now - REPLAY_AGE_SLOTS + 1), (True, before_newest)):
                hist, i = self.old[w], self.replayed[w]
                if i < len(hist) and hist[i][2] < below:
                    self.replayed[w] += 1
                    if not w or hist[i][2] % 3 == 0:
                        self._copy(hist[i][0], hist[i][1], replay=True)

    def close(self) -> None:
        self.stop.set()
        self.worker.join(timeout=10)
        for s in self.subs:
            s.undeclare()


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
            copier = Copier(session, run_id, slots, UAVS)
            deadline = time.monotonic() + 120
            while copier.now < 0:
                assert up.poll() is None, up.communicate()[1][-3000:]
                assert time.monotonic() < deadline, "the run never started"
                time.sleep(0.05)
            for _ in range(3):  # while the run goes on
                for rel, payloads in BAD.items():
                    for p in payloads:
                        copier.put(rel, p)
                        sent += 1
                time.sleep(0.2)
            out, err = up.communicate(timeout=200)
            copier.close()
        assert up.returncode == 0, err[-3000:]
    finally:
        if "up" in locals() and up.poll() is None:
            up.kill()
        services.stop()
    _same_run(tmp_path / "sim", tmp_path / "up")
    rejected = json.loads((tmp_path / "up" / "summary.json").read_text())["rejected_inputs"]
    print(f"sent {sent} bad messages, {sum(copier.dups.values())} duplicates and {sum(copier.replays.values())} "
          f"replays (as heard: duplicates {dict(copier.dups)}, replays {dict(copier.replays)}); refused: {rejected}")
    assert copier.topics["duplicate"] == copier.topics["replay"] == set(COPIED), copier.topics
    agents = [rejected.get(f"agent-{k}", {}) for k in range(UAVS)]
    for a in agents:  # every agent hears cloud/alloc
        assert a.get("malformed", 0) >= 3 and a.get("version", 0) >= 3 and a.get("non_finite", 0) >= 3, rejected
        assert a.get("oversized", 0) >= 3, rejected
    assert agents[0]["oversized"] >= 6, rejected  # and its square
    twin = rejected.get("twin", {})
    assert twin.get("range", 0) + twin.get("schema", 0) >= 3 and twin.get("unknown_uav", 0) >= 3, rejected
    assert twin.get("oversized", 0) >= 6, rejected  # telemetry and action
    cloud = rejected.get("cloud", {})
    assert cloud.get("spoofed", 0) + cloud.get("schema", 0) >= 3 and cloud.get("oversized", 0) >= 3, rejected
    # Every copy is refused once by each service that hears it: as a duplicate while the service holds
    # the original (or the original, when the copy came first), else as stale. Replays are all stale.
    for name in ["twin", "cloud", *(f"agent-{k}" for k in range(UAVS))]:
        got = rejected.get(name, {})
        assert copier.dups[name] > 0 and copier.replays[name] > 0, (name, copier.dups, copier.replays)
        assert got.get("duplicate", 0) + got.get("stale", 0) == copier.dups[name] + copier.replays[name], (name, got)
        assert got.get("stale", 0) >= copier.replays[name] and got.get("duplicate", 0) > 0, (name, got)
    assert not math.isnan(json.loads((tmp_path / "up" / "summary.json").read_text())["mean_urgency"])
