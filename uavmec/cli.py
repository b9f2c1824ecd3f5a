"""uavmec: a digital twin of UAV base stations as flying edge servers (after Wan, Lu, Fan, Letaief).

Each command is a thin shell over the library (docs/ARCHITECTURE.md §4.6); the model, equation by
equation with its parameters and their sources, is docs/MODEL.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from core.choices import ALLOCATOR_NAMES, DEFAULT_POLICY, POLICIES
from core.config import ConfigError, Scenario, load_scenario
from runtime.service import CONNECT_TIMEOUT_S, ServiceError, ServiceOptions

if TYPE_CHECKING:
    from runtime.bus import Bus, Endpoints


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """The arguments `uavmec sim` and `uavmec up` share (the scenario and the run)."""
    p.add_argument("--config", type=Path, help="scenario TOML file (defaults: the paper's scenario)")
    add_profile_arg(p)
    p.add_argument("--uavs", type=int, help="K, number of UAVs (default 9)")
    p.add_argument("--slots", type=int, default=10_000, help="system slots to run (default 10000)")
    p.add_argument("--sight", type=int, choices=(2, 3), help="observation cell side: 2 (M=168) or 3 (M=252)")
    p.add_argument("--policy", choices=POLICIES, default=DEFAULT_POLICY,
                   help=f"path planner (default {DEFAULT_POLICY}: the shipped learned planner, flown as shipped "
                        "unless --learn; dqn: the paper's, learning online unless --eval)")
    p.add_argument("--alloc", choices=ALLOCATOR_NAMES, default="lyapunov")
    p.add_argument("--V", type=float, help="Lyapunov penalty weight V, bits^2/W (default 6e9)")
    p.add_argument("--gamma", type=float, help="DQN discount g_disc (default 0.8)")
    p.add_argument("--seed", type=int, help="root seed (default 0)")
    p.add_argument("--out", type=Path, default=Path("runs/latest"), help="output directory")
    p.add_argument("--load-model", type=Path,
                   help="DQN checkpoint to start from (or evaluate with --eval); with --policy learned: a planner "
                        "model file (default: the shipped one)")
    p.add_argument("--save-model", type=Path,
                   help="write the DQN checkpoint (learned: the planner model) here at the end")
    p.add_argument("--eval", action="store_true",
                   help="act greedily, no learning (dqn: needs --load-model; learned: the default)")
    p.add_argument("--learn", action="store_true",
                   help="learned: keep training the shared planner online from the fleet's experience (in `up` "
                        "the cloud's learner), exploring 2 %% of the time; over 10000 slots that flew 6 %% worse at "
                        "K = 9 than the shipped model (docs/planner.md). dqn learns online anyway")
    p.add_argument("--no-alpha-balance", action="store_true", help="alpha = 1/sqrt(t) (the paper's ablation)")
    p.add_argument("--no-pictures", action="store_true", help="skip the PNG pictures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def settle_learning(args: argparse.Namespace) -> None:
    """--eval and --learn of `sim`, `up` and `twin` as one switch (args.eval): dqn learns online unless --eval
    (the paper's protocol); the learned planner flies the shipped model unless --learn (its online learning
    has not yet beaten the model it starts from, docs/planner.md). Resolved into args.eval, which
    `options_from_args` and `cmd_twin` read, so that the paper jobs' code (options.py, under the paper's source
    hash) stays as it is."""
    if not hasattr(args, "learn"):
        return
    if args.learn and args.eval:
        raise ValueError("--learn and --eval contradict each other: give one")
    if args.policy == "learned" and not args.learn:
        args.eval = True


def add_profile_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", metavar="NAME",
                   help="scenario profile: paper (the default) or authors (the authors' simulator: 16 m/s gliding "
                        "UAVs, per-second regional rates, K = 6, V = 1e10; docs/MODEL.md §2.4); a --config file "
                        "may add values but not contradict the profile's")


def config_file(args: argparse.Namespace) -> Path | None:
    """--config, checked: one line naming the flag when it is no readable text file."""
    if args.config is None:
        return None
    path = Path(args.config)
    if not path.is_file():
        raise FileNotFoundError(f"--config {path}: no such file (give a scenario TOML file)")
    try:
        path.read_text()
    except UnicodeDecodeError:
        raise ConfigError(f"--config {path}", "not a text file (give a scenario TOML file)") from None
    return path


def base_scenario(args: argparse.Namespace) -> Scenario:
    """--profile and --config: the scenario before the command-line overrides (core.profiles)."""
    from core.profiles import profile_scenario

    return profile_scenario(getattr(args, "profile", None), config_file(args))


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario file (or defaults) with the command-line overrides applied, validated."""
    scn = base_scenario(args)
    over: dict[str, dict[str, object]] = {}
    if args.uavs is not None:
        over.setdefault("fleet", {})["count"] = args.uavs
    if args.sight is not None:
        over.setdefault("learning", {})["sight_m"] = args.sight
    if args.gamma is not None:
        over.setdefault("learning", {})["discount"] = args.gamma
    if args.no_alpha_balance:
        over.setdefault("learning", {})["alpha_balance"] = False
    if args.V is not None:
        over.setdefault("lyapunov", {})["V"] = args.V
    scn = scn.with_(**over)
    if args.seed is not None:
        scn = scn.with_(seed=args.seed)
    return scn


def cmd_sim(args: argparse.Namespace) -> int:
    from uavmec.simulate import simulate

    summary = simulate(scenario_from_args(args), args)
    print(f"{summary['slots']} slots in {summary['wall_s']:.1f} s ({summary['slots_per_s']:.0f} slots/s): "
          f"mean urgency {summary['mean_urgency']:.2f}, mean queue {summary['mean_queue_bits']:.4g} bits, "
          f"mean power {summary['mean_power_w']:.2f} W -> {args.out}")
    return 0


def add_network_args(p: argparse.ArgumentParser, *, run_id_default: str | None = "default") -> None:
    """How a process joins the Zenoh mesh of a run."""
    p.add_argument("--run-id", default=run_id_default, help="the run's id (its key space uavmec/<run-id>/...)")
    p.add_argument("--connect", action="append", default=[], metavar="LOCATOR",
                   help="Zenoh locator to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=[], metavar="LOCATOR", help="Zenoh locator to listen on")
    p.add_argument("--mode", choices=("auto", "peer", "client"), default="auto",
                   help="Zenoh session mode; auto: peer when --listen is given, else client (routed by the "
                        "router or peer it connects to)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="JSON merged into the Zenoh session configuration (e.g. the secure profile's "
                        "credentials: OUT/secure/<service>.json)")
    p.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S, metavar="S",
                   help=f"seconds to wait for the --connect locators before giving up (default {CONNECT_TIMEOUT_S:g})")


def add_timing_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--realtime", action="store_true", help="a slot every tau/speed of wall time, never waiting")
    p.add_argument("--speed", type=float, default=1.0, help="real time: simulated seconds per wall second")
    p.add_argument("--join-timeout", type=float, default=120.0, help="seconds to wait for the run's services")
    p.add_argument("--answer-timeout", type=float, default=120.0,
                   help="lock-step: seconds a live participant may take to answer")


def add_mavlink_key_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mavlink-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key file (32 raw bytes or 64 hex characters; make one with "
                        "`python -m protocol.mavlink genkey FILE`): sign everything sent, reject unsigned or "
                        "wrongly signed setpoints (default: no signing)")


def add_planner_model_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner-model", type=Path, metavar="FILE",
                   help="--policy learned: this host's copy of the run's planner model (default: the file the "
                        "twin read, if this host has it at that path, else the packaged model if it is that file)")


def service_options(args: argparse.Namespace) -> ServiceOptions:
    if args.speed <= 0:
        raise ValueError("--speed must be > 0")
    from uavmec.planner_model import DEFAULT_MODEL

    return ServiceOptions(run_id=args.run_id, endpoints=_endpoints_of(args),
                          realtime=args.realtime, speed=args.speed, join_timeout_s=args.join_timeout,
                          answer_timeout_s=args.answer_timeout, wait_for=tuple(getattr(args, "wait_for", ())),
                          map_every=getattr(args, "map_every", 4), planner_model=getattr(args, "planner_model", None),
                          model_candidates=(DEFAULT_MODEL,))


def _open_bus(args: argparse.Namespace, service: str, connect_timeout_s: float | None = None
              ) -> tuple[ServiceOptions, Bus]:
    import dataclasses

    from protocol.keys import Keys
    from runtime.bus import Bus

    opts = service_options(args)
    endpoints = opts.endpoints if connect_timeout_s is None else dataclasses.replace(
        opts.endpoints, connect_timeout_s=connect_timeout_s)
    return opts, Bus(Keys(opts.run_id), endpoints, service)


def _service_setup() -> None:
    """Logging and a clean exit on SIGTERM (only a learning cloud imports torch, and sets it up itself)."""
    import logging
    import signal

    level = os.environ.get("UAVMEC_LOG", "INFO").upper()  # e.g. UAVMEC_LOG=debug for message traces
    logging.basicConfig(level=getattr(logging, level, logging.INFO),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)


def cmd_twin(args: argparse.Namespace) -> int:
    from twin.mavlink_bridge import TwinMavlinkOptions
    from twin.service import RunSpec, serve_twin
    from uavmec.planner_model import DEFAULT_MODEL

    if args.fleet_from_autopilots and (args.mavlink or args.gcs):
        raise ValueError("--fleet-from-autopilots follows the real autopilots the agents fly: drop --mavlink and "
                         "--gcs (the twin's simulated flight controllers)")
    from uavmec.preflight import PreflightError, check_udp_url

    PreflightError.raise_if(check_udp_url("--gcs", args.gcs))  # before the service joins the mesh
    _service_setup()  # the world is numpy: importing torch only slowed the twin's start by seconds
    scn = scenario_from_args(args)
    model = (args.load_model or DEFAULT_MODEL) if args.policy == "learned" else None
    spec = RunSpec(slots=args.slots, policy=args.policy, alloc=args.alloc, learn=not args.eval, model=model)
    mavlink = TwinMavlinkOptions(listen=args.mavlink, gcs=args.gcs, key_file=args.mavlink_key)
    opts, bus = _open_bus(args, "twin")
    with bus:
        done = serve_twin(scn, spec, opts, bus, mavlink, follow_vehicles=args.fleet_from_autopilots)
        time.sleep(0.5)  # let the last samples leave before the session closes
    print(f"twin: {done.slots} slots, urgency {done.urgency:.2f}")
    return 0


def cmd_cloud(args: argparse.Namespace) -> int:
    from cloud.service import CloudOptions, serve_cloud

    _service_setup()  # the cloud sets torch up when it builds a learner (CloudOptions.torch_threads)
    _at_least_one(args, "checkpoint_every", "weights_every")
    cloud = CloudOptions(load_model=args.load_model, save_model=args.save_model, checkpoint=args.checkpoint,
                         checkpoint_every=args.checkpoint_every, weights_every=args.weights_every, torch_threads=1)
    opts, bus = _open_bus(args, "cloud")
    with bus:
        serve_cloud(opts, bus, cloud)
        time.sleep(0.3)
    return 0


def cmd_agent(args: argparse.Namespace) -> int:
    from agents.service import AgentMavlinkOptions, serve_agent
    from uavmec.preflight import PreflightError, check_fc_url

    PreflightError.raise_if(check_fc_url(args.fc))  # before the service joins the mesh
    _service_setup()
    mavlink = AgentMavlinkOptions(fc=args.fc, key_file=args.mavlink_key, bring_up=args.bring_up)
    opts, bus = _open_bus(args, f"agent-{args.id}")
    with bus:
        serve_agent(args.id, opts, bus, mavlink)
        time.sleep(0.3)
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from uavmec.router import serve_router

    return serve_router(args.listen or ["tcp/0.0.0.0:7447"], args.config_json)


def cmd_train(args: argparse.Namespace) -> int:
    from cloud.network import configure_torch
    from uavmec.train import cmd_train as train

    configure_torch(1)
    scn = base_scenario(args)
    if args.sight is not None:
        scn = scn.with_(learning={"sight_m": args.sight})
    return train(scn, args)


def cmd_planner_report(args: argparse.Namespace) -> int:
    from cloud.network import configure_torch
    from uavmec.planner_report import cmd_planner_report as report

    configure_torch(1)
    config = config_file(args)
    return report(load_scenario(config) if config else Scenario(), args)


def cmd_up(args: argparse.Namespace) -> int:
    from uavmec.launcher import UpOptions, final_line, up
    from uavmec.options import options_from_args

    if args.speed <= 0:
        raise ValueError("--speed must be > 0")
    _at_least_one(args, "checkpoint_every", "weights_every")
    opts = UpOptions(run=options_from_args(args), out=args.out, run_id=args.run_id or "", connect=tuple(args.connect),
                     realtime=args.realtime, speed=args.speed, pictures=not args.no_pictures, record=args.record,
                     answer_timeout_s=args.answer_timeout, mavlink=not args.no_mavlink, gcs=args.gcs,
                     mavlink_key=args.mavlink_key, secure=args.secure, checkpoint_every=args.checkpoint_every,
                     weights_every=args.weights_every, connect_timeout_s=args.connect_timeout)
    scn = scenario_from_args(args)  # up() and up_with_sitl() check every input before they start anything
    if args.sitl is not None:
        from uavmec.sitl import up_with_sitl

        summary = up_with_sitl(scn, opts, args.sitl, args.sitl_speedup)
    else:
        summary = up(scn, opts)
    print(final_line(summary, args.out))  # with what went wrong, if anything
    return 0


def _at_least_one(args: argparse.Namespace, *names: str) -> None:
    for name in names:
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1")


def _endpoints_of(args: argparse.Namespace) -> Endpoints:
    from runtime.bus import Endpoints
    from uavmec.preflight import check_endpoint_syntax, read_json_object

    config = getattr(args, "zenoh_config", None)
    if not config:  # a config file may bring its own endpoints
        check_endpoint_syntax(args.listen, args.connect)
    mode = args.mode if args.mode != "auto" else ("peer" if args.listen else "client")
    extra = read_json_object("--zenoh-config", config) if config else {}
    return Endpoints(mode=mode, listen=tuple(args.listen), connect=tuple(args.connect), extra=extra,
                     connect_timeout_s=getattr(args, "connect_timeout", CONNECT_TIMEOUT_S))


def _stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (the recorder and replay finish their work cleanly)."""
    import signal

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def cmd_record(args: argparse.Namespace) -> int:
    from protocol.keys import Keys
    from uavmec.preflight import require_writable
    from uavmec.recorder import RecordOptions, parse_size, record

    require_writable("--out", args.out)
    endpoints = _endpoints_of(args)
    _service_setup()
    opts = RecordOptions(out=args.out, split_size=parse_size(args.split_size) if args.split_size else None,
                         chunk_size=parse_size(args.chunk_size), flush_interval_s=args.flush_interval,
                         weights_every=args.weights_every, foxglove=not args.no_foxglove, linger_s=args.linger)
    stop = _stop_on_signals()
    if not args.quiet:
        print(f"recording uavmec/{args.run_id}/** to {args.out}", flush=True)
    stats = record(Keys(args.run_id), endpoints, opts, stop)
    print(f"recorded {sum(stats.messages.values())} messages on {len(stats.messages)} topics, "
          f"{stats.bytes / 1e6:.2f} MB in {len(stats.paths)} file(s) -> {', '.join(map(str, stats.paths))}"
          + (f"; rejected {dict(stats.rejected)}" if stats.rejected else "")
          + (f"; dropped {stats.dropped}" if stats.dropped else ""), flush=True)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from uavmec.recording import recording_paths
    from uavmec.replay import ReplayOptions, replay

    for path in args.recording:  # a missing recording first: it is what a replay is about
        recording_paths(path)
    _service_setup()
    opts = ReplayOptions(speed=args.speed, run_id=args.run_id, wait_for=tuple(args.wait_for),
                         join_timeout_s=args.join_timeout)
    stats = replay(args.recording, _endpoints_of(args), opts, _stop_on_signals())
    print(f"replayed {stats.messages} messages ({stats.recorded_s:.1f} s recorded) in {stats.wall_s:.1f} s")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from uavmec.preflight import require_writable
    from uavmec.report import report

    require_writable("--out", args.out / "summary.json")
    summary = report(args.recording, args.out, pictures=not args.no_pictures)
    print(f"{summary['slots']} slots of run {summary['run_id']}: mean urgency {summary['mean_urgency']:.2f}, "
          f"mean queue {summary['mean_queue_bits']:.4g} bits -> {args.out}")
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    from protocol.schema import export_schemas
    from uavmec.preflight import require_writable

    require_writable("DIR", args.dir / "schema.json")
    paths = export_schemas(args.dir)
    print(f"wrote {len(paths)} schemas to {args.dir}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="uavmec", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("sim", help="run the whole model in one engine (fast, deterministic)")
    add_scenario_args(sim)
    sim.add_argument("--serial", action="store_true",
                     help="allocate in this process too (by default a forked child runs the allocation and "
                          "queues beside the sensors and planners on a multi-core machine: the same numbers)")
    sim.set_defaults(func=cmd_sim)

    tr = sub.add_parser("train", help="train the learned coverage planner offline (or --eval a model)")
    tr.add_argument("--config", type=Path, help="scenario TOML file (defaults: the paper's scenario)")
    add_profile_arg(tr)
    tr.add_argument("--sight", type=int, choices=(2, 3), help="observation cell side (default 3)")
    tr.add_argument("--uavs", default="6,9", help="fleet sizes, episodes alternate over them (default 6,9)")
    tr.add_argument("--seeds", default="100-103", help="training seeds (default 100-103; evaluation uses 0-4)")
    tr.add_argument("--episode-slots", type=int, default=3000, help="system slots per episode (default 3000)")
    tr.add_argument("--steps", type=int, default=8000, help="path steps in all (default 8000)")
    tr.add_argument("--init-seed", type=int, default=0, help="seed of the network, sampling and exploration")
    tr.add_argument("--validation-seeds", default="104,105",
                    help="after training, the trained and the untrained net (zero correction) fly these seeds and "
                         "the better is saved (default 104,105; 'none' keeps the trained net)")
    tr.add_argument("--validation-slots", type=int, default=3000, help="slots per validation run (default 3000)")
    tr.add_argument("--out", type=Path, default=Path("runs/learned.planner"), help="model file to write")
    tr.add_argument("--eval", action="store_true",
                    help="evaluate --load-model (default: the shipped model) greedily against greedy and coordinated")
    tr.add_argument("--load-model", type=Path, help="with --eval: the model file")
    tr.add_argument("--eval-seeds", default="0-4", help="with --eval: seeds (default 0-4)")
    tr.add_argument("--eval-slots", type=int, default=10_000, help="with --eval: slots per run (default 10000)")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_train)

    pr = sub.add_parser("planner-report", help="docs/planner.md: every path policy, K = 6 and 9, 5 seeds (resumable)")
    pr.add_argument("--config", type=Path, help="scenario TOML file (defaults: the paper's scenario)")
    pr.add_argument("--uavs", default="6,9", help="fleet sizes (default 6,9)")
    pr.add_argument("--seeds", default="0-4", help="evaluation seeds (default 0-4)")
    pr.add_argument("--slots", type=int, default=10_000, help="slots per run (default 10000)")
    pr.add_argument("--policies", default="random,greedy,coordinated,prior,dqn,learned", help="comma-separated")
    pr.add_argument("--results", type=Path, default=Path("docs/planner-runs"),
                    help="one JSON per run, kept in the repository (default docs/planner-runs); runs already "
                         "there are not run again")
    pr.add_argument("--out", type=Path, default=Path("docs/planner.md"), help="markdown to write")
    pr.add_argument("--notes", type=Path, default=Path("docs/planner-notes.md"),  # planner_report.DEFAULT_NOTES
                    help="markdown appended after the tables (default docs/planner-notes.md; none if missing)")
    pr.add_argument("--render", action="store_true", help="only rewrite the markdown from the results")
    pr.add_argument("--path-only", action="store_true",
                    help="rules and the learned planner on the path layer alone: the same urgency, ~3x faster, "
                         "no queue or power figures (dqn always runs the whole engine)")
    pr.set_defaults(func=cmd_planner_report)

    upp = sub.add_parser("up", help="run twin, cloud and K agents as separate processes over Zenoh")
    add_scenario_args(upp)
    upp.add_argument("--run-id", help="the run's id (default: a fresh one)")
    upp.add_argument("--connect", action="append", default=[], metavar="LOCATOR",
                     help="join a Zenoh router (tcp/HOST:PORT) instead of the embedded loopback peers")
    upp.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S, metavar="S",
                     help=f"seconds `up` and each service wait for --connect before giving up "
                          f"(default {CONNECT_TIMEOUT_S:g})")
    upp.add_argument("--realtime", action="store_true", help="a slot every tau/speed of wall time, never waiting")
    upp.add_argument("--speed", type=float, default=1.0, help="real time: simulated seconds per wall second")
    upp.add_argument("--answer-timeout", type=float, default=120.0,
                     help="lock-step: seconds every service waits for an answer before going on without it")
    upp.add_argument("--checkpoint-every", type=int, default=50, metavar="STEPS",
                     help="path steps between the cloud's crash checkpoints (OUT/cloud.ckpt; default 50)")
    upp.add_argument("--weights-every", type=int, default=1, metavar="STEPS",
                     help="path steps between the cloud's weight broadcasts (default 1: always the newest)")
    upp.add_argument("--secure", action="store_true",
                     help="secure profile: a router with user/password authentication and access control "
                          "(each service may publish only its own keys), MAVLink signing on; files in OUT/secure")
    upp.add_argument("--no-mavlink", action="store_true",
                     help="agents do not fly through the twin's simulated flight controllers (Zenoh only)")
    upp.add_argument("--gcs", metavar="udpout:HOST:PORT",
                     help="send every vehicle's MAVLink to a ground station (QGroundControl, MAVProxy)")
    add_mavlink_key_arg(upp)
    upp.add_argument("--sitl", type=Path, metavar="ARDUCOPTER",
                     help="fly K ArduCopter SITL vehicles (ArduPilot's build/sitl/bin/arducopter), one per agent, "
                          "each started at its UAV's start position in OUT/sitl/k and stopped at the end; the twin "
                          "follows the vehicles' reported positions (twin --fleet-from-autopilots)")
    upp.add_argument("--sitl-speedup", type=float, default=4.0, metavar="X",
                     help="with --sitl: SITL's --speedup, simulated seconds per wall second (default 4)")
    upp.add_argument("--record", type=Path, metavar="FILE",
                     help="record the run to this MCAP file (a `uavmec record` child; the run waits for it)")
    upp.set_defaults(func=cmd_up)

    tw = sub.add_parser("twin", help="the world service: sensors, channels, slot clock")
    add_scenario_args(tw)
    add_network_args(tw)
    add_timing_args(tw)
    tw.add_argument("--mavlink", metavar="udp:HOST:PORT",
                    help="run a simulated flight controller per UAV: vehicle k (= agent id + 1) listens on "
                         "udp:HOST:BASE+k, or on the k-th port of udp:HOST:P1,...,PK")
    tw.add_argument("--gcs", metavar="udpout:HOST:PORT",
                    help="send every vehicle's MAVLink to a ground station (implies the flight controllers)")
    add_mavlink_key_arg(tw)
    tw.add_argument("--fleet-from-autopilots", action="store_true",
                    help="each UAV is where its agent's autopilot reports it every slot (the agents fly ArduPilot "
                         "or PX4: `agent --fc tcp:...`), not where the kinematic model puts it; lock-step waits "
                         "for every vehicle's report of each slot")
    tw.add_argument("--wait-for", action="append", default=[], metavar="SERVICE",
                    help="also wait for this service's liveliness before the run starts, e.g. recorder (repeatable)")
    tw.add_argument("--map-every", type=int, default=4, metavar="STEPS",
                    help="publish the urgency map every STEPS path steps for viewers (0: only at the end)")
    tw.set_defaults(func=cmd_twin)

    cl = sub.add_parser("cloud", help="the allocator and central learner service")
    add_network_args(cl)
    add_timing_args(cl)
    add_planner_model_arg(cl)
    cl.add_argument("--load-model", type=Path, help="DQN checkpoint to start from")
    cl.add_argument("--save-model", type=Path, help="write the DQN checkpoint at the end")
    cl.add_argument("--checkpoint", type=Path, metavar="FILE",
                    help="crash checkpoint: the learner's state every --checkpoint-every path steps; a cloud "
                         "restarted into the run under way resumes from it")
    cl.add_argument("--checkpoint-every", type=int, default=50, metavar="STEPS",
                    help="path steps between crash checkpoints (default 50)")
    cl.add_argument("--weights-every", type=int, default=1, metavar="STEPS",
                    help="path steps between weight broadcasts (default 1: agents act on the newest weights; "
                         "more: less traffic, actors lag the learner)")
    cl.set_defaults(func=cmd_cloud)

    ag = sub.add_parser("agent", help="one UAV's companion computer")
    ag.add_argument("--id", type=int, required=True, help="UAV index k (0-based; MAVLink system id k+1)")
    add_network_args(ag)
    add_timing_args(ag)
    ag.add_argument("--fc", metavar="udpout:HOST:PORT",
                    help="the UAV's flight controller (the twin's vehicle port, a SITL or a real autopilot in "
                         "guided mode; udpin:HOST:PORT to listen instead): send setpoints over MAVLink 2")
    ag.add_argument("--bring-up", action="store_true",
                    help="--fc is a real autopilot (ArduPilot, PX4; implied by tcp:HOST:PORT, e.g. SITL's "
                         "tcp:127.0.0.1:5760): set its EKF origin, arm it in guided, take off, land at the end")
    add_mavlink_key_arg(ag)
    add_planner_model_arg(ag)
    ag.set_defaults(func=cmd_agent)

    ro = sub.add_parser("router", help="a Zenoh router (for docker-compose and multi-host runs)")
    ro.add_argument("--listen", action="append", default=[], metavar="LOCATOR",
                    help="locator to listen on (default tcp/0.0.0.0:7447)")
    ro.add_argument("--config-json", type=Path, help="extra Zenoh configuration (a JSON object) merged in")
    ro.set_defaults(func=cmd_router)

    rec = sub.add_parser("record", help="record a run's whole key space to MCAP (with Foxglove views)")
    add_network_args(rec)
    rec.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    rec.add_argument("--split-size", metavar="SIZE",
                     help="roll to a new file after SIZE bytes (e.g. 256M): OUT-000.mcap, OUT-001.mcap, ...")
    rec.add_argument("--chunk-size", default="256K", metavar="SIZE", help="uncompressed chunk size (default 256K)")
    rec.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                     help="write the open chunk at least every S seconds (a killed recorder loses at most that)")
    rec.add_argument("--weights-every", type=int, default=10, metavar="N",
                     help="record every Nth weight broadcast, always the first and last (1: all, 0: none)")
    rec.add_argument("--no-foxglove", action="store_true", help="no derived Foxglove channels")
    rec.add_argument("--linger", type=float, default=10.0, metavar="S",
                     help="after the run's end, stop once every service left or after S seconds")
    rec.add_argument("--quiet", action="store_true", help="no start line")
    rec.set_defaults(func=cmd_record)

    rp = sub.add_parser("replay", help="publish a recording over Zenoh again")
    rp.add_argument("recording", type=Path, nargs="+", help="MCAP file(s) (a split recording: its base name)")
    add_network_args(rp, run_id_default=None)
    rp.add_argument("--speed", type=float, default=1.0, help="recorded seconds per wall second (inf: no pacing)")
    rp.add_argument("--wait-for", action="append", default=[], metavar="SERVICE",
                    help="start once this service is alive on the run, e.g. recorder (repeatable)")
    rp.add_argument("--join-timeout", type=float, default=120.0, help="seconds to wait for --wait-for services")
    rp.set_defaults(func=cmd_replay)

    rpt = sub.add_parser("report", help="summary.json, timeseries.csv and pictures from a recording alone")
    rpt.add_argument("recording", type=Path, nargs="+", help="MCAP file(s) (a split recording: its base name)")
    rpt.add_argument("--out", type=Path, required=True, help="output directory")
    rpt.add_argument("--no-pictures", action="store_true", help="skip the PNG pictures")
    rpt.set_defaults(func=cmd_report)

    from uavmec.paper.cli import add_parser as add_paper_parser

    add_paper_parser(sub)

    sc = sub.add_parser("schema", help="message schemas")
    scs = sc.add_subparsers(dest="schema_cmd", required=True)
    ex = scs.add_parser("export", help="write one JSON Schema file per message")
    ex.add_argument("dir", type=Path)
    ex.set_defaults(func=cmd_schema)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    from runtime.lifeline import follow_parent

    follow_parent()  # a child of `uavmec up` ends with it
    args = build_parser().parse_args(argv)
    import signal

    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        settle_learning(args)
        code: int = _profiled(args) if os.environ.get("UAVMEC_PROFILE") else args.func(args)
    # OSError (TimeoutError among them): a full disk, a file where a folder goes, a path that vanished
    except (ConfigError, ValueError, OSError, ServiceError, RuntimeError) as err:
        print(f"uavmec: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uavmec: interrupted", file=sys.stderr)
        return 130
    finally:  # a command run in-process (a test, a notebook) leaves no signal handler of its own behind
        if threading.current_thread() is threading.main_thread():
            for sig, handler in handlers.items():
                if handler is not None:
                    signal.signal(sig, handler)
    return code


def _profiled(args: argparse.Namespace) -> int:
    """UAVMEC_PROFILE=DIR: write a cProfile of this command to DIR/<command>-<pid>.prof."""
    import cProfile

    out = Path(os.environ["UAVMEC_PROFILE"])
    out.mkdir(parents=True, exist_ok=True)
    prof = cProfile.Profile()
    try:
        code: int = prof.runcall(args.func, args)
    finally:
        prof.dump_stats(out / f"{args.command}-{os.getpid()}.prof")
    return code


if __name__ == "__main__":
    sys.exit(main())
