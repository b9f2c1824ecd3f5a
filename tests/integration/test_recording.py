"""Recording, Foxglove views, report and replay, on real runs over real Zenoh, read back with `mcap`.

One short real run (`up --record`, K=2, 30 slots) is shared by the tests that read it; the kill test
and the replay test make their own runs and recordings. Unit-level tests feed the recorder's writer
directly (malformed samples, rolling, a file cut at every byte).
"""

from __future__ import annotations

import base64
import json
import math
import os
import signal
import threading
import time
import tomllib
import uuid
from collections import Counter
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from servicerun import Services

from core.config import Scenario, dumps_toml, scenario_from_dict, scenario_to_dict
from protocol.codec import decode, decode_weights, encode, encode_weights
from protocol.keys import Keys, Topic
from protocol.mavlink import GeoOrigin, ned_to_geodetic
from protocol.messages import (
    AgentTelemetry,
    Health,
    RunDone,
    RunMeta,
    UrgencyMap,
    WorldSlot,
    pack_array,
)
from protocol.schema import GOLDEN_DIR
from runtime.bus import Endpoints, free_port
from uavmec import __version__, foxglove
from uavmec.engine import RunOptions
from uavmec.launcher import UpOptions, up
from uavmec.recorder import Recorder, RecordOptions, Sample, record
from uavmec.recording import RecordingError, open_recording
from uavmec.replay import ReplayOptions, replay
from uavmec.report import report
from uavmec.runlog import WALL_CLOCK_KEYS

K, SLOTS = 2, 30
SPS = Scenario().fleet.slots_per_step
STEPS = math.ceil(SLOTS / SPS)
MAP_EVERY = 4  # the twin's default --map-every


class Live(NamedTuple):
    out: Path
    mcap: Path
    summary: dict[str, Any]
    scn: Scenario


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Live:
    out = tmp_path_factory.mktemp("live")
    scn = Scenario().with_(fleet={"count": K}, seed=7)
    path = out / "run.mcap"
    # the learned planner learning online (RunOptions learns unless told): its PlannerView and
    # PlannerExperience are recorded too
    summary = up(scn, UpOptions(run=RunOptions(slots=SLOTS, policy="learned", progress=False), out=out, record=path,
                                timeout_s=300))
    return Live(out, path, summary, scn)


def read_all(path: Path) -> tuple[Any, list[tuple[Any, Any, Any]]]:
    """(summary, [(schema, channel, message)]) with mcap's own reader."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        return summary, list(reader.iter_messages(log_time_order=False))


def root_of(summary: dict[str, Any]) -> str:
    return f"uavmec/{summary['run_id']}/"


# ---------------------------------------------------------------------------------------------
# The recording of a real run


def test_every_json_channel_carries_a_schema_its_messages_validate_against(live: Live) -> None:
    summary, msgs = read_all(live.mcap)
    validators: dict[int, Draft202012Validator] = {}
    binary = set()
    for ch in summary.channels.values():
        if ch.message_encoding == "json":
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            Draft202012Validator.check_schema(doc)
            validators[ch.id] = Draft202012Validator(doc)
            if schema.name.startswith("uavmec."):  # exactly the golden schema from protocol/
                assert doc == json.loads((GOLDEN_DIR / f"{schema.name[len('uavmec.'):]}.json").read_text())
        else:
            binary.add(ch.topic)
    assert binary == {root_of(live.summary) + Topic.WEIGHTS}
    for _schema, ch, m in msgs:
        if ch.id in validators:
            errors = list(validators[ch.id].iter_errors(json.loads(m.data)))
            assert not errors, (ch.topic, errors[0].message)
        else:
            header, _ = decode_weights(m.data)  # every recorded blob is whole, its checksum right
            assert header.nbytes > 0


def test_expected_channels_and_message_counts_per_slot(live: Live) -> None:
    _, msgs = read_all(live.mcap)
    counts = Counter(ch.topic for _, ch, _ in msgs)
    r = root_of(live.summary)
    maps = len(range(0, STEPS, MAP_EVERY)) + 1  # every MAP_EVERY path steps from step 0, and the final one
    expected = {f"{r}meta": 1, f"{r}twin/slot": SLOTS, f"{r}cloud/alloc": SLOTS, f"{r}twin/done": 1,
                f"{r}twin/map": maps, f"{r}cloud/policy": STEPS, foxglove.SCENE_TOPIC: SLOTS,
                foxglove.GRID_TOPIC: maps, f"{r}twin/planner": STEPS + 1}  # with every step's squares
    for k in range(K):
        expected |= {f"{r}uav/{k}/collect": SLOTS, f"{r}uav/{k}/telemetry": SLOTS, f"{r}uav/{k}/square": STEPS + 1,
                     f"{r}uav/{k}/action": STEPS, f"{r}uav/{k}/planner-experience": STEPS - 1,  # from step 1
                     foxglove.LOCATION_TOPIC.format(k=k): SLOTS}
    for topic, n in expected.items():
        assert counts[topic] == n, topic
    health = {t for t in counts if t.startswith(f"{r}health/")}
    assert health == {f"{r}health/{s}" for s in ("twin", "cloud", *(f"agent-{k}" for k in range(K)))}
    assert counts[f"{r}cloud/weights"] >= 1
    assert set(counts) == set(expected) | health | {f"{r}cloud/weights"}
    # Every slot's clock once, every UAV's telemetry of every slot once.
    slots = sorted(decode(m.data, WorldSlot).slot for _, ch, m in msgs if ch.topic == f"{r}twin/slot")
    assert slots == list(range(SLOTS))
    tel = Counter((decode(m.data, AgentTelemetry).slot, decode(m.data, AgentTelemetry).uav_id)
                  for _, ch, m in msgs if ch.topic.endswith("/telemetry"))
    assert set(tel) == {(t, k) for t in range(SLOTS) for k in range(K)} and set(tel.values()) == {1}


def test_log_time_is_wall_clock_and_publish_time_simulated(live: Live) -> None:
    _, msgs = read_all(live.mcap)
    r = root_of(live.summary)
    meta = next(decode(m.data, RunMeta) for _, ch, m in msgs if ch.topic == f"{r}meta")
    end_ns = os.stat(live.mcap).st_mtime_ns
    last: dict[str, int] = {}
    for _, ch, m in msgs:
        assert meta.started_unix_ns - 60e9 < m.log_time <= end_ns + 1e9, ch.topic
        assert m.log_time >= last.get(ch.topic, 0), ch.topic  # per channel in arrival order
        last[ch.topic] = m.log_time
        body = json.loads(m.data) if ch.message_encoding == "json" else {}
        tau_ns = live.scn.slot_s * 1e9
        if ch.topic in (f"{r}twin/slot", f"{r}cloud/alloc") or ch.topic.endswith(("/telemetry", "/collect")):
            assert m.publish_time == round((body["slot"] + 1) * tau_ns)
        elif ch.topic.endswith(("/square", "/action", "/experience", "/policy", "/planner")):
            assert m.publish_time == round(body["step"] * SPS * tau_ns)
        elif ch.topic == f"{r}twin/done":
            assert m.publish_time == round(SLOTS * tau_ns)


def test_run_metadata(live: Live) -> None:
    with open(live.mcap, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    run = meta["uavmec.run"]
    assert run["run_id"] == live.summary["run_id"] and run["seed"] == "7" and run["uavmec_version"] == __version__
    assert run["uavs"] == str(K) and run["slots"] == str(SLOTS)
    assert scenario_from_dict(tomllib.loads(meta["uavmec.scenario"]["toml"])) == live.scn
    assert meta["uavmec.scenario"]["seed"] == "7"
    stats = meta["uavmec.recording"]
    assert json.loads(stats["rejected"]) == {} and stats["dropped"] == "0"
    assert meta["uavmec.recorder"]["uavmec_version"] == __version__


def test_foxglove_views(live: Live) -> None:
    summary, msgs = read_all(live.mcap)
    names = {s.name for s in summary.schemas.values()}
    assert {"foxglove.LocationFix", "foxglove.Grid", "foxglove.SceneUpdate"} <= names
    for s in summary.schemas.values():
        if s.name.startswith("foxglove."):
            assert json.loads(s.data)["title"] == s.name
    r = root_of(live.summary)
    origin = GeoOrigin.from_area(live.scn.area)
    worlds = {m.log_time: decode(m.data, WorldSlot) for _, ch, m in msgs if ch.topic == f"{r}twin/slot"}
    fixes = 0
    for _, ch, m in msgs:
        body = json.loads(m.data) if ch.topic.startswith("/foxglove/") else None
        if body is None:
            continue
        if ch.topic.endswith("/location"):
            k = int(ch.topic.split("/")[3])
            w = worlds[m.log_time]  # derived from the clock sample of the same instant
            lat, lon, _ = ned_to_geodetic(origin, w.uav_x_m[k], w.uav_y_m[k], 0.0)
            assert (body["latitude"], body["longitude"]) == (lat, lon)
            assert body["timestamp"]["sec"] * 10**9 + body["timestamp"]["nsec"] == m.log_time
            fixes += 1
        elif ch.topic == foxglove.SCENE_TOPIC:
            w = worlds[m.log_time]
            pos = [e["spheres"][0]["pose"]["position"] for e in body["entities"]]
            assert [(p["x"], p["y"]) for p in pos] == list(zip(w.uav_x_m, w.uav_y_m, strict=True))
            assert {e["frame_id"] for e in body["entities"]} == {foxglove.FRAME}
    assert fixes == K * SLOTS
    # The last grid is the final urgency map, laid out row-major over y as Foxglove reads it.
    final = [decode(m.data, UrgencyMap) for _, ch, m in msgs if ch.topic == f"{r}twin/map"][-1]
    grid = [json.loads(m.data) for _, ch, m in msgs if ch.topic == foxglove.GRID_TOPIC][-1]
    assert grid["column_count"] == final.nx and grid["row_stride"] == 4 * final.nx
    data = np.frombuffer(base64.b64decode(grid["data"]), dtype="<f4").reshape(final.ny, final.nx)
    np.testing.assert_array_equal(data.T, final.grid().astype(np.float32))
    # The grid covers the area.
    assert final.nx * final.cell_m >= live.scn.area.width_m and final.ny * final.cell_m >= live.scn.area.height_m


def test_report_from_the_recording_equals_the_live_run(live: Live, tmp_path: Path) -> None:
    rep = report([live.mcap], tmp_path)
    mine = {k: v for k, v in rep.items() if k not in WALL_CLOCK_KEYS}
    theirs = {k: v for k, v in json.loads((live.out / "summary.json").read_text()).items() if k not in WALL_CLOCK_KEYS}
    assert mine == theirs
    assert (tmp_path / "timeseries.csv").read_bytes() == (live.out / "timeseries.csv").read_bytes()
    for name in ("urgency_map.npz", "runlog.npz"):
        with np.load(tmp_path / name) as a, np.load(live.out / name) as b:
            assert sorted(a.files) == sorted(b.files)
            for f in a.files:
                np.testing.assert_array_equal(a[f], b[f])
    for png in ("urgency_map.png", "curves.png"):
        assert (tmp_path / png).read_bytes() == (live.out / png).read_bytes(), png


def test_report_and_replay_reject_missing_or_corrupt_files(live: Live, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from uavmec.cli import main

    missing = tmp_path / "nope.mcap"
    with pytest.raises(RecordingError, match="no recording at"):
        report([missing], tmp_path / "out")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        report([junk], tmp_path / "out")
    assert main(["report", str(junk), "--out", str(tmp_path / "out")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert main(["replay", str(missing), "--speed", "inf"]) == 2
    assert "no recording at" in capsys.readouterr().err
    # A header and nothing else: an MCAP file, but no run in it.
    head = tmp_path / "head.mcap"
    head.write_bytes(live.mcap.read_bytes()[:60])
    with pytest.raises(RecordingError, match="no uavmec run"):
        report([head], tmp_path / "out")


def test_replay_into_another_recorder_gives_the_same_report(live: Live, tmp_path: Path) -> None:
    """`uavmec replay` republishes the run under a new id; a second recorder's file reports the same run."""
    port = free_port()
    new_id = f"replayed-{uuid.uuid4().hex[:6]}"
    second = tmp_path / "second.mcap"
    ready = threading.Event()
    result: dict[str, Any] = {}

    def run_recorder() -> None:
        result["stats"] = record(Keys(new_id), Endpoints(mode="peer", listen=(f"tcp/127.0.0.1:{port}",)),
                                 RecordOptions(out=second, weights_every=1, linger_s=30), on_ready=ready.set)

    t = threading.Thread(target=run_recorder)
    t.start()
    assert ready.wait(30)
    stats = replay([live.mcap], Endpoints(mode="peer", connect=(f"tcp/127.0.0.1:{port}",)),
                   ReplayOptions(speed=math.inf, run_id=new_id, wait_for=("recorder",), join_timeout_s=30))
    t.join(60)
    assert not t.is_alive()
    _, first = read_all(live.mcap)
    raw = [m for _, ch, m in first if ch.topic.startswith("uavmec/")]
    assert stats.messages == len(raw)
    assert sum(v for k, v in result["stats"].messages.items() if not k.startswith("/foxglove")) == len(raw)
    a = report([live.mcap], tmp_path / "a", pictures=False)
    b = report([second], tmp_path / "b", pictures=False)
    drop = {*WALL_CLOCK_KEYS, "run_id"}
    assert {k: v for k, v in a.items() if k not in drop} == {k: v for k, v in b.items() if k not in drop}
    assert b["run_id"] == new_id
    assert (tmp_path / "a" / "timeseries.csv").read_bytes() == (tmp_path / "b" / "timeseries.csv").read_bytes()


# ---------------------------------------------------------------------------------------------
# A recorder killed mid-run


def test_recorder_killed_mid_run_leaves_a_readable_file(tmp_path: Path) -> None:
    port = free_port()
    run_id = f"kill-{uuid.uuid4().hex[:6]}"
    path = tmp_path / "killed.mcap"
    net = ["--run-id", run_id, "--connect", f"tcp/127.0.0.1:{port}"]
    procs = Services(tmp_path / "logs")
    try:
        procs.start("router", ["router", "--listen", f"tcp/127.0.0.1:{port}"])
        procs.start("recorder", ["record", *net, "--out", str(path), "--flush-interval", "0.2", "--chunk-size", "64K"])
        procs.start("twin", ["twin", *net, "--uavs", "2", "--slots", "2000", "--policy", "greedy", "--wait-for",
                             "recorder"])
        procs.start("cloud", ["cloud", *net])
        for k in range(2):
            procs.start(f"agent-{k}", ["agent", "--id", str(k), *net])
        deadline = time.monotonic() + 120
        while (not path.exists() or path.stat().st_size < 300_000) and time.monotonic() < deadline:
            assert procs.children["twin"].proc.poll() is None, procs.describe(["twin", "recorder"])
            time.sleep(0.05)
        assert path.stat().st_size >= 300_000, procs.describe(["twin", "recorder"])
        os.kill(procs.children["recorder"].proc.pid, signal.SIGKILL)
        procs.children["recorder"].proc.wait(10)
        assert procs.children["twin"].proc.poll() is None  # killed mid-run
    finally:
        procs.stop()
    rec = open_recording([path])
    assert rec.truncated == [path]  # no footer: it never finished
    assert rec.metadata["uavmec.run"]["run_id"] == run_id
    slots, n = [], 0
    keys = Keys(run_id)
    from protocol.messages import message_of

    for r in rec.records():
        n += 1
        if r.topic.startswith(keys.root):
            cls = message_of(keys.topic_of(r.topic))
            if cls is not None:
                msg = decode(r.data, cls)  # every message read back is whole and valid
                if isinstance(msg, WorldSlot):
                    slots.append(msg.slot)
    assert n > 0 and slots == list(range(len(slots))) and len(slots) >= 5
    summary = report([path], tmp_path / "report", pictures=False)
    assert summary["recording_incomplete"] and summary["slots"] == len(slots)


# ---------------------------------------------------------------------------------------------
# The writer on its own: malformed samples, a file cut anywhere, rolling


KEYS = Keys("unit")


def world(t: int, k: int = 2) -> WorldSlot:
    return WorldSlot(slot=t, step=t // SPS, sim_time_s=(t + 1) * 0.5, urgency=1.0 + t, gain=[1e-6] * k,
                     uav_x_m=[10.0 * t + i for i in range(k)], uav_y_m=[5.0] * k, generated_bits=100 * t,
                     sensor_buffer_bits=0, live=[True] * k)


def meta(k: int = 2) -> RunMeta:
    scn = Scenario().with_(fleet={"count": k})
    return RunMeta(run_id="unit", uavmec_version=__version__, seed=0, uavs=k, slots=40, policy="greedy",
                   alloc="lyapunov", mode="lockstep", scenario_toml=dumps_toml(scenario_to_dict(scn)),
                   started_unix_ns=time.time_ns())


def sample(key: str, payload: bytes, t: int = 0) -> Sample:
    return Sample(1_700_000_000_000_000_000 + t * 10**6, key, payload)


def test_malformed_samples_are_counted_never_written(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    rec = Recorder(KEYS, RecordOptions(out=path))
    good_map = UrgencyMap(slot=0, cell_m=10.0, nx=3, ny=2, phi=pack_array(np.arange(6.0).reshape(3, 2), "<f4"))
    rec.handle(sample(KEYS.meta, encode(meta())))
    rec.handle(sample(KEYS.world_slot, b"{not json"))                                       # malformed
    rec.handle(sample(KEYS.world_slot, b'{"slot": 1}'))                                     # schema
    rec.handle(sample(KEYS.world_slot, encode(world(0)).replace(b'"urgency":1.0', b'"urgency":-1.0')))  # range
    rec.handle(sample(KEYS.world_slot, encode(world(0)).replace(b'"urgency":1.0', b'"urgency":1e999')))  # non_finite
    rec.handle(sample(KEYS.weights, b"UMW1garbage"))                                        # weights
    blob = encode_weights(3, b"\x01" * 64, "raw")
    rec.handle(sample(KEYS.weights, blob[:-1] + b"\x02"))                                    # checksum
    rec.handle(sample("uavmec/other/twin/slot", encode(world(0))))                          # foreign run
    rec.handle(sample(KEYS.root + "/twin/new_topic", b"\x00\x01"))                           # unknown topic
    rec.handle(sample(KEYS.world_slot, encode(world(0))))
    rec.handle(sample(KEYS.urgency_map, encode(good_map)))
    rec.handle(sample(KEYS.health("twin"), encode(Health(service="twin", uptime_s=1.0, rejected={}))))
    rec.handle(sample(KEYS.weights, blob))
    rec.handle(sample(KEYS.done, encode(RunDone(slots=1, generated_bits=0, sensor_buffer_bits=0, urgency=1.0))))
    stats = rec.close(dropped=0, wall_s=1.0)
    assert stats.rejected == Counter({"malformed": 2, "schema": 1, "range": 1, "non_finite": 1, "checksum": 1,
                                      "foreign": 1, "unknown_topic": 1})
    summary, msgs = read_all(path)
    topics = Counter(ch.topic for _, ch, _ in msgs)
    assert topics[KEYS.world_slot] == 1 and topics[KEYS.weights] == 1 and topics[foxglove.GRID_TOPIC] == 1
    assert topics[KEYS.root + "/twin/new_topic"] == 1  # kept, as bytes without a schema
    for _, ch, m in msgs:
        if ch.message_encoding == "json":
            Draft202012Validator(json.loads(summary.schemas[ch.schema_id].data)).validate(json.loads(m.data))


def test_the_run_meta_is_written_once_when_both_the_publish_and_the_query_answer_bring_it(tmp_path: Path) -> None:
    path = tmp_path / "meta.mcap"
    rec = Recorder(KEYS, RecordOptions(out=path, foxglove=False))
    the_meta = encode(meta())
    rec.handle(sample(KEYS.meta, the_meta))
    rec.handle(sample(KEYS.meta, the_meta, 1))  # the same RunMeta again: the race of a recorder joining late
    rec.handle(sample(KEYS.world_slot, encode(world(0))))
    rec.close(dropped=0, wall_s=0.0)
    _, msgs = read_all(path)
    topics = Counter(ch.topic for _, ch, _ in msgs)
    assert topics[KEYS.meta] == 1 and topics[KEYS.world_slot] == 1


def _write_chunks(path: Path, chunks: int, per_chunk: int) -> None:
    rec = Recorder(KEYS, RecordOptions(out=path, foxglove=False))
    rec.handle(sample(KEYS.meta, encode(meta())))
    rec.sink.flush_chunk()
    for c in range(chunks):
        for i in range(per_chunk):
            t = c * per_chunk + i
            rec.handle(sample(KEYS.world_slot, encode(world(t)), t))
        rec.sink.flush_chunk()
    rec.close(dropped=0, wall_s=0.0)


def test_a_file_cut_at_any_byte_reads_up_to_its_last_whole_chunk(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    _write_chunks(whole, chunks=4, per_chunk=5)
    data = whole.read_bytes()
    summary, _ = read_all(whole)
    ends = sorted(ci.chunk_start_offset + ci.chunk_length for ci in summary.chunk_indexes)
    counts = [1] + [5] * 4  # the meta chunk, then four chunks of five clocks
    cut = tmp_path / "cut.mcap"
    first_chunk = min(ci.chunk_start_offset for ci in summary.chunk_indexes)
    for n in range(first_chunk, len(data), 97):
        cut.write_bytes(data[:n])
        rec = open_recording([cut])
        got = list(rec.records())
        whole_chunks = sum(1 for e in ends if e <= n)
        assert len(got) == sum(counts[:whole_chunks]), n
        slots = [decode(r.data, WorldSlot).slot for r in got if r.topic == KEYS.world_slot]
        assert slots == list(range(len(slots)))
    assert len(list(open_recording([whole]).records())) == 21


def test_split_size_rolls_self_contained_files(tmp_path: Path) -> None:
    out = tmp_path / "split.mcap"
    rec = Recorder(KEYS, RecordOptions(out=out, split_size=4000, chunk_size=1500))
    rec.handle(sample(KEYS.meta, encode(meta())))
    for t in range(60):
        rec.handle(sample(KEYS.world_slot, encode(world(t)), t))
    stats = rec.close(dropped=0, wall_s=0.0)
    assert len(stats.paths) >= 3 and not out.exists()
    assert [p.name for p in stats.paths] == [f"split-{i:03d}.mcap" for i in range(len(stats.paths))]
    total = 0
    for p in stats.paths:  # each file alone: schemas, channels and the run's metadata
        summary, msgs = read_all(p)
        with open(p, "rb") as f:
            names = {m.name for m in make_reader(f).iter_metadata()}
        assert {"uavmec.run", "uavmec.scenario", "uavmec.recorder"} <= names
        for _, ch, m in msgs:
            if ch.message_encoding == "json":
                Draft202012Validator(json.loads(summary.schemas[ch.schema_id].data)).validate(json.loads(m.data))
        total += sum(1 for _, ch, _ in msgs if ch.topic == KEYS.world_slot)
    assert total == 60
    # The recording's base name opens every part, in order.
    got = [decode(r.data, WorldSlot).slot for r in open_recording([out]).records() if r.topic == KEYS.world_slot]
    assert got == list(range(60))


def test_record_command_finishes_its_file_on_sigterm(tmp_path: Path) -> None:
    """`uavmec record` stopped by SIGTERM (docker stop, Ctrl-C is SIGINT) closes a complete, indexed file."""
    from uavmec.launcher import stop_children

    port = free_port()
    path = tmp_path / "stopped.mcap"
    procs = Services(tmp_path / "logs")
    try:
        child = procs.start("recorder", ["record", "--run-id", "idle", "--listen", f"tcp/127.0.0.1:{port}",
                                         "--out", str(path)])
        deadline = time.monotonic() + 60
        while "recording uavmec/idle/**" not in procs.log("recorder") and time.monotonic() < deadline:
            time.sleep(0.05)
        child.proc.send_signal(signal.SIGTERM)
        assert child.proc.wait(30) == 0, procs.log("recorder")
    finally:
        stop_children(list(procs.children.values()))
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # footer and summary written
        names = {m.name for m in reader.iter_metadata()}
    assert {"uavmec.recorder", "uavmec.recording"} <= names
    assert not open_recording([path]).truncated
