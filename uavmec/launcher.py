"""`uavmec up`: the distributed runtime on this machine, one process per service.

Starts the twin, the cloud and K agents with the same command lines a user would type
(`uavmec agent --id k ...`), watches the run over Zenoh (progress, and the run's log rebuilt from
its messages), writes the same files as `uavmec sim`, and stops every process at the end or on
Ctrl-C. By default the processes are router-less Zenoh peers on loopback: this process listens, the
others connect to it and find each other (gossip); `--connect` joins an existing router instead.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

from tqdm import tqdm

from core.config import Scenario, save_scenario
from protocol.keys import Topic, health_topic
from runtime.bus import Bus, Endpoints, free_port
from runtime.lifeline import PARENT_ENV
from runtime.mailbox import Mailbox
from runtime.service import CONNECT_TIMEOUT_S
from uavmec.monitor import RunAssembler
from uavmec.options import RunOptions
from uavmec.preflight import check_up, error_lines
from uavmec.runlog import distributed_identity, summarize, write_outputs
from uavmec.secure import OBSERVER, Profile, service_users, write_profile

log = logging.getLogger("uavmec.up")
MAX_RESTARTS = 3
"""per agent or cloud and run."""
RESTARTABLE = ("cloud", "agent-")
"""the services `up` starts again when they die (the twin is not: it cannot resume a run)."""


@dataclass(frozen=True)
class UpOptions:
    run: RunOptions
    out: Path
    run_id: str = ""
    connect: tuple[str, ...] = ()
    realtime: bool = False
    speed: float = 1.0
    pictures: bool = True
    extra_args: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """more arguments per service ('twin', 'cloud', 'agent'), e.g. MAVLink or recording options."""
    record: Path | None = None
    timeout_s: float = 3600.0
    answer_timeout_s: float = 120.0
    """lock-step: how long each service waits for an answer before going on without it."""
    mavlink: bool = True
    """agents fly through the twin's simulated flight controllers over MAVLink (UDP on loopback)."""
    gcs: str | None = None
    """udpout:HOST:PORT of a ground station that gets every vehicle's MAVLink."""
    mavlink_key: Path | None = None
    """MAVLink 2 signing key file for the twin and every agent."""
    agent_args: tuple[tuple[str, ...], ...] = ()
    """more arguments for agent i alone (agent_args[i]), e.g. its flight controller's address."""
    weights_every: int = 1
    """path steps between the cloud's weight broadcasts."""
    checkpoint_every: int = 50
    """path steps between the cloud's crash checkpoints (OUT/cloud.ckpt; a restarted cloud resumes from it)."""
    connect_timeout_s: float = CONNECT_TIMEOUT_S
    """how long `up` and each service wait for the `connect` locators before giving up."""
    secure: bool = False
    """the secure profile (uavmec.secure): a router with authentication and access control on
    loopback, every service a client with its own credentials, MAVLink signing on."""


def seconds_since_start() -> float:
    """Seconds since this process started (Linux: from /proc, so the interpreter's own start-up and imports
    count), or since this module was imported: elsewhere, and where the process is older than that by 3 s or
    more. Then it began as something else that exec'd Python: `bash -c "pip install ... && uavmec up"` runs its
    last command in the shell's own process, whose start the install would otherwise count (and the imports
    before this module's, about half a second, go uncounted)."""
    imported = time.monotonic() - _IMPORTED
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        process = time.clock_gettime(time.CLOCK_BOOTTIME) - ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return imported
    return process if process - imported < 3.0 else imported


_IMPORTED = time.monotonic()


def uavmec_command() -> list[str]:
    """How to run `uavmec` here: the console script beside this interpreter, else `python -m`."""
    script = Path(sys.executable).with_name("uavmec")
    if script.exists():
        return [str(script)]
    found = shutil.which("uavmec")
    return [found] if found else [sys.executable, "-m", "uavmec.cli"]


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes]
    log_file: IO[bytes]
    log_start: int = 0
    """where this process's part of the log begins (a restarted service appends to its log)."""


def service_commands(opts: UpOptions, scn_path: Path, k: int, endpoint_args: list[list[str]]) -> dict[str, list[str]]:
    """The command line of every service (what a user would type)."""
    run_id = ["--run-id", opts.run_id]
    mode = ["--realtime", "--speed", str(opts.speed)] if opts.realtime else []
    mode += ["--answer-timeout", str(opts.answer_timeout_s)]
    r = opts.run
    twin = ["twin", *run_id, "--config", str(scn_path), "--slots", str(r.slots), "--policy", r.policy,
            "--alloc", r.alloc, *mode, *endpoint_args[0]]
    twin.append("--learn" if r.learn else "--eval")
    cloud = ["cloud", *run_id, *mode, *endpoint_args[1], "--checkpoint", str(opts.out / "cloud.ckpt"),
             "--checkpoint-every", str(opts.checkpoint_every), "--weights-every", str(opts.weights_every)]
    if r.load_model is not None:  # the learned planner's model: the twin names it in RunMeta for the others
        (twin if r.policy == "learned" else cloud).extend(["--load-model", str(r.load_model)])
    if r.save_model is not None:
        cloud += ["--save-model", str(r.save_model)]
    if opts.record is not None:  # the run starts once the recorder hears everything
        twin += ["--wait-for", "recorder"]
    cmds = {"twin": twin + list(opts.extra_args.get("twin", ())),
            "cloud": cloud + list(opts.extra_args.get("cloud", ()))}
    for i in range(k):
        cmds[f"agent-{i}"] = ["agent", "--id", str(i), *run_id, *mode, *endpoint_args[2 + i],
                              *opts.extra_args.get("agent", ()),
                              *(opts.agent_args[i] if i < len(opts.agent_args) else ())]
    if opts.record is not None:
        cmds["recorder"] = ["record", "--out", str(opts.record), *run_id, "--quiet", *endpoint_args[2 + k]]
    return cmds


def with_mavlink(opts: UpOptions, k: int) -> UpOptions:
    """Add the MAVLink arguments: a free loopback UDP port per vehicle for the twin (`--mavlink`), each
    agent's `--fc` pointing at its vehicle, `--gcs` for the twin, `--mavlink-key` for all."""
    if not opts.mavlink and opts.gcs is None:
        return opts
    from twin.mavlink_endpoint import free_udp_ports

    key = ("--mavlink-key", str(opts.mavlink_key)) if opts.mavlink_key is not None else ()
    ports = free_udp_ports(k)
    twin = ["--mavlink", "udp:127.0.0.1:" + ",".join(str(p) for p in ports), *key]
    if opts.gcs is not None:
        twin += ["--gcs", opts.gcs]
    agents = tuple(("--fc", f"udpout:127.0.0.1:{p}", *key) for p in ports) if opts.mavlink else ()
    extra = {**opts.extra_args, "twin": (*opts.extra_args.get("twin", ()), *twin)}
    return replace(opts, extra_args=extra, agent_args=agents or opts.agent_args)


def _endpoints(opts: UpOptions, n: int) -> tuple[Endpoints, list[list[str]]]:
    """This process's endpoints and the endpoint arguments of each of the n services."""
    timeout = ["--connect-timeout", f"{opts.connect_timeout_s:g}"]
    if opts.connect:
        connect = [arg for c in opts.connect for arg in ("--connect", c)]
        args = [[*connect, *timeout] for _ in range(n)]
        return Endpoints(mode="peer", connect=opts.connect, connect_timeout_s=opts.connect_timeout_s), args
    hub = f"tcp/127.0.0.1:{free_port()}"
    # A service listens on a port the OS picks as it binds (:0), at each start: a port picked here and
    # bound later, by a restarted service seconds later, could be taken meanwhile ("Address already in
    # use": the restart failed twice and up gave up).
    return Endpoints(mode="peer", listen=(hub,)), [
        ["--listen", "tcp/127.0.0.1:0", "--connect", hub, *timeout] for _ in range(n)]


def _start(name: str, cmd: list[str], argv: list[str], out: Path, env: dict[str, str], *,
           append: bool = False) -> Child:
    """Start `cmd argv` (argv: the service's own arguments), logging to OUT/logs/<name>.log.

    Each child leads a process group of its own (a Ctrl-C at the terminal reaches `up` alone, which
    stops them in order) and follows this process (runtime.lifeline: it ends when `up` dies, even by
    SIGKILL)."""
    f = open(out / "logs" / f"{name}.log", "ab" if append else "wb")  # closed in stop_children
    start = f.tell()
    proc = subprocess.Popen([*cmd, *argv], stdout=f, stderr=subprocess.STDOUT,
                            env={**env, PARENT_ENV: str(os.getpid())}, start_new_session=True)
    return Child(name, argv, proc, f, start)


@contextlib.contextmanager
def _stopping_on_error(children: list[Child]) -> Iterator[None]:
    try:
        yield
    except BaseException:
        stop_children(children)
        raise


class ServiceFailed(RuntimeError):
    """A service of the run exited with an error and is not started again; the message carries its
    own last error line(s) and its log's path."""


def _mind(children: list[Child], restarts: collections.Counter[str], cmd: list[str], out: Path,
          env: dict[str, str], failures: dict[str, tuple[int, tuple[str, ...]]] | None = None) -> None:
    """A service that failed ends the run, except an agent or the cloud: it is started again (up to
    MAX_RESTARTS times), unless it failed the same way as the last time (same exit code, same error
    line: a restart would only fail again). An agent rejoins at the next path step with the latest
    weights and the twin hands its queue back (twin.ledger); the cloud resumes from its checkpoint at
    the next path step."""
    failures = {} if failures is None else failures
    for i, c in enumerate(children):
        if c.proc.poll() in (None, 0):
            continue
        code, path = c.proc.returncode, out / "logs" / f"{c.name}.log"
        c.log_file.flush()
        said = tuple(error_lines(path, since=c.log_start))
        why = f"{c.name} exited with code {code}" + (": " + " / ".join(said) if said else "") + f" (log: {path})"
        again = said and failures.get(c.name) == (code, said)
        if again:
            raise ServiceFailed(f"{why}; it failed the same way twice, so it is not started again")
        if not c.name.startswith(RESTARTABLE) or restarts[c.name] >= MAX_RESTARTS:
            raise ServiceFailed(why)
        failures[c.name] = (code, said)
        restarts[c.name] += 1
        log.warning("%s exited with code %s: restarting it (%d)%s", c.name, code, restarts[c.name],
                    "; it said: " + " / ".join(said) if said else "")
        c.log_file.close()
        children[i] = _start(c.name, cmd, c.argv, out, env, append=True)


def _run_over(asm: RunAssembler, mail: Mailbox, services: list[Child], opts: UpOptions, deadline: float) -> bool:
    """True when the run is over though incomplete: the twin's books came and every service has ended,
    so no more telemetry can come (said once). Past the deadline: TimeoutError, with what is missing."""
    if asm.done is not None and all(c.proc.poll() is not None for c in services):
        mail.pump(0.5)  # what is still in flight
        if not asm.complete(every_telemetry=not opts.realtime):
            log.warning("the services ended without the telemetry of %s", asm.describe_unheard())
        return True
    if time.monotonic() > deadline:
        missing = f" (no telemetry yet of {asm.describe_unheard()})" if asm.done is not None else ""
        raise TimeoutError(f"run did not finish within {opts.timeout_s:.0f} s{missing}")
    return False


def _secure(opts: UpOptions, k: int) -> tuple[UpOptions, dict[str, list[str]], Profile | None]:
    """The secure profile's files (OUT/secure), the router to start first, and the options that use them."""
    if not opts.secure:
        return opts, {}, None
    profile = write_profile(opts.out / "secure", k)
    locator = f"tcp/127.0.0.1:{free_port()}"
    router = ["router", "--listen", locator, "--config-json", str(profile.router_config)]
    return (replace(opts, connect=(locator,), mavlink_key=opts.mavlink_key or profile.mavlink_key),
            {"router": router}, profile)


def stop_children(children: list[Child], grace_s: float = 5.0) -> None:
    """SIGINT, then SIGTERM, then SIGKILL, each after a grace period, to each child's process group.
    A second interrupt meanwhile (Ctrl-C again, SIGTERM) skips to SIGKILL."""
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            alive = [c for c in children if c.proc.poll() is None]
            if not alive:
                break
            for c in alive:
                _signal_group(c, sig)
            deadline = time.monotonic() + grace_s
            while time.monotonic() < deadline and any(c.proc.poll() is None for c in alive):
                time.sleep(0.05)
    finally:  # also on KeyboardInterrupt: nothing outlives `up`
        for c in children:
            if c.proc.poll() is None:
                _signal_group(c, signal.SIGKILL)
        for c in children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=grace_s)
            c.log_file.close()


def _signal_group(c: Child, sig: int) -> None:
    """`sig` to the child's process group (its own, start_new_session), else to the child alone."""
    try:
        os.killpg(c.proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        with contextlib.suppress(ProcessLookupError):
            c.proc.send_signal(sig)


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM ends `up` as Ctrl-C does (KeyboardInterrupt: its children are stopped), main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def preflight(scn: Scenario, opts: UpOptions) -> None:
    """Check what `up` can before it starts anything (`uavmec.preflight.check_up`)."""
    check_up(policy=opts.run.policy, load_model=opts.run.load_model, save_model=opts.run.save_model,
             mavlink_key=opts.mavlink_key, gcs=opts.gcs, record=opts.record, out=opts.out, connect=opts.connect,
             connect_timeout_s=opts.connect_timeout_s, slots=opts.run.slots, uavs=scn.fleet.count)


def checkpoint_bytes(path: Path) -> int:
    """The size on disk of the cloud's crash checkpoint (an append-only log, cloud.ckpt_log)."""
    return path.stat().st_size if path.is_file() else 0


REJECT_MEANS = {"stale": "came after their slot or step was done", "duplicate": "repeats of one already taken"}
"""What the usual kinds of refused input mean, for the console (real time refuses stale inputs under load)."""


def _count(by: dict[str, Any]) -> str:
    return ", ".join(f"{name} {n}" for name, n in sorted(by.items()) if n)


def trouble(summary: dict[str, Any]) -> list[str]:
    """What went wrong in a run, one phrase each, only what is non-zero: fallback slots, deadline misses,
    answers the twin went on without, inputs refused by service, bus drops, restarts."""
    out = []
    if summary.get("fallback_slots"):
        out.append(f"{summary['fallback_slots']} fallback slots (no allocation in time: the agents' safe rule)")
    if summary.get("deadline_misses"):
        pairs = summary["slots"] * summary["uavs"]
        out.append(f"{summary['deadline_misses']} deadline misses of {pairs} slot-UAV pairs "
                   f"({100 * summary['deadline_misses'] / max(pairs, 1):.2f} %)")
    if summary.get("skipped_answers"):
        out.append(f"{summary['skipped_answers']} answers the twin went on without")
    by_service = summary.get("rejected_inputs", {})
    rejected = {name: sum(kinds.values()) for name, kinds in by_service.items()}
    if any(rejected.values()):
        kinds: collections.Counter[str] = collections.Counter()
        for counts in by_service.values():
            kinds.update(counts)
        said = ", ".join(f"{n} {kind}" + (f" ({REJECT_MEANS[kind]})" if kind in REJECT_MEANS else "")
                         for kind, n in sorted(kinds.items()) if n)
        out.append(f"rejected inputs: {said}; by service {_count(rejected)}")
    if any(summary.get("bus_dropped", {}).values()):
        out.append(f"bus drops: {_count(summary['bus_dropped'])}")
    if any(summary.get("service_restarts", {}).values()):
        out.append(f"restarts: {_count(summary['service_restarts'])}")
    return out


def final_line(summary: dict[str, Any], out: Path) -> str:
    """`up`'s last console line: the run's figures, then what went wrong (if anything) and the size of
    the cloud's checkpoint, OUT/cloud.ckpt (not in summary.json: a report from a recording could not
    know it)."""
    line = (f"{summary['slots']} slots in {summary['wall_s']:.1f} s ({summary['slots_per_s']:.1f} slots/s) over "
            f"{summary['uavs'] + 2} processes: mean urgency {summary['mean_urgency']:.2f}, "
            f"mean queue {summary['mean_queue_bits']:.4g} bits")
    said = trouble(summary)
    if said:
        line += "; " + "; ".join(said)
    ckpt = checkpoint_bytes(out / "cloud.ckpt")
    if ckpt:
        line += f"; cloud.ckpt {ckpt / 1e6:.1f} MB"
    return f"{line} -> {out}"


def up(scn: Scenario, opts: UpOptions) -> dict[str, Any]:
    """Run the scenario as separate processes; returns the summary (also written to opts.out).

    Checks its inputs first (`preflight`); SIGTERM stops it as Ctrl-C does, its children with it."""
    preflight(scn, opts)
    with sigterm_interrupts():
        return _up(scn, opts)


def _up(scn: Scenario, opts: UpOptions) -> dict[str, Any]:
    opts = opts if opts.run_id else UpOptions(**{**opts.__dict__, "run_id": f"run-{uuid.uuid4().hex[:8]}"})
    out = opts.out
    (out / "logs").mkdir(parents=True, exist_ok=True)
    scn_path = out / "scenario.toml"
    save_scenario(scn, scn_path)
    k = scn.fleet.count
    opts, first, profile = _secure(opts, k)
    opts = with_mavlink(opts, k)
    mine, endpoint_args = _endpoints(opts, k + 2 + (opts.record is not None))
    users = service_users(k)  # twin, cloud, agent-0.., observer (the recorder): endpoint_args' order
    if profile is not None:
        endpoint_args = [[*a, "--zenoh-config", str(profile.client_config(u))] for a, u in zip(endpoint_args, users,
                                                                                                strict=False)]
        mine = replace(mine, mode="client", extra=profile.client_extra(OBSERVER))
    from protocol.keys import Keys

    keys = Keys(opts.run_id)
    t0 = time.perf_counter()
    cmd = uavmec_command()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # The secure profile's router first: a client session (this one) opens only once it is up.
    children: list[Child] = [_start(name, cmd, argv, out, env) for name, argv in first.items()]
    restarts: collections.Counter[str] = collections.Counter()
    failures: dict[str, tuple[int, tuple[str, ...]]] = {}
    with _stopping_on_error(children), Bus(keys, mine, "launcher") as bus:
        mail = Mailbox(bus, {Topic.WORLD_SLOT: "slot", Topic.TELEMETRY: "slot",
                             Topic.DONE: None, Topic.URGENCY_MAP: None,
                             **{health_topic(s): None for s in users}}, k)
        asm = RunAssembler(opts.run.slots, k, scn.slot_s / opts.speed if opts.realtime else None)
        bar = tqdm(total=opts.run.slots, disable=not opts.run.progress, unit="slot", desc=f"up {opts.run.policy}")

        first_slot: list[float] = []

        def on_message(topic: str, msg: Any) -> None:
            asm.on_message(topic, msg)
            if topic == Topic.WORLD_SLOT:
                if not first_slot:  # start-up, the services' imports and joining included
                    first_slot.append(seconds_since_start())
                    tqdm.write(f"first slot {first_slot[0]:.1f} s after up started")
                bar.update(max(0, msg.slot + 1 - bar.n))
            mail.box[topic].clear()  # the assembler keeps what it needs

        mail.on_message = on_message
        for key in (keys.world_slot, keys.uav("*", "telemetry"), keys.done, keys.urgency_map, keys.health_all):
            bus.subscribe(key)
        bus.watch_liveliness()
        try:
            for name, argv in service_commands(opts, scn_path, k, endpoint_args).items():
                children.append(_start(name, cmd, argv, out, env))
            deadline = time.monotonic() + opts.timeout_s
            while not asm.complete(every_telemetry=not opts.realtime):
                mail.pump(0.1)
                _mind(children, restarts, cmd, out, env, failures)
                if _run_over(asm, mail, [c for c in children if c.name not in first], opts, deadline):
                    break
            # Let the services finish (the cloud saves its model) before stopping them; a restarted
            # one that has not joined yet (no token) has nothing to finish.
            end = time.monotonic() + 60.0
            while any(c.proc.poll() is None and (not restarts[c.name] or c.name in bus.live())
                      for c in children if c.name not in first) and time.monotonic() < end:
                mail.pump(0.05)  # the services' final Health reports (rejected inputs) arrive meanwhile
        finally:
            bar.close()
            stop_children(children)
    wall = time.perf_counter() - t0
    lg, books = asm.result()
    meta = distributed_identity(scn, opts.run.policy, opts.run.alloc, opts.run.learn,
                                "realtime" if opts.realtime else "lockstep", opts.run_id)
    summary = summarize(lg, books, meta, wall)
    summary.update(asm.service_figures())  # agent restarts show as agent_rejoins (the twin counts them)
    if restarts:  # only `up` knows (a report from a recording has the rest)
        summary["service_restarts"] = dict(sorted(restarts.items()))
    grid = asm.urgency_map.grid() if asm.urgency_map is not None else None
    import numpy as np

    write_outputs(out, lg, summary, grid if grid is not None else np.zeros((1, 1)),
                  (scn.area.width_m, scn.area.height_m), pictures=opts.pictures)
    lg.save_npz(out / "runlog.npz")
    return summary
