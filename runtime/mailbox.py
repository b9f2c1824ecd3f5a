"""Sorting a service's inbox: decoded messages filed by (topic, slot or step, UAV), checked on arrival.

A service never acts on arrival order: it asks for "the telemetry of slot t from UAV k" and waits
until it is there. Inputs are rejected (counted by kind on the bus) when they do not decode, name a
UAV the run does not have, disagree with their key, repeat an entry filed and not yet finished
(taken or not), or come for a slot or step the service has already finished; weight blobs, when
they repeat the newest version heard or are older than it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

from protocol.codec import ProtocolError, decode_weights
from protocol.keys import Topic
from protocol.messages import Message, WeightsHeader, message_of
from runtime.bus import Bus, Inbound


class Route(NamedTuple):
    """How to file one topic: its message type and the field that indexes it (None: latest only)."""

    cls: type[Message]
    by: str | None


Routes = dict[str, str | None]
"""The topics a service files (Topic members, or `health/<service>`), each with the message field that
indexes it ('slot', 'step'; None: the latest only). Each topic's message type is the protocol's."""


def _route(topic: str, by: str | None) -> Route:
    cls = message_of(topic)
    if cls is None:
        raise ValueError(f"{topic!r} is not a JSON topic of a run")
    return Route(cls, by)


class Weights(NamedTuple):
    header: WeightsHeader
    payload: bytes | memoryview


class Mailbox:
    """Files messages of the routed topics; `wait` pumps the inbox until a condition holds."""

    def __init__(self, bus: Bus, routes: Routes, uavs: int) -> None:
        self.bus = bus
        self.routes: dict[str, Route] = {t: _route(t, by) for t, by in routes.items()}
        self.uavs = uavs
        self.box: dict[str, dict[tuple[int, int], Message]] = {t: {} for t in routes}
        # Entries taken out of the box but not yet done with: a repeat of one is a duplicate still
        # (filed again it would run `on_message` again, e.g. count a collection's bits twice).
        self.taken: dict[str, set[tuple[int, int]]] = {t: set() for t in routes}
        self.latest: dict[str, Message] = {}
        self.floor: dict[str, int] = dict.fromkeys(routes, 0)
        self.weights: Weights | None = None
        self.weights_heard = -1
        """the newest weights version filed from the subscription (the cloud publishes each once, in order)."""
        self.on_message: Callable[[str, Message], None] | None = None

    def set_uavs(self, uavs: int) -> None:
        self.uavs = uavs

    # -- filing ----------------------------------------------------------------------------------
    def pump(self, timeout_s: float) -> bool:
        """Process one inbox item (waiting up to timeout_s); False if none came."""
        item = self.bus.poll(timeout_s)
        if item is None:
            return False
        self.file(item)
        return True

    def file(self, item: Inbound) -> None:
        keys = self.bus.keys
        topic = keys.topic_of(item.key)
        if topic == Topic.WEIGHTS:
            self._file_weights(item)
            return
        route = self.routes.get(topic)
        if route is None:
            return
        msg = self.bus.decode(item, route.cls)
        if msg is None:
            return
        uav = getattr(msg, "uav_id", -1)
        key_uav = keys.uav_of(item.key)
        if key_uav is not None and key_uav != uav:
            self.bus.reject("spoofed", f"{item.key} carries uav_id {uav}")
            return
        if uav >= self.uavs:
            self.bus.reject("unknown_uav", f"{item.key}: uav {uav} but the run has {self.uavs}")
            return
        if route.by is None:
            self.latest[topic] = msg
        else:
            idx = int(getattr(msg, route.by))
            if idx < self.floor[topic]:
                self.bus.reject("stale", f"{topic} {route.by} {idx} is already done")
                return
            slot = self.box[topic]
            if (idx, uav) in slot or (idx, uav) in self.taken[topic]:
                self.bus.reject("duplicate", f"{topic} {route.by} {idx} uav {uav} repeated")
                return
            slot[(idx, uav)] = msg
        if self.on_message is not None:
            self.on_message(topic, msg)

    def _file_weights(self, item: Inbound) -> None:
        try:
            header, payload = decode_weights(item.payload)
        except ProtocolError as err:
            self.bus.reject(err.kind, f"{item.key}: {err}")
            return
        if header.version <= self.weights_heard:
            kind = "duplicate" if header.version == self.weights_heard else "stale"
            self.bus.reject(kind, f"{item.key}: weights v{header.version}, v{self.weights_heard} heard already")
            return
        self.weights_heard = header.version
        # The newest version may have come another way already (an agent asks for the weights at start).
        if self.weights is None or header.version > self.weights.header.version:
            self.weights = Weights(header, payload)

    # -- asking ----------------------------------------------------------------------------------
    def get(self, topic: str, index: int, uav: int = -1) -> Any:
        return self.box[topic].get((index, uav))

    def have(self, topic: str, index: int, uavs: list[int]) -> bool:
        box = self.box[topic]
        return all((index, u) in box for u in uavs)

    def take(self, topic: str, index: int, uav: int = -1) -> Any:
        """Remove the entry from the box; repeats of it stay refused until `done_with` its index."""
        msg = self.box[topic].pop((index, uav), None)
        if msg is not None:
            self.taken[topic].add((index, uav))
        return msg

    def done_with(self, topic: str, index: int) -> None:
        """Entries of `topic` up to `index` are finished: drop them, and reject late ones from now on."""
        self.floor[topic] = max(self.floor[topic], index + 1)
        box = self.box[topic]
        for key in [k for k in box if k[0] <= index]:
            del box[key]
        self.taken[topic] = {k for k in self.taken[topic] if k[0] > index}

    def wait(self, ready: Callable[[], bool], timeout_s: float, *, idle: Callable[[], None] | None = None) -> bool:
        """Pump until `ready()` or the timeout; `idle` runs between polls (liveliness changes etc.)."""
        deadline = time.monotonic() + timeout_s
        while not ready():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.pump(min(left, 0.05))
            if idle is not None:
                idle()
        return True

    def drain(self) -> None:
        """File everything already in the inbox without waiting."""
        while self.pump(0.0):
            pass
