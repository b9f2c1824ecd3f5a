"""`uavmec record`: everything a run publishes, into MCAP files that Foxglove and `uavmec report` read.

The recorder subscribes to `uavmec/<run>/**` and writes:

* one MCAP channel per key (topic = the Zenoh key, e.g. `uavmec/r1/uav/0/telemetry`), message
  encoding `json` with the message's JSON Schema from `protocol/` (schema name `uavmec.<Message>`);
  the weight blobs on `.../cloud/weights`, a binary channel (encoding `application/octet-stream`,
  no schema; the blob layout is `protocol.codec.encode_weights`);
* the Foxglove views derived from the clock and the urgency map (`uavmec.foxglove`);
* MCAP metadata `uavmec.run` (run id, seed, version, ...) and `uavmec.scenario` (the scenario TOML)
  from the run's RunMeta, `uavmec.recorder` (who wrote the file) and, on a clean stop,
  `uavmec.recording` (counts of what was written, rejected and dropped).

Times: log time = wall clock when the sample arrived (ns since the epoch); publish time = simulated
time of the message (`sim_time_ns`). Chunks are zstd-compressed, at most `chunk_size` bytes and at
most `flush_interval_s` old, and each finished chunk goes to the OS at once: a recorder killed at
any moment leaves a file readable (`uavmec.recording`) up to its last chunk. `split_size` rolls to a
new file (`run-000.mcap`, `run-001.mcap`, ...), each self-contained (schemas, channels, metadata).

A sample that does not decode as its key's message is never written to that key's channel (every
message there validates against its schema): it is counted by kind and the first of each kind logged.
The Zenoh callback only timestamps and copies the sample into a bounded inbox (`runtime.bus.Inbox`,
ARCHITECTURE.md §4.6).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import zenoh

from protocol.codec import ProtocolError, decode, decode_weights
from protocol.keys import Keys, Topic
from protocol.messages import (
    Message,
    RunDone,
    RunMeta,
    UrgencyMap,
    WorldSlot,
    message_of,
)
from protocol.schema import schema_json
from runtime.bus import Bus, Endpoints, Inbox
from runtime.rejects import Rejects
from uavmec import __version__, foxglove
from uavmec.mcap_sink import McapSink

log = logging.getLogger("uavmec.record")

BINARY_ENCODING = "application/octet-stream"
SCHEMA_PREFIX = "uavmec."
RECORDER = "recorder"
"""the recorder's service name (its liveliness token `alive/recorder`, what `twin --wait-for` names)."""


@dataclass(frozen=True)
class RecordOptions:
    out: Path
    """the MCAP file (with split_size: the stem of run-000.mcap, run-001.mcap, ...)."""
    split_size: int | None = None
    """roll to a new file once this many bytes are written (None: one file)."""
    chunk_size: int = 256 * 1024
    """uncompressed bytes per chunk (a kill loses at most one chunk)."""
    flush_interval_s: float = 1.0
    """a chunk is closed and written at least this often while messages arrive."""
    weights_every: int = 10
    """record every Nth weight broadcast (and always the first and the last); 1: all, 0: none."""
    foxglove: bool = True
    """write the Foxglove views (LocationFix, SceneUpdate, Grid)."""
    linger_s: float = 10.0
    """after the run's RunDone: stop when every service has left, or after this long at the latest."""
    max_queue: int = 100_000
    service: str = RECORDER


class SimClock:
    """Simulated time of each message (the MCAP publish time), from the run's slot length."""

    def __init__(self, slot_s: float = 0.5, slots_per_step: int = 5) -> None:
        self.slot_s = slot_s
        self.slots_per_step = slots_per_step
        self.now_ns = 0
        """the latest slot clock seen (the time of messages that name no slot or step)."""

    def set_scenario(self, slot_s: float, slots_per_step: int) -> None:
        self.slot_s, self.slots_per_step = slot_s, slots_per_step

    def _ns(self, seconds: float) -> int:
        return round(seconds * 1e9)

    def time_ns(self, msg: Message | None) -> int:
        """WorldSlot: its sim_time_s (end of the slot); slot t: end of slot t; path step s: its start;
        UrgencyMap / RunDone after n slots: n tau; anything else: the latest clock."""
        if isinstance(msg, WorldSlot):
            t = self._ns(msg.sim_time_s)
            self.now_ns = max(self.now_ns, t)
            return t
        if isinstance(msg, UrgencyMap):
            return self._ns(msg.slot * self.slot_s)
        if isinstance(msg, RunDone):
            return self._ns(msg.slots * self.slot_s)
        slot = getattr(msg, "slot", None)
        if isinstance(slot, int):
            return self._ns((slot + 1) * self.slot_s)
        step = getattr(msg, "step", None)
        if isinstance(step, int):
            return self._ns(step * self.slots_per_step * self.slot_s)
        return self.now_ns


class Sample(NamedTuple):
    log_ns: int
    key: str
    payload: bytes


@dataclass
class RecordStats:
    messages: Counter[str]
    """messages written per run topic ('uav/*/telemetry', ...)."""
    rejected: Counter[str]
    dropped: int
    weights_skipped: int
    paths: list[Path]
    bytes: int
    wall_s: float

    def as_metadata(self) -> dict[str, str]:
        return {"messages": json.dumps(dict(sorted(self.messages.items()))),
                "rejected": json.dumps(dict(sorted(self.rejected.items()))), "dropped": str(self.dropped),
                "weights_skipped": str(self.weights_skipped), "wall_s": f"{self.wall_s:.3f}"}


class Recorder:
    """Files samples of one run into a McapSink (no Zenoh here: `record` feeds it)."""

    def __init__(self, keys: Keys, opts: RecordOptions) -> None:
        self.keys = keys
        self.opts = opts
        self.sink = McapSink(opts.out, chunk_size=opts.chunk_size, flush_interval_s=opts.flush_interval_s,
                             split_size=opts.split_size)
        self.clock = SimClock()
        self.meta: RunMeta | None = None
        self.origin: Any = None
        self.coverage_radius_m = 60.0
        self.counts: Counter[str] = Counter()
        self.rejects = Rejects("recorder", log)
        self.rejected = self.rejects.counts
        self.weights_seen = 0
        self.weights_skipped = 0
        self._held_weights: Sample | None = None
        self.done: RunDone | None = None
        self.sink.add_metadata("uavmec.recorder", {
            "uavmec_version": __version__, "run_id": keys.run_id, "key_expr": keys.all,
            "split_size": str(opts.split_size or 0), "weights_every": str(opts.weights_every),
            "started_unix_ns": str(time.time_ns())})
        self._setup_foxglove_origin(None)

    # -- metadata --------------------------------------------------------------------------------
    def _setup_foxglove_origin(self, meta: RunMeta | None) -> None:
        from core.config import Scenario
        from protocol.mavlink import GeoOrigin

        scn = Scenario()
        if meta is not None:
            from runtime.service import ServiceError, scenario_of

            try:
                scn = scenario_of(meta)
            except ServiceError as err:
                self.reject("scenario", f"RunMeta scenario: {err}")
        self.origin = GeoOrigin.from_area(scn.area)
        self.coverage_radius_m = scn.fleet.coverage_radius_m
        self.clock.set_scenario(scn.slot_s, scn.fleet.slots_per_step)

    def _on_meta(self, meta: RunMeta) -> None:
        if self.meta is not None:
            return
        self.meta = meta
        self._setup_foxglove_origin(meta)
        run = {f: str(getattr(meta, f)) for f in meta.__struct_fields__ if f != "scenario_toml"}
        self.sink.add_metadata("uavmec.run", run)
        self.sink.add_metadata("uavmec.scenario", {"toml": meta.scenario_toml, "seed": str(meta.seed),
                                                   "uavmec_version": meta.uavmec_version})

    def reject(self, kind: str, detail: str) -> None:
        self.rejects.add(kind, detail)

    # -- samples ---------------------------------------------------------------------------------
    def handle(self, s: Sample) -> None:
        """Validate one sample and write it (and what is derived from it); never raises on bad input."""
        try:
            self._handle(s)
        except (ValueError, TypeError, KeyError, IndexError, OverflowError) as err:
            # A sample that decodes yet trips a derived view must not end the recording of everything else.
            self.reject("internal", f"{s.key}: {type(err).__name__}: {err}")

    def _handle(self, s: Sample) -> None:
        if not s.key.startswith(self.keys.root + "/"):
            self.reject("foreign", f"{s.key} is not under {self.keys.root}")
            return
        topic = self.keys.topic_of(s.key)
        if topic == Topic.WEIGHTS:
            self._handle_weights(s)
            return
        cls = message_of(topic)
        if cls is None:
            self.reject("unknown_topic", s.key)
            self.sink.declare(s.key, BINARY_ENCODING, metadata={"uavmec.topic": topic})
            self._write(topic, s.key, s.payload, s.log_ns, self.clock.now_ns)
            return
        try:
            msg = decode(s.payload, cls)
        except ProtocolError as err:
            self.reject(err.kind, f"{s.key}: {err}")
            return
        if isinstance(msg, RunMeta):
            if msg == self.meta:  # the twin's publish and its queryable's answer to our late-join query, both
                return
            self._on_meta(msg)
        elif isinstance(msg, RunDone):
            self.done = msg
        pub = self.clock.time_ns(msg)
        self.sink.declare(s.key, "json", SCHEMA_PREFIX + cls.__name__, schema_json(cls).encode(),
                          {"uavmec.topic": topic, "uavmec.schema_version": str(cls.VERSION)})
        self._write(topic, s.key, s.payload, s.log_ns, pub)
        if self.opts.foxglove:
            self._foxglove(msg, s.log_ns, pub)

    def _write(self, topic: str, channel: str, data: bytes, log_ns: int, pub_ns: int) -> None:
        self.sink.write(channel, data, log_ns, pub_ns)
        self.counts[topic] += 1

    def _handle_weights(self, s: Sample) -> None:
        try:
            decode_weights(s.payload)
        except ProtocolError as err:
            self.reject(err.kind, f"{s.key}: {err}")
            return
        n = self.weights_seen
        self.weights_seen += 1
        every = self.opts.weights_every
        if every <= 0:
            self.weights_skipped += 1
            return
        if n % every == 0:
            self._write_weights(s)
            self._held_weights = None
        else:
            if self._held_weights is not None:
                self.weights_skipped += 1
            self._held_weights = s  # written at the end if it turns out to be the last

    def _write_weights(self, s: Sample) -> None:
        self.sink.declare(s.key, BINARY_ENCODING, metadata={
            "uavmec.topic": Topic.WEIGHTS, "uavmec.format": "UMW1 weight blob (protocol.codec.encode_weights)",
            "uavmec.header_schema": SCHEMA_PREFIX + "WeightsHeader"})
        self._write(Topic.WEIGHTS, s.key, s.payload, s.log_ns, self.clock.now_ns)

    def _foxglove(self, msg: Message, log_ns: int, pub_ns: int) -> None:
        if isinstance(msg, WorldSlot):
            for k, fix in enumerate(foxglove.location_fixes(msg, self.origin, log_ns)):
                self._derived(foxglove.LOCATION_TOPIC.format(k=k), "foxglove.LocationFix", fix, log_ns, pub_ns)
            self._derived(foxglove.SCENE_TOPIC, "foxglove.SceneUpdate",
                          foxglove.scene_update(msg, self.coverage_radius_m, log_ns), log_ns, pub_ns)
        elif isinstance(msg, UrgencyMap):
            self._derived(foxglove.GRID_TOPIC, "foxglove.Grid", foxglove.grid(msg, log_ns), log_ns, pub_ns)

    def _derived(self, topic: str, schema: str, body: dict[str, Any], log_ns: int, pub_ns: int) -> None:
        self.sink.declare(topic, "json", schema, foxglove.schema_bytes(schema), {"uavmec.derived": "true"})
        self.sink.write(topic, json.dumps(body, separators=(",", ":")).encode(), log_ns, pub_ns)
        self.counts[topic] += 1

    def close(self, dropped: int, wall_s: float) -> RecordStats:
        if self._held_weights is not None:
            self._write_weights(self._held_weights)
            self._held_weights = None
        stats = RecordStats(Counter(self.counts), Counter(self.rejected), dropped, self.weights_skipped,
                            self.sink.paths, 0, wall_s)
        self.sink.close(stats.as_metadata())
        stats.bytes = self.sink.bytes_closed
        return stats


class EndOfRun:
    """When a recording of a run is over: after its RunDone, once every service that was seen alive has
    left (and half a second passed for its last samples), or `linger_s` after RunDone at the latest."""

    def __init__(self, linger_s: float, grace_s: float = 0.5) -> None:
        self.linger_s, self.grace_s = linger_s, grace_s
        self.participants: set[str] = set()
        self.done_at: float | None = None
        self.gone_since: float | None = None

    def over(self, done: bool, live: set[str], idle: bool) -> bool:
        live = {s for s in live if not s.startswith(RECORDER)}
        self.participants |= live
        if not done:
            return False
        now = time.monotonic()
        self.done_at = self.done_at or now
        if self.participants & live:
            self.gone_since = None
        elif self.gone_since is None:
            self.gone_since = now
        gone = self.gone_since is not None and now - self.gone_since >= self.grace_s and idle
        return gone or now - self.done_at >= self.linger_s


def record(keys: Keys, endpoints: Endpoints, opts: RecordOptions, stop: threading.Event | None = None,
           on_ready: Callable[[], None] | None = None) -> RecordStats:
    """Record run `keys.run_id` until it is over (RunDone, then every service gone) or `stop` is set.

    The liveliness token `alive/<opts.service>` is declared after the subscription: a twin started
    with `--wait-for recorder` begins the run only once the recorder hears everything.
    """
    stop = stop or threading.Event()
    inbox: Inbox[Sample] = Inbox(opts.max_queue)
    dropped = 0

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal dropped
        if not inbox.offer(Sample(time.time_ns(), str(sample.key_expr), sample.payload.to_bytes())):
            dropped += 1

    t0 = time.monotonic()
    rec = Recorder(keys, opts)
    with Bus(keys, endpoints, opts.service) as bus:
        sub = bus.session.declare_subscriber(keys.all, on_sample)
        bus.watch_liveliness()
        bus.announce()
        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                on_sample(reply.ok)

        bus.session.get(keys.meta, on_reply)  # a late recorder still gets RunMeta from the twin's queryable
        if on_ready is not None:
            on_ready()
        end = EndOfRun(opts.linger_s)
        try:
            while not stop.is_set():
                if (sample := inbox.take(0.1)) is not None:
                    rec.handle(sample)
                rec.sink.tick()
                if end.over(rec.done is not None, bus.live(), inbox.empty()):
                    break
            while (sample := inbox.take()) is not None:  # what already arrived is written
                rec.handle(sample)
        finally:
            sub.undeclare()
            stats = rec.close(dropped, time.monotonic() - t0)
    if dropped:
        log.warning("recorder dropped %d samples (queue full)", dropped)
    return stats


def parse_size(text: str) -> int:
    """'64M', '512k', '2G' or a plain byte count."""
    t = text.strip().upper().removesuffix("B").removesuffix("I")
    mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(t[-1:], 1)
    try:
        n = int(float(t[:-1] if mult > 1 else t) * mult)
    except ValueError:
        raise ValueError(f"not a size: {text!r} (use e.g. 64M, 512K or a byte count)") from None
    if n <= 0:
        raise ValueError(f"size must be > 0, got {text!r}")
    return n
