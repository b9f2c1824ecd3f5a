"""Real-time load benchmark (issue 8): `uavmec up --realtime` with K agents on this machine.

Starts a Zenoh router and `uavmec up --realtime --connect <router>`, and watches the run from a
client session of its own: the arrival of every collection (twin -> agent k) and of the telemetry
that reports the allocation applied (agent k, same slot). Prints
- slot-deadline misses: telemetry later than one slot (tau / speed) after its collection, or never;
  and slots served with the safe fallback allocation (the cloud's answer came too late);
- end-to-end latency collection -> allocation applied, percentiles;
- memory (RSS) of every process of the run, first and last sample and the maximum.

Run: python bench/bench_realtime.py --uavs 32 --slots 600 [--speed 1] [--policy dqn]
     (a 30-minute soak: --slots 3600 --speed 1, at tau = 0.5 s). No assertions: it prints figures.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import zenoh

from protocol.codec import ProtocolError, decode
from protocol.messages import AgentTelemetry
from uavmec.bus import Endpoints, free_port
from uavmec.launcher import uavmec_command


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def run_pids(tag: str) -> dict[int, str]:
    """Processes whose command line carries the run's tag, with a short name."""
    found = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            argv = (p / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [a.decode(errors="replace") for a in argv if a]
        if tag in words and len(words) > 1:
            sub = next((w for w in words if w in ("twin", "cloud", "agent", "up", "router")), "?")
            ident = words[words.index("--id") + 1] if "--id" in words else ""
            found[int(p.name)] = f"{sub}{ident}"
    return found


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uavs", type=int, default=32)
    ap.add_argument("--slots", type=int, default=600)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--policy", default="dqn")
    ap.add_argument("--sample-s", type=float, default=5.0, help="memory sampling period")
    args = ap.parse_args()
    tau = 0.5 / args.speed
    out = Path(tempfile.mkdtemp(prefix="bench-rt-"))
    locator = f"tcp/127.0.0.1:{free_port()}"
    run_id = f"bench-{out.name[-6:]}"
    router = subprocess.Popen([*uavmec_command(), "router", "--listen", locator], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    collect_t: dict[tuple[int, int], float] = {}
    tel_t: dict[tuple[int, int], float] = {}
    fallbacks = 0
    lock = threading.Lock()

    def on_collect(s: zenoh.Sample) -> None:
        parts = str(s.key_expr).split("/")
        try:
            slot = json.loads(s.payload.to_bytes())["slot"]
        except (ValueError, KeyError):
            return
        with lock:
            collect_t.setdefault((slot, int(parts[3])), time.monotonic())

    def on_tel(s: zenoh.Sample) -> None:
        nonlocal fallbacks
        try:
            m = decode(s.payload.to_bytes(), AgentTelemetry)
        except ProtocolError:
            return
        with lock:
            tel_t.setdefault((m.slot, m.uav_id), time.monotonic())
            fallbacks += m.alloc_source == "fallback"

    memory: dict[str, list[float]] = defaultdict(list)
    session = zenoh.open(Endpoints(mode="client", connect=(locator,)).config())
    subs = [session.declare_subscriber(f"uavmec/{run_id}/uav/*/collect", on_collect),
            session.declare_subscriber(f"uavmec/{run_id}/uav/*/telemetry", on_tel)]
    cmd = [*uavmec_command(), "up", "--uavs", str(args.uavs), "--slots", str(args.slots), "--policy", args.policy,
           "--realtime", "--speed", str(args.speed), "--connect", locator, "--run-id", run_id, "--out", str(out),
           "--no-pictures", "--quiet"]
    t0 = time.monotonic()
    up = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while up.poll() is None:
            for pid, name in run_pids(run_id).items():
                mb = rss_mb(pid)
                if mb is not None:
                    memory[name].append(mb)
            time.sleep(args.sample_s)
        stdout, stderr = up.communicate()
    finally:
        if up.poll() is None:
            up.kill()
        router.terminate()
        router.wait(10)
        del subs
        session.close()
    if up.returncode != 0:
        print(stderr[-3000:], file=sys.stderr)
        return 1
    wall = time.monotonic() - t0
    expected = [(t, k) for t in range(args.slots) for k in range(args.uavs)]
    lat = np.array([tel_t[x] - collect_t[x] for x in expected if x in tel_t and x in collect_t]) * 1e3
    missing = sum(1 for x in expected if x not in tel_t)
    late = int((lat > tau * 1e3).sum())
    print(f"K={args.uavs} slots={args.slots} speed={args.speed} (tau/speed = {tau * 1e3:.0f} ms) policy={args.policy}: "
          f"wall {wall:.0f} s; {stdout.strip()}")
    print(f"deadline misses: {late} late + {missing} missing of {len(expected)} slot-UAV pairs "
          f"({100 * (late + missing) / len(expected):.2f} %); fallback allocations {fallbacks}")
    if len(lat):
        p = np.percentile(lat, [50, 90, 99, 99.9])
        print(f"latency collection -> allocation applied: p50 {p[0]:.1f} ms, p90 {p[1]:.1f} ms, p99 {p[2]:.1f} ms, "
              f"p99.9 {p[3]:.1f} ms, max {lat.max():.1f} ms")
    for name in sorted(memory):
        v = memory[name]
        print(f"rss {name:>8}: first {v[0]:7.1f} MB, last {v[-1]:7.1f} MB, max {max(v):7.1f} MB ({len(v)} samples)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
