"""`uavmec replay`: a recording published again over Zenoh, on its own keys, at its own pace.

Every recorded run channel (topic `uavmec/<run>/...`; not the derived Foxglove views) is published
with the recorded payload, spaced by the recorded log times divided by `speed` (`inf`: as fast as the
link takes them). `run_id` republishes under another run id (RunMeta's run_id follows). The replay
declares the liveliness token `alive/replay` while it publishes and answers RunMeta queries, so a
ground station, `uavmec record` or `uavmec up`'s monitor joining it sees an ordinary run; with
`wait_for` it starts only once those services (e.g. `recorder`) are alive.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from protocol.codec import ProtocolError, decode, encode
from protocol.keys import Keys, Topic
from protocol.messages import RunMeta
from runtime.bus import Bus, Endpoints
from uavmec.recording import RecordingError, open_recording

log = logging.getLogger("uavmec.replay")
SERVICE = "replay"


@dataclass(frozen=True)
class ReplayOptions:
    speed: float = 1.0
    """recorded seconds per wall second; math.inf: no pacing."""
    run_id: str | None = None
    """republish under this run id (None: the recorded one)."""
    wait_for: tuple[str, ...] = ()
    join_timeout_s: float = 120.0


@dataclass
class ReplayStats:
    messages: int
    wall_s: float
    recorded_s: float


def replay(paths: Sequence[Path], endpoints: Endpoints, opts: ReplayOptions,
           stop: threading.Event | None = None) -> ReplayStats:
    if not opts.speed > 0:
        raise ValueError("--speed must be > 0 (inf: as fast as possible)")
    stop = stop or threading.Event()
    rec = open_recording(paths)
    src = rec.run_id()
    if src is None:
        raise RecordingError(f"{rec.paths[0]} holds no uavmec run")
    dst = opts.run_id or src
    src_root, keys = f"uavmec/{src}/", Keys(dst)
    meta_payload: bytes | None = None
    n = 0
    t_first: int | None = None
    t_last = 0
    with Bus(keys, endpoints, SERVICE) as bus:
        bus.watch_liveliness()

        def on_query(query: object) -> None:
            if meta_payload is not None:
                query.reply(keys.meta, meta_payload)  # type: ignore[attr-defined]

        queryable = bus.session.declare_queryable(keys.meta, on_query)
        bus.announce()
        missing = bus.wait_live(opts.wait_for, opts.join_timeout_s)
        if missing:
            raise TimeoutError(f"replay: {sorted(missing)} never appeared within {opts.join_timeout_s:.0f} s")
        wall0 = time.monotonic()
        for r in rec.records():
            if stop.is_set():
                break
            if not r.topic.startswith(src_root):
                continue
            key = keys.root + "/" + r.topic[len(src_root):]
            data = r.data
            if keys.topic_of(key) == Topic.META:
                data = _renamed_meta(data, dst)
                meta_payload = data
            if t_first is None:
                t_first = r.log_ns
            t_last = max(t_last, r.log_ns)
            if not _pace(wall0 + (r.log_ns - t_first) / 1e9 / opts.speed, stop):
                break
            bus.publish_bytes(key, data)
            n += 1
        wall = time.monotonic() - wall0
        del queryable
        time.sleep(0.3)  # let the last samples leave before the session (and its token) goes
    return ReplayStats(n, wall, (t_last - (t_first or t_last)) / 1e9)


def _pace(due: float, stop: threading.Event) -> bool:
    """Wait until the monotonic time `due` (inf speed: due is the start); False if stopped meanwhile."""
    delay = due - time.monotonic()
    return not (delay > 0 and stop.wait(delay))


def _renamed_meta(data: bytes, run_id: str) -> bytes:
    try:
        meta = decode(data, RunMeta)
    except ProtocolError:
        return data
    if meta.run_id == run_id:
        return data
    import msgspec

    return encode(msgspec.structs.replace(meta, run_id=run_id))
