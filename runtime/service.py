"""What the twin, cloud and agent services share: options, the run's metadata, health reports."""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import zenoh

from core.config import ConfigError, Scenario, scenario_from_dict
from protocol.codec import ProtocolError, decode, encode
from protocol.messages import BUS_DROPPED, Health, RunMeta
from runtime.bus import Bus, Endpoints

log = logging.getLogger("uavmec.service")
CONNECT_TIMEOUT_S = 30.0
"""how long a service waits for its --connect locators (a router, a peer) before it gives up."""


@dataclass(frozen=True)
class ServiceOptions:
    """How a service joins a run."""

    run_id: str = "default"
    endpoints: Endpoints = field(default_factory=Endpoints)
    realtime: bool = False
    """False: lock-step (a slot advances when every live participant has answered)."""
    speed: float = 1.0
    """real-time mode: simulated seconds per wall second."""
    join_timeout_s: float = 120.0
    """how long to wait for the run's other services to appear."""
    answer_timeout_s: float = 120.0
    """lock-step: how long a live participant may take to answer before it is skipped for that slot."""
    wait_for: tuple[str, ...] = ()
    """twin: more services whose liveliness tokens the run waits for before it starts (e.g. `recorder`)."""
    map_every: int = 4
    """twin: publish the urgency map every this many path steps (0: only at the end); viewers, recordings."""
    planner_model: Path | None = None
    """agent, cloud (--policy learned): this host's copy of the run's planner model, instead of the path
    the twin read (RunMeta.model names a file on the twin's host)."""
    model_candidates: tuple[Path, ...] = ()
    """files this host may hold the run's model in (the packaged one), tried when neither is here."""


class ServiceError(RuntimeError):
    """A service cannot run (its peers never came, the run's metadata is missing...)."""


def serve_meta(bus: Bus, meta: RunMeta, on_ask: Callable[[str], None] | None = None) -> object:
    """Answer queries on the run's meta key (late joiners: agents, cloud, recorders); `on_ask` hears
    the asker's service name (fetch_meta sends it as the query's attachment)."""
    payload = encode(meta)

    def on_query(query: zenoh.Query) -> None:
        if on_ask is not None and query.attachment is not None:
            on_ask(query.attachment.to_bytes().decode("utf-8", "replace"))
        query.reply(bus.keys.meta, payload)

    return bus.session.declare_queryable(bus.keys.meta, on_query)


def fetch_meta(bus: Bus, timeout_s: float) -> RunMeta:
    """Ask for the run's metadata until the twin answers; ServiceError after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in bus.session.get(bus.keys.meta, timeout=1.0, attachment=bus.service):
            if reply.ok is None:
                continue
            try:
                return decode(reply.ok.payload.to_bytes(), RunMeta)
            except ProtocolError as err:
                bus.reject(err.kind, f"run meta: {err}")
        time.sleep(0.1)
    raise ServiceError(f"no twin answered for run {bus.keys.run_id!r} within {timeout_s:.0f} s "
                       f"(is `uavmec twin --run-id {bus.keys.run_id}` running and reachable?)")


def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def with_local_model(meta: RunMeta, opts: ServiceOptions) -> RunMeta:
    """`meta` with `model` naming this host's copy of the run's planner model (--policy learned):
    `opts.planner_model` if given, else the twin's path when that file is here too, else the first of
    `opts.model_candidates` with the run's SHA-256 (the packaged model, installed elsewhere on the twin's
    host). ServiceError, one line, when this host has no copy of it."""
    if meta.policy != "learned":
        return meta
    want = meta.model_sha256
    if opts.planner_model is not None:
        got = _sha256(opts.planner_model)
        if got is None:
            raise ServiceError(f"--planner-model {opts.planner_model}: cannot read it")
        if want and got != want:
            raise ServiceError(f"--planner-model {opts.planner_model}: not the run's model (SHA-256 {got[:12]}..., "
                               f"the run's {want[:12]}...): give a copy of the file the twin read")
        return msgspec.structs.replace(meta, model=str(opts.planner_model))
    if Path(meta.model).is_file():
        return meta
    for path in opts.model_candidates:
        if want and _sha256(path) == want:
            log.info("the run's planner model %s is not on this host: using %s (same SHA-256)", meta.model, path)
            return msgspec.structs.replace(meta, model=str(path))
    raise ServiceError(f"the run's planner model {meta.model} is not on this host: give --planner-model FILE "
                       f"(a copy of it, SHA-256 {want[:12]}...)")


def scenario_of(meta: RunMeta) -> Scenario:
    """The scenario a RunMeta carries."""
    import tomllib

    try:
        return scenario_from_dict(tomllib.loads(meta.scenario_toml))
    except (tomllib.TOMLDecodeError, ConfigError) as err:
        raise ServiceError(f"the run's scenario is invalid: {err}") from err


def publish_health(bus: Bus, counters: dict[str, int]) -> None:
    """The service's Health: inputs it refused by kind, its own counters and its bus's drops."""
    bus.publish(bus.keys.health(bus.service), Health(service=bus.service, uptime_s=bus.uptime_s(),
                                                   rejected=dict(bus.rejected),
                                                   counters={**counters, BUS_DROPPED: bus.dropped}))
