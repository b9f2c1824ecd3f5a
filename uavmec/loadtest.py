"""Real-time load measurement (issue 8): `uavmec up --realtime` with K agents on this machine.

Starts a Zenoh router and `uavmec up --realtime --connect <router>`, and watches the run from a
client session of its own: the arrival of every collection (twin -> agent k) and of the telemetry
that reports the allocation applied (agent k, same slot). Measures
- slot-deadline misses: telemetry later than one slot (tau / speed) after its collection, or never;
  and slots served with the safe fallback allocation (the cloud's answer came too late);
- end-to-end latency collection -> allocation applied, percentiles;
- memory (RSS) of every process of the run, sampled every `sample_s`.
Used by bench/bench_realtime.py (figures) and the opt-in soak test (bounds).
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from protocol.codec import ProtocolError, decode
from protocol.messages import AgentTelemetry
from runtime.bus import Endpoints, free_port
from uavmec.launcher import uavmec_command


@dataclass
class LoadFigures:
    uavs: int
    slots: int
    speed: float
    policy: str
    up_args: tuple[str, ...] = ()
    wall_s: float = 0.0
    returncode: int = 0
    stdout: str = ""
    stderr: str = ""
    late: int = 0
    missing: int = 0
    fallbacks: int = 0
    latency_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    late_slots: list[int] = field(default_factory=list)
    """the slot of every late or missing slot-UAV pair."""
    memory_mb: dict[str, list[float]] = field(default_factory=dict)
    """RSS samples per process (twin, cloud, agent0.., up, router)."""
    summary: dict[str, object] = field(default_factory=dict)

    @property
    def pairs(self) -> int:
        return self.uavs * self.slots

    @property
    def miss_share(self) -> float:
        return (self.late + self.missing) / self.pairs

    def lines(self) -> list[str]:
        tau = 0.5 / self.speed
        out = [f"K={self.uavs} slots={self.slots} speed={self.speed} (tau/speed = {tau * 1e3:.0f} ms) "
               f"policy={self.policy} {' '.join(self.up_args)}: wall {self.wall_s:.0f} s; {self.stdout.strip()}",
               f"deadline misses: {self.late} late + {self.missing} missing of {self.pairs} slot-UAV pairs "
               f"({100 * self.miss_share:.2f} %); fallback allocations {self.fallbacks}; "
               f"train steps {self.summary.get('train_steps', 0)}"]
        if self.late_slots:  # where in the path step (5 slots; weights come at its start) the misses fall
            phase = np.bincount(np.asarray(self.late_slots) % 5, minlength=5)
            out.append(f"misses by slot of the path step: {phase.tolist()}")
        lat = self.latency_ms
        if len(lat):
            p = np.percentile(lat, [50, 90, 99, 99.9])
            out.append(f"latency collection -> allocation applied: p50 {p[0]:.1f} ms, p90 {p[1]:.1f} ms, "
                       f"p99 {p[2]:.1f} ms, p99.9 {p[3]:.1f} ms, max {lat.max():.1f} ms")
        for name in sorted(self.memory_mb):
            v = self.memory_mb[name]
            out.append(f"rss {name:>8}: first {v[0]:7.1f} MB, last {v[-1]:7.1f} MB, max {max(v):7.1f} MB "
                       f"({len(v)} samples)")
        return out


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


def measure(uavs: int, slots: int, out: Path, *, speed: float = 1.0, policy: str = "dqn",
            sample_s: float = 5.0, up_args: tuple[str, ...] = ()) -> LoadFigures:
    """Run `uavmec up --realtime` through a router of its own and measure it (see the module doc)."""
    fig = LoadFigures(uavs, slots, speed, policy, up_args)
    locator = f"tcp/127.0.0.1:{free_port()}"
    run_id = f"load-{time.time_ns() % 10**9}"
    router = subprocess.Popen([*uavmec_command(), "router", "--listen", locator], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    collect_t: dict[tuple[int, int], float] = {}
    tel_t: dict[tuple[int, int], float] = {}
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
        try:
            m = decode(s.payload.to_bytes(), AgentTelemetry)
        except ProtocolError:
            return
        with lock:
            tel_t.setdefault((m.slot, m.uav_id), time.monotonic())
            fig.fallbacks += m.alloc_source == "fallback"

    memory: dict[str, list[float]] = defaultdict(list)
    session = zenoh.open(Endpoints(mode="client", connect=(locator,)).config())
    subs = [session.declare_subscriber(f"uavmec/{run_id}/uav/*/collect", on_collect),
            session.declare_subscriber(f"uavmec/{run_id}/uav/*/telemetry", on_tel)]
    cmd = [*uavmec_command(), "up", "--uavs", str(uavs), "--slots", str(slots), "--policy", policy,
           "--realtime", "--speed", str(speed), "--connect", locator, "--run-id", run_id, "--out", str(out),
           "--no-pictures", "--quiet", *up_args]
    t0 = time.monotonic()
    up = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while up.poll() is None:
            for pid, name in run_pids(run_id).items():
                mb = rss_mb(pid)
                if mb is not None:
                    memory[name].append(mb)
            time.sleep(sample_s)
        fig.stdout, fig.stderr = up.communicate()
    finally:
        if up.poll() is None:
            up.kill()
        router.terminate()
        router.wait(10)
        del subs
        session.close()
    fig.returncode, fig.wall_s, fig.memory_mb = up.returncode, time.monotonic() - t0, dict(memory)
    if up.returncode == 0:
        fig.summary = json.loads((out / "summary.json").read_text())
    tau = 0.5 / speed
    expected = [(t, k) for t in range(slots) for k in range(uavs)]
    timed = [x for x in expected if x in tel_t and x in collect_t]
    fig.latency_ms = np.array([tel_t[x] - collect_t[x] for x in timed]) * 1e3
    fig.missing = sum(1 for x in expected if x not in tel_t)
    fig.late = int((fig.latency_ms > tau * 1e3).sum())
    fig.late_slots = sorted([x[0] for x in expected if x not in tel_t]
                            + [x[0] for x, ms in zip(timed, fig.latency_ms, strict=True) if ms > tau * 1e3])
    return fig
