"""The services' Zenoh shell: sessions, typed publish, bounded inboxes, liveliness, rejection counting.

Zenoh callbacks only copy the payload into a bounded inbox (no decoding, no work: ARCHITECTURE.md §4.6);
the service loop pulls from the inbox, decodes with the one codec and counts what it rejects by
kind. Lock-step publishers use congestion control BLOCK, so nothing is dropped under load.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Generic, NamedTuple, TypeVar

import zenoh
import zenoh.shm

from protocol.codec import ProtocolError, decode, encode
from protocol.keys import Keys
from protocol.messages import Message
from runtime.rejects import Rejects

log = logging.getLogger("uavmec.bus")
SHM_MIN_BYTES = 1 << 20
"""payloads at least this large (weight blobs) use a shared-memory buffer."""
SHM_POOL_BYTES = 64 << 20
M = TypeVar("M", bound=Message)
T = TypeVar("T")


class Inbox(Generic[T]):
    """A bounded FIFO that a Zenoh callback thread can always put into without blocking.

    queue.Queue will not do: a KeyboardInterrupt (Ctrl-C, or the SIGTERM `up` turns into one) that lands inside
    its `get(timeout)` can leave its mutex held for good. Every later put then blocks the callback's thread,
    which zenoh-python runs as a non-daemon Python thread, and the process hangs at exit joining it.
    queue.SimpleQueue is C with no such lock."""

    def __init__(self, maxsize: int) -> None:
        self.maxsize = maxsize
        self._q: queue.SimpleQueue[T] = queue.SimpleQueue()

    def offer(self, item: T) -> bool:
        """Put `item` unless the inbox is full; False: it was dropped."""
        if self._q.qsize() >= self.maxsize:
            return False
        self._q.put(item)
        return True

    def take(self, timeout_s: float | None = None) -> T | None:
        """The oldest item, waiting up to `timeout_s` (None: not at all); None if there is none."""
        try:
            return self._q.get(timeout=timeout_s) if timeout_s is not None else self._q.get_nowait()
        except queue.Empty:
            return None

    def empty(self) -> bool:
        return self._q.empty()


def free_port(host: str = "127.0.0.1") -> int:
    """An unused TCP port on loopback (for a listener we are about to open)."""
    with socket.socket() as s:
        s.bind((host, 0))
        port: int = s.getsockname()[1]
        return port


@dataclass(frozen=True)
class Endpoints:
    """How a session joins the mesh: peer or client mode, listen and connect locators."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)
    """merged into the config (security settings)."""
    connect_timeout_s: float | None = None
    """how long opening a session waits for the `connect` locators (None: it keeps trying, for ever)."""

    def config(self) -> zenoh.Config:
        conf: dict[str, Any] = {
            "mode": self.mode,
            "listen": {"endpoints": list(self.listen)},
            "connect": {"endpoints": list(self.connect)},
            # Loopback meshes: no multicast, no 0.5 s scouting delay (ARCHITECTURE.md §5). Gossip stays on,
            # so peers that all connect to one peer find each other and link directly.
            "scouting": {"multicast": {"enabled": False}, "delay": 0},
        }
        if self.connect:  # a router or peer that is not up yet: keep trying (for connect_timeout_s) at open
            bounded = self.connect_timeout_s is not None
            ms = round(self.connect_timeout_s * 1000) if self.connect_timeout_s is not None else -1
            conf["connect"].update({"timeout_ms": {"router": ms, "peer": ms, "client": ms},
                                    "exit_on_failure": {"router": bounded, "peer": bounded, "client": bounded}})
        _merge(conf, self.extra)
        return zenoh.Config.from_json5(json.dumps(conf))


def open_session(endpoints: Endpoints) -> zenoh.Session:
    """zenoh.open, giving up after `endpoints.connect_timeout_s` with one line naming the endpoints
    (TimeoutError).

    zenoh.open waits in native code (a client's open blocks until its router answers), and a signal
    handler runs only between Python bytecodes: a main thread inside zenoh.open ignored SIGTERM and
    Ctrl-C until it returned. The main thread therefore opens from a helper thread and waits on it
    with an interruptible join, so SIGINT and SIGTERM end a service that is still connecting."""
    try:
        config = endpoints.config()
    except zenoh.ZError as bad:
        raise not_opened(endpoints.listen, endpoints.connect, bad) from bad
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["session"] = zenoh.open(config)
        except BaseException as err:  # handed to the caller
            box["error"] = err

    if threading.current_thread() is threading.main_thread():
        opener = threading.Thread(target=run, name="zenoh-open", daemon=True)
        opener.start()
        while opener.is_alive():
            opener.join(0.2)
    else:
        run()
    err = box.get("error")
    if err is None:
        session: zenoh.Session = box["session"]
        return session
    if (isinstance(err, zenoh.ZError) and endpoints.connect_timeout_s is not None
            and "Unable to connect" in str(err)):
        who = "router" if endpoints.mode == "client" else "router or peer"
        raise TimeoutError(f"no Zenoh {who} answered at {', '.join(endpoints.connect)} within "
                           f"{endpoints.connect_timeout_s:g} s (is it running? is the locator right?)") from err
    if isinstance(err, zenoh.ZError):  # a locator it cannot bind or parse, a port in use, a bad config
        raise not_opened(endpoints.listen, endpoints.connect, err) from err
    raise err


def not_opened(listen: Iterable[str], connect: Iterable[str], err: BaseException, what: str = "a session"
               ) -> ValueError:
    """One line: the endpoints, and zenoh's reason without the Rust source locations it carries."""
    where = ", ".join([*(f"listen {e}" for e in listen), *(f"connect {e}" for e in connect)])
    reason = re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", str(err)).strip()
    return ValueError(f"Zenoh could not open {what} ({where or 'no endpoints'}): {reason}")


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> None:
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v)
        else:
            base[k] = v


class Inbound(NamedTuple):
    """A raw sample as it arrived."""

    key: str
    payload: bytes


class Bus:
    """One service's Zenoh session with a single bounded inbox for every subscription.

    `subscribe(key)` routes samples into the inbox; `poll()` returns them in arrival order;
    `decode(item, cls)` parses one or counts its rejection (and returns None).
    """

    def __init__(self, keys: Keys, endpoints: Endpoints, service: str, *, inbox_size: int = 100_000) -> None:
        self.keys = keys
        self.service = service
        self.session = open_session(endpoints)
        self.inbox: Inbox[Inbound] = Inbox(inbox_size)
        self.rejects = Rejects(service, log)
        self.rejected = self.rejects.counts
        self.dropped = 0
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._shm: Any = None
        self._subscribers: list[Any] = []
        self._tokens: list[Any] = []
        self._live: set[str] = set()
        self._live_news: Inbox[tuple[bool, str]] = Inbox(1 << 20)
        """(alive, service) from the liveliness callback, applied to _live by whoever reads it (no lock: see Inbox)."""
        self.started = time.monotonic()

    # -- lifecycle -------------------------------------------------------------------------------
    def close(self) -> None:
        for t in self._tokens:
            try:
                t.undeclare()
            except zenoh.ZError:
                pass
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- publish ---------------------------------------------------------------------------------
    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            # express: no batching delay (lock-step is a chain of small messages, latency is everything)
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                 reliability=zenoh.Reliability.RELIABLE, express=True)
            self._publishers[key] = pub
        return pub

    def publish(self, key: str, msg: Message) -> None:
        self.publisher(key).put(encode(msg))

    def publish_bytes(self, key: str, payload: bytes) -> None:
        """Publish raw bytes; large payloads go through a shared-memory buffer (zero-copy for
        subscribers on this host, an ordinary transfer for the others)."""
        pub = self.publisher(key)
        if len(payload) >= SHM_MIN_BYTES:
            buf = self._shm_buffer(len(payload))
            if buf is not None:
                buf[0:len(payload)] = payload
                pub.put(buf)
                return
        pub.put(payload)

    def _shm_buffer(self, n: int) -> Any:
        if self._shm is None and os.environ.get("UAVMEC_SHM", "on").lower() in ("0", "off", "no", "false"):
            self._shm = False  # e.g. in containers: each has its own /dev/shm, and the pool is locked memory
        if self._shm is None:
            try:
                self._shm = zenoh.shm.ShmProvider.default_backend(SHM_POOL_BYTES)
            except Exception as err:  # no /dev/shm, or SHM disabled in this build
                log.info("no shared memory for large payloads (%s): sending them over the link", err)
                self._shm = False
        if self._shm is False or n > SHM_POOL_BYTES // 2:
            return None
        try:  # reclaim buffers every subscriber has released; never block: fall back to a plain put
            return self._shm.alloc(n, zenoh.shm.GarbageCollect(zenoh.shm.Defragment()))
        except Exception:
            return None

    # -- subscribe -------------------------------------------------------------------------------
    def subscribe(self, key: str) -> None:
        """Route samples of `key` (a key expression) into the inbox."""

        def on_sample(sample: zenoh.Sample) -> None:
            item = Inbound(str(sample.key_expr), sample.payload.to_bytes())  # one copy, out of Zenoh's buffer
            if not self.inbox.offer(item):
                self.dropped += 1

        self._subscribers.append(self.session.declare_subscriber(key, on_sample))

    def poll(self, timeout_s: float) -> Inbound | None:
        return self.inbox.take(timeout_s)

    def decode(self, item: Inbound, cls: type[M]) -> M | None:
        """The message, or None after counting (and logging once per kind) why it was rejected."""
        try:
            return decode(item.payload, cls)
        except ProtocolError as err:
            self.reject(err.kind, f"{item.key}: {err}")
            return None

    def reject(self, kind: str, detail: str) -> None:
        """Count a rejected input; the first of each kind is logged."""
        self.rejects.add(kind, detail)

    # -- liveliness ------------------------------------------------------------------------------
    def announce(self, service: str | None = None) -> None:
        """Declare this service's liveliness token (after its subscribers, so a peer that sees the
        token knows it will receive what it publishes next)."""
        self._tokens.append(self.session.liveliness().declare_token(self.keys.alive(service or self.service)))

    def watch_liveliness(self) -> None:
        """Track which services are alive (tokens under alive/*)."""
        prefix = self.keys.root + "/alive/"

        def on_token(sample: zenoh.Sample) -> None:
            self._live_news.offer((sample.kind == zenoh.SampleKind.PUT, str(sample.key_expr)[len(prefix):]))

        self._subscribers.append(self.session.liveliness().declare_subscriber(self.keys.alive_all, on_token,
                                                                               history=True))

    def present(self, timeout_s: float = 2.0) -> set[str]:
        """The services whose liveliness tokens exist now (asked of the network, not the watch)."""
        prefix = self.keys.root + "/alive/"
        names = set()
        for reply in self.session.liveliness().get(self.keys.alive_all, timeout=timeout_s):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr)[len(prefix):])
        return names

    def live(self) -> set[str]:
        while (news := self._live_news.take()) is not None:
            alive, name = news
            if alive:
                self._live.add(name)
            else:
                self._live.discard(name)
        return set(self._live)

    def wait_live(self, names: Iterable[str], timeout_s: float, on_wait: Callable[[set[str]], None] | None = None
                  ) -> set[str]:
        """Block until every name is alive or the timeout passes; returns the missing ones."""
        want = set(names)
        deadline = time.monotonic() + timeout_s
        while True:
            missing = want - self.live()
            if not missing or time.monotonic() >= deadline:
                return missing
            if on_wait is not None:
                on_wait(missing)
            time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))

    def uptime_s(self) -> float:
        return time.monotonic() - self.started
