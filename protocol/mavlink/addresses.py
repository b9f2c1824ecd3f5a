"""MAVLink UDP connection strings, as MAVProxy and pymavlink write them: [udpin:|udpout:|udp:]HOST:PORT."""

from __future__ import annotations

Address = tuple[str, int]
"""(host, port) of a UDP socket."""
UDP_PREFIXES = ("udpin:", "udpout:", "udp:")


def split_udp_spec(spec: str) -> tuple[str, Address]:
    """'udpin:HOST:PORT' -> ('udpin:', (HOST, PORT)); the prefix is '' when there is none.

    ValueError, naming the expected form, for anything else (a port outside 0..65535 included)."""
    prefix = next((p for p in UDP_PREFIXES if spec.startswith(p)), "")
    host, sep, port = spec[len(prefix):].rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"expected [udpin:|udpout:|udp:]HOST:PORT with a port in 0..65535, got {spec!r}")
    return prefix, (host, int(port))
