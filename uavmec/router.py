"""`uavmec router`: a Zenoh router in a Python process (no zenohd binary is needed)."""

from __future__ import annotations

import json
import logging
import signal
import threading
from pathlib import Path
from typing import Any

import zenoh

from runtime.bus import _merge, not_opened
from uavmec.preflight import check_endpoint_syntax, read_json_object

log = logging.getLogger("uavmec.router")


def router_config(listen: list[str], extra: dict[str, Any] | None = None) -> zenoh.Config:
    conf: dict[str, Any] = {"mode": "router", "listen": {"endpoints": listen},
                            "scouting": {"multicast": {"enabled": False}, "delay": 0}}
    _merge(conf, extra or {})
    return zenoh.Config.from_json5(json.dumps(conf))


def serve_router(listen: list[str], config_json: Path | None = None) -> int:
    """Run a router until SIGINT/SIGTERM."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    extra = read_json_object("--config-json", config_json) if config_json is not None else None
    check_endpoint_syntax(listen, ())
    try:
        session = zenoh.open(router_config(listen, extra))
    except zenoh.ZError as err:  # a port in use, an address this host does not have
        raise not_opened(listen, (), err, "the router") from err
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with session:
        log.info("router %s listening on %s", session.zid(), ", ".join(listen))
        print(f"router listening on {', '.join(listen)}", flush=True)
        stop.wait()
    return 0
