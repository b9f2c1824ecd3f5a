"""UDP shell around the simulated flight controllers: each behaves like an autopilot's `udpin` port.

Socket layout: **one UDP socket per vehicle**, vehicle k on `base_port + k` (base 14540 by default,
so k = 1 listens on 14541, the PX4-SITL style; `base_port = 0` gives every vehicle an ephemeral port,
read back from `ports`). Why not one shared socket demultiplexed by target_system:

* it is the topology of a real fleet: every autopilot is its own endpoint, so an agent points at
  "vehicle k's address" and nothing changes when that address is a real autopilot;
* the telemetry destination is learned per vehicle, as an autopilot's `udpin` learns its peer: the
  address of a datagram that held a valid (and, with signing, authenticated) message. Messages
  without a target (HEARTBEAT) need no demultiplexing rule. Unlike a bare `udpin`, every peer heard
  within `peer_timeout_s` keeps getting telemetry (up to `max_peers`), so a MAVSDK or QGC session
  pointed straight at a vehicle port does not steal its agent's stream;
* a flood or garbage on one vehicle's port does not touch the others' parsers or signing state.

K <= 250 sockets is well inside the default descriptor limit; one `selectors` loop serves them all.

Ground station: `gcs=("HOST", PORT)` (CLI `--gcs udpout:HOST:PORT`) opens one more socket that sends
every vehicle's telemetry there, forwards the agents' own datagrams (their HEARTBEATs) as a MAVLink
router would, and accepts the GCS's messages: each goes to the controller whose system id it names
(to every controller when it names none; commands are ACKed back to the GCS; a
SET_POSITION_TARGET_LOCAL_NED for vehicle k flies vehicle k). With a signing key, GCS messages must be
signed with it too.

Nothing here raises on network input: garbage counts in `bad_packets`; send failures (no listener,
ICMP port unreachable reported on the next call) count in `send_errors`.
"""

from __future__ import annotations

import argparse
import json
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from types import FrameType, TracebackType
from typing import NamedTuple

import numpy as np

from core.config import Scenario
from protocol import mavlink as pm
from protocol.mavlink.addresses import Address, split_udp_spec
from twin.flight_controller import FlightControllerBank, TelemetryRates

DEFAULT_BASE_PORT = 14540
_MAX_DATAGRAM = 65535


def parse_udp_address(spec: str) -> Address:
    """'udpout:HOST:PORT', 'udp:HOST:PORT' or 'HOST:PORT' -> (HOST, PORT) (the prefix is ignored)."""
    return split_udp_spec(spec)[1]


class VehiclePorts(NamedTuple):
    """Where the twin's simulated flight controllers listen (`--mavlink`)."""

    host: str
    base_port: int
    """vehicle k listens on base_port + k (0: every vehicle on an ephemeral port); unused with `ports`."""
    ports: dict[int, int] | None
    """explicit system id k -> port, for k = 1..K."""


def parse_vehicle_ports(spec: str, count: int) -> VehiclePorts:
    """`udp:HOST:BASE` (vehicle k on BASE + k; 0: ephemeral) or `udp:HOST:P1,P2,...,PK` (one port per vehicle).

    `udpin:` or no prefix mean the same: the vehicles listen like an autopilot's udpin port.
    """
    s = spec
    for prefix in ("udpin:", "udp:"):
        if s.startswith(prefix):
            s = s[len(prefix):]
            break
    host, sep, ports = s.rpartition(":")
    parts = ports.split(",")
    if not sep or not host or not all(p.isdigit() and 0 <= int(p) <= 65535 for p in parts):
        raise ValueError(f"--mavlink expects udp:HOST:BASE_PORT or udp:HOST:P1,...,PK, got {spec!r}")
    if len(parts) == 1:
        base = int(parts[0])
        if base and base + count > 65535:
            raise ValueError(f"--mavlink base port {base} + {count} vehicles is past 65535")
        return VehiclePorts(host, base, None)
    if len(parts) != count:
        raise ValueError(f"--mavlink lists {len(parts)} ports for {count} vehicles")
    explicit = {k: int(p) for k, p in enumerate(parts, start=1)}
    if len(set(explicit.values())) != count or 0 in explicit.values():
        raise ValueError(f"--mavlink ports must be distinct and non-zero, got {spec!r}")
    return VehiclePorts(host, 0, explicit)


def free_udp_ports(count: int, host: str = "127.0.0.1") -> list[int]:
    """`count` distinct UDP ports free on `host` right now (for a launcher about to start a twin)."""
    socks: list[socket.socket] = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind((host, 0))
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


class MavlinkEndpoint:
    """Vehicle k's flight controller on UDP port `base_port + k` (or ephemeral), optional GCS forwarding.

    Call `poll(now_s)` to take in datagrams and `send_telemetry(now_s)` to stream what is due;
    the twin advances `bank` itself. `serve` runs the three in real time for a standalone twin.
    """

    def __init__(self, bank: FlightControllerBank, *, host: str = "127.0.0.1", base_port: int = DEFAULT_BASE_PORT,
                 ports: Mapping[int, int] | None = None, gcs: Address | None = None,
                 signing_key: bytes | None = None, peer_timeout_s: float = 10.0,
                 max_peers: int = 4, clock: Callable[[], float] = time.monotonic) -> None:
        self.bank = bank
        self._clock = clock  # peer liveness is wall time: the twin's clock may run faster (lock-step mode)
        self.peer_timeout_s = peer_timeout_s
        self.max_peers = max_peers
        self.host = host
        self._selector = selectors.DefaultSelector()
        self._sockets: dict[int, socket.socket] = {}
        self.ports: dict[int, int] = {}
        """system id k -> the UDP port vehicle k listens on."""
        self._peers: dict[int, dict[Address, float]] = {}
        self.bad_packets = 0
        self.send_errors = 0
        self.datagrams_in = 0
        self.datagrams_out = 0
        self.gcs = gcs
        self.gcs_packets_in = 0
        self._gcs_sock: socket.socket | None = None
        self._gcs_mav = pm.new_mavlink(pm.GCS_SYSTEM_ID, 0)
        if signing_key is not None:
            pm.enable_signing(self._gcs_mav, signing_key, sign_outgoing=False)
        try:
            for fc in bank:
                k = fc.system_id
                port = ports[k] if ports is not None else (0 if base_port == 0 else base_port + k)
                sock = self._open((host, port))
                self._sockets[k] = sock
                self.ports[k] = int(sock.getsockname()[1])
                self._selector.register(sock, selectors.EVENT_READ, k)
            if gcs is not None:
                # Any interface: the GCS may be on another machine even when the vehicles listen on loopback.
                self._gcs_sock = self._open(("0.0.0.0", 0))
                self._selector.register(self._gcs_sock, selectors.EVENT_READ, 0)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _open(addr: Address) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind(addr)
        except BaseException:
            sock.close()
            raise
        return sock

    # ---- in ----------------------------------------------------------------------------------

    def poll(self, now_s: float, timeout_s: float = 0.0) -> int:
        """Handle every datagram waiting (waiting up to `timeout_s` for the first); return how many."""
        handled = 0
        for key, _ in self._selector.select(timeout=max(timeout_s, 0.0)):
            k = int(key.data)
            handled += self._drain(key.fileobj, k, now_s)  # type: ignore[arg-type]
        return handled

    def _drain(self, sock: socket.socket, k: int, now_s: float) -> int:
        n = 0
        while True:
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return n
            except (ConnectionRefusedError, ConnectionResetError):
                # An earlier sendto hit a closed port (ICMP port unreachable, reported here); keep reading.
                self.send_errors += 1
                continue
            except OSError:
                self.send_errors += 1
                return n
            n += 1
            self.datagrams_in += 1
            if k == 0:
                self._from_gcs(data, now_s)
            else:
                self._from_agent(k, data, (str(addr[0]), int(addr[1])), now_s)

    def _from_agent(self, k: int, data: bytes, addr: Address, now_s: float) -> None:
        fc = self.bank.by_system_id(k)
        if fc is None:
            return
        before = fc.bad_packets
        rec = fc.receive_bytes(data, now_s)
        self.bad_packets += fc.bad_packets - before
        if rec.accepted:
            heard = self._peers.setdefault(k, {})
            heard.pop(addr, None)
            heard[addr] = self._clock()  # insertion order = recency
            while len(heard) > self.max_peers:
                del heard[next(iter(heard))]
            self._to_gcs(data)  # router behaviour: the GCS sees the companion too
        for reply in rec.replies:
            self._send(self._sockets[k], reply, addr)
            self._to_gcs(reply)

    def _from_gcs(self, data: bytes, now_s: float) -> None:
        dec = pm.decode(self._gcs_mav, data)
        self.bad_packets += dec.bad + dec.rejected_signature
        self.gcs_packets_in += len(dec.messages)
        for msg in dec.messages:
            # A GCS link is shared by the fleet: a message goes to the vehicle it names (all of them when it
            # names none), so the other vehicles do not count it as addressed to someone else.
            target = int(getattr(msg, "target_system", 0) or 0)
            for fc in self.bank:
                if target and target != fc.system_id:
                    continue
                for reply in fc.handle(msg, now_s):
                    self._to_gcs(pm.encode(fc.mav, reply))

    # ---- out ---------------------------------------------------------------------------------

    def _send(self, sock: socket.socket, data: bytes, addr: Address) -> None:
        try:
            sock.sendto(data, addr)
            self.datagrams_out += 1
        except OSError:
            self.send_errors += 1

    def _to_gcs(self, data: bytes) -> None:
        if self._gcs_sock is not None and self.gcs is not None and data:
            self._send(self._gcs_sock, data, self.gcs)

    @property
    def peers(self) -> dict[int, Address]:
        """system id k -> the address heard last on vehicle k's port (its agent, normally)."""
        return {k: next(reversed(h)) for k, h in self._peers.items() if h}

    def peers_of(self, k: int) -> list[Address]:
        """Every address vehicle k streams to (heard within `peer_timeout_s` of wall time), oldest first."""
        heard = self._peers.get(k, {})
        now = self._clock()
        for addr in [a for a, t in heard.items() if now - t > self.peer_timeout_s]:
            del heard[addr]
        return list(heard)

    def send_telemetry(self, now_s: float, *, due_only: bool = True) -> int:
        """Stream each vehicle's due telemetry (one datagram per vehicle) to its peers and the GCS."""
        sent = 0
        for fc in self.bank:
            k = fc.system_id
            peers = self.peers_of(k)
            if not peers and self._gcs_sock is None:
                continue  # nobody listens yet: do not even run the schedule
            data = fc.telemetry_bytes(now_s, due_only=due_only)
            if not data:
                continue
            for peer in peers:
                self._send(self._sockets[k], data, peer)
            self._to_gcs(data)
            sent += 1
        return sent

    # ---- life --------------------------------------------------------------------------------

    def close(self) -> None:
        for sock in [*self._sockets.values(), *([self._gcs_sock] if self._gcs_sock else [])]:
            try:
                self._selector.unregister(sock)
            except (KeyError, ValueError):
                pass
            sock.close()
        self._sockets.clear()
        self._gcs_sock = None
        self._selector.close()

    def __enter__(self) -> MavlinkEndpoint:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def serve(endpoint: MavlinkEndpoint, *, tick_s: float = 0.02, duration_s: float | None = None,
          stop: threading.Event | None = None, clock: Callable[[], float] = time.monotonic) -> None:
    """Real-time loop: take datagrams, fly every vehicle by the elapsed wall time, stream telemetry.

    Runs until `stop` is set or `duration_s` has passed. The clock starts at 0 (time_boot_ms).
    """
    t0 = clock()
    last = 0.0
    while True:
        now = clock() - t0
        if (stop is not None and stop.is_set()) or (duration_s is not None and now >= duration_s):
            return
        endpoint.poll(now, timeout_s=tick_s)
        now = clock() - t0
        endpoint.bank.advance(now - last, now)
        last = now
        endpoint.send_telemetry(now)


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone simulated fleet: `python -m twin.mavlink_endpoint --count 3 --gcs udpout:127.0.0.1:14550`.

    Prints one JSON line `{"ports": {k: port}, ...}` on stdout once listening, then serves until
    SIGTERM/SIGINT or `--duration`.
    """
    from core.kinematics import start_positions
    from core.terrain import optimal_altitude_m

    p = argparse.ArgumentParser(prog="python -m twin.mavlink_endpoint", description=main.__doc__)
    p.add_argument("--count", type=int, default=Scenario().fleet.count, help="number of vehicles K")
    p.add_argument("--host", default="127.0.0.1", help="address the vehicles' sockets bind to")
    p.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, help="vehicle k listens on base+k; 0: ephemeral")
    p.add_argument("--gcs", default=None, help="udpout:HOST:PORT of a ground station to stream to")
    p.add_argument("--signing-key", default=None, help="key file (32 raw bytes or 64 hex chars): sign and verify")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--seed", type=int, default=0, help="seed of the start positions")
    p.add_argument("--alt", type=float, default=None, help="start altitude, m (default: urban optimum h*)")
    p.add_argument("--position-hz", type=float, default=TelemetryRates().position_hz)
    args = p.parse_args(argv)

    scn = Scenario().with_(fleet={"count": args.count})
    key = pm.load_key(args.signing_key) if args.signing_key else None
    bank = FlightControllerBank.from_scenario(scn, signing_key=key,
                                              rates=TelemetryRates(position_hz=args.position_hz))
    alt = args.alt if args.alt is not None else optimal_altitude_m("urban", scn.fleet.coverage_radius_m)
    bank.teleport(start_positions(args.count, scn.area, np.random.default_rng(args.seed)), alt)
    gcs = parse_udp_address(args.gcs) if args.gcs else None
    stop = threading.Event()

    def _stop(_sig: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    with MavlinkEndpoint(bank, host=args.host, base_port=args.base_port, gcs=gcs, signing_key=key) as ep:
        print(json.dumps({"ports": ep.ports, "host": args.host, "gcs": args.gcs}), flush=True)
        serve(ep, duration_s=args.duration, stop=stop)
        print(json.dumps({"bad_packets": ep.bad_packets, "send_errors": ep.send_errors,
                          "datagrams_in": ep.datagrams_in, "datagrams_out": ep.datagrams_out}), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
