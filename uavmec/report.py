"""`uavmec report`: a run's outputs rebuilt from its MCAP recording alone.

The recording's WorldSlot, AgentTelemetry, UrgencyMap and RunDone messages go through the same
`RunAssembler` the live launcher uses, and the same `summarize` / `write_outputs`, so summary.json
(apart from its wall-clock keys), timeseries.csv, urgency_map.npz and the pictures equal the live
run's. wall_s is the span of the recording from the run's start (RunMeta) to its last clock or books.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from protocol.codec import ProtocolError, decode
from protocol.keys import Keys, Topic, agent_service, health_topic
from protocol.messages import (
    HEALTH_PREFIX,
    AgentTelemetry,
    Health,
    Message,
    RunDone,
    RunMeta,
    UrgencyMap,
    WorldSlot,
    message_of,
)
from uavmec.monitor import RunAssembler
from uavmec.recording import Recording, RecordingError, open_recording
from uavmec.runlog import distributed_identity, summarize, write_outputs

log = logging.getLogger("uavmec.report")
_WANTED = frozenset({Topic.META, Topic.WORLD_SLOT, Topic.TELEMETRY, Topic.DONE, Topic.URGENCY_MAP})
"""What a report reads of a recording (besides every service's Health)."""


def summary_meta(meta: RunMeta) -> dict[str, Any]:
    """The run's description in summary.json, as the launcher writes it, from the run's RunMeta."""
    from runtime.service import scenario_of

    scn = scenario_of(meta)
    return distributed_identity(scn, meta.policy, meta.alloc, meta.learn, meta.mode, meta.run_id)


def report(paths: Sequence[Path], out: Path, *, pictures: bool = True) -> dict[str, Any]:
    """Write summary.json, timeseries.csv, urgency_map.npz, runlog.npz (and the pictures) into `out`."""
    rec = open_recording(paths)
    run_id = rec.run_id()
    if run_id is None:
        raise RecordingError(f"{rec.paths[0]} holds no uavmec run")
    keys = Keys(run_id)
    meta: RunMeta | None = None
    msgs: list[tuple[str, Message, int]] = []
    for r in rec.records():
        if not r.topic.startswith(keys.root + "/"):
            continue
        topic = keys.topic_of(r.topic)
        cls = message_of(topic) if topic in _WANTED or topic.startswith(HEALTH_PREFIX) else None
        if cls is None:
            continue
        try:
            msg = decode(r.data, cls)
        except ProtocolError as err:
            log.warning("report skips %s at %d: %s", r.topic, r.log_ns, err)
            continue
        if isinstance(msg, RunMeta):
            meta = meta or msg
        else:
            msgs.append((topic, msg, r.log_ns))
    if meta is None:
        raise RecordingError(f"{rec.paths[0]} has no RunMeta for run {run_id!r} (was it recorded from the start?)")
    return _write(rec, meta, msgs, out, pictures)


def _write(rec: Recording, meta: RunMeta, msgs: list[tuple[str, Message, int]], out: Path,
           pictures: bool) -> dict[str, Any]:
    from runtime.service import scenario_of

    asm = RunAssembler(meta.slots, meta.uavs)
    last_ns = meta.started_unix_ns
    # The assembler files messages by topic as the launcher hands them over (its health reports too,
    # where this RunAssembler keeps them).
    file = getattr(asm, "on_message", None)
    services = {health_topic(s) for s in ("twin", "cloud", *(agent_service(k) for k in range(meta.uavs)))}
    for topic, msg, log_ns in msgs:
        if isinstance(msg, Health) and topic not in services:  # the launcher hears these services' only
            continue
        if isinstance(msg, WorldSlot | RunDone):
            last_ns = max(last_ns, log_ns)
        if file is not None:
            file(topic, msg)
        elif isinstance(msg, WorldSlot):
            asm.on_world(msg)
        elif isinstance(msg, AgentTelemetry):
            asm.on_telemetry(msg)
        elif isinstance(msg, RunDone):
            asm.on_done(msg)
        elif isinstance(msg, UrgencyMap):
            asm.on_map(msg)
    if asm.last_slot < 0:
        raise RecordingError(f"{rec.paths[0]} holds no slot of run {meta.run_id!r}")
    lg, books = asm.result()
    summary = summarize(lg, books, summary_meta(meta), (last_ns - meta.started_unix_ns) / 1e9)
    summary.update(asm.service_figures())
    if rec.truncated or asm.done is None:
        summary["recording_incomplete"] = True
    scn = scenario_of(meta)
    grid = asm.urgency_map.grid() if asm.urgency_map is not None else np.zeros((1, 1))
    write_outputs(out, lg, summary, grid, (scn.area.width_m, scn.area.height_m), pictures=pictures)
    lg.save_npz(out / "runlog.npz")
    return summary
