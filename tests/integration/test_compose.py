"""docker-compose.yml, run for real: a Docker engine, the offline base image, the project's image, the stack.

The file is checked as written (consistency, the real `docker compose config`), then run under a real
Docker engine (composestack.py: the one running, else one this module installs and starts as root,
and stops again): the base image from scripts/docker/base-image.sh, the image from the unedited
Dockerfile, then stacks of one compose project each:

* K = 3, 200 slots: every service exits 0, the books balance, the recording validates against the
  protocol's schemas, `docker compose run --rm report` equals the live summary an observer on the host
  assembled through the router's published port, and a ground station on the host hears every vehicle
  over MAVLink; no service logs an OS error; peak memory per container is printed;
* K = 5 (scripts/docker/agents.sh 5), in real time (speed 4, as the crash tests of `uavmec up`): an
  agent container killed mid-run is restarted by compose and rejoins, and the books still balance;
* bad input: a wrong UAVMEC_UAVS either way, or no router, ends with the twin's non-zero exit and the
  cause in `docker compose logs`.

UAVMEC_SKIP_DOCKER=1 skips what needs an engine; without it, where no engine can be had, those tests fail.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import yaml
from composestack import (
    OPT_OUT,
    REPO,
    SCRIPTS,
    Container,
    Engine,
    EngineUnavailable,
    RssSampler,
    Stack,
    build_base,
    docker,
    watching,
)
from jsonschema import Draft202012Validator

# The first test that needs the engine installs and starts it, the next builds the base and the image.
pytestmark = pytest.mark.timeout(900)
COMPOSE = REPO / "docker-compose.yml"
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::?-([^}]*))?\}")
TIMINGS: dict[str, float] = {}
"""seconds per phase, printed by test_figures."""
NOTES: dict[str, str] = {}


def interpolate(text: str, env: dict[str, str]) -> str:
    """Compose's variable substitution: ${VAR}, ${VAR:-default}, ${VAR-default}."""
    return _VAR.sub(lambda m: env.get(m.group(1)) or (m.group(2) or ""), text)


def load() -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load(COMPOSE.read_text())
    return doc


def command_of(service: dict[str, Any], env: dict[str, str]) -> list[str]:
    cmd = service["command"]
    return shlex.split(interpolate(cmd, env)) if isinstance(cmd, str) else [interpolate(a, env) for a in cmd]


def started_by_up(doc: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The services `docker compose up` starts (no profile)."""
    return {name: s for name, s in doc["services"].items() if not s.get("profiles")}


def arg(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


# ---------------------------------------------------------------------------------------------
# The file as written


def test_compose_file_is_consistent() -> None:
    doc = load()
    services = doc["services"]
    up = started_by_up(doc)
    assert {"router", "twin", "cloud", "recorder"} <= set(up)
    agents = sorted(n for n in up if n.startswith("agent-"))
    argvs = {name: command_of(s, {}) for name, s in services.items()}
    # K agents with ids 0..K-1, each flying its own vehicle on the twin (system id k + 1, port 14540 + k + 1).
    ids = [int(arg(argvs[n], "--id")) for n in agents]
    assert sorted(ids) == list(range(len(agents))) and len(agents) >= 2
    for n in agents:
        k = int(arg(argvs[n], "--id"))
        assert arg(argvs[n], "--fc") == f"udpout:twin:{14541 + k}", n
    twin = argvs["twin"]
    assert int(arg(twin, "--uavs")) == len(agents)
    assert arg(twin, "--wait-for") == "recorder"  # the recorder hears the run from its start
    assert arg(twin, "--mavlink") == "udp:0.0.0.0:14540" and arg(twin, "--gcs").startswith("udpout:")
    assert "host.docker.internal:host-gateway" in up["twin"]["extra_hosts"]
    # A crashed cloud or agent comes back and rejoins (the cloud from its checkpoint); the twin cannot.
    for name in ("cloud", *agents):
        assert str(up[name]["restart"]).startswith("on-failure"), name
    assert "--checkpoint" in argvs["cloud"] and up["twin"]["restart"] == "no"
    # Start order from health: router, then the twin, then the rest.
    assert up["twin"]["depends_on"] == {"router": {"condition": "service_healthy"}}
    for name in ("cloud", "recorder", *agents):
        assert up[name]["depends_on"] == {"twin": {"condition": "service_healthy"}}, name
    for name in up:
        assert up[name]["healthcheck"]["test"][0] == "CMD-SHELL", name
    assert "data" in doc["volumes"]  # every service's data:/data is a declared volume
    for name, s in services.items():
        assert argvs[name][0] == "uavmec", f"{name}: commands are `uavmec ...` lines"
        assert s["build"]["dockerfile"] == "Dockerfile" and (REPO / s["build"]["context"] / "Dockerfile").is_file()
        assert s["image"] == services["router"]["image"]
        assert s["volumes"] == ["data:/data"] and s["environment"]["UAVMEC_SHM"] == "off", name
        if name not in ("router", "report"):
            assert arg(argvs[name], "--connect") == "tcp/router:7447", name
            assert arg(argvs[name], "--run-id") == "compose", name
    assert interpolate(services["router"]["ports"][0], {}) == "7447:7447"
    from uavmec.cli import build_parser

    for argv in argvs.values():  # every command line parses with uavmec's own parser
        build_parser().parse_args(argv[1:])


@pytest.mark.parametrize("var", ["UAVMEC_SLOTS", "UAVMEC_SEED", "UAVMEC_POLICY", "UAVMEC_RUN_ID"])
def test_environment_configures_the_run(var: str) -> None:
    value = {"UAVMEC_SLOTS": "77", "UAVMEC_SEED": "5", "UAVMEC_POLICY": "greedy", "UAVMEC_RUN_ID": "r9"}[var]
    twin = command_of(load()["services"]["twin"], {var: value})
    assert value in twin


def test_the_image_gets_every_package() -> None:
    """The Dockerfile copies the build context; .dockerignore keeps out no package pyproject.toml names."""
    text = (REPO / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim", text, re.M)
    runs = [line for line in text.splitlines() if line.startswith("RUN ")]
    torch = next(i for i, r in enumerate(runs) if "--index-url" in r and "torch" in r)
    project = next(i for i, r in enumerate(runs) if re.search(r"pip install \.(\s|$)", r))
    assert torch < project  # torch first, so the project resolves against the CPU wheel
    assert "ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu" in text
    assert re.search(r"^COPY \. \.$", text, re.M)
    ignored = {line.strip() for line in (REPO / ".dockerignore").read_text().splitlines()
               if line.strip() and not line.startswith("#")}
    conf = tomllib.loads((REPO / "pyproject.toml").read_text())
    packages = [p.rstrip("*") for p in conf["tool"]["setuptools"]["packages"]["find"]["include"]]
    for path in (*packages, "pyproject.toml", "README.md"):
        assert (REPO / path).exists() and path not in ignored, path


# ---------------------------------------------------------------------------------------------
# The Docker engine (one for the module), the base image and the project's image


@dataclass
class Built:
    engine: Engine
    image_mb: float
    base_mb: float


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Engine]:
    if os.environ.get(OPT_OUT) == "1":
        pytest.skip(f"{OPT_OUT}=1: the tests that need a Docker engine are skipped")
    t0 = time.monotonic()
    try:
        eng = Engine.obtain(tmp_path_factory.mktemp("docker"))
    except EngineUnavailable as err:
        pytest.fail(f"no Docker engine for the compose tests: {err}", pytrace=False)
    TIMINGS.update(eng.timings)
    TIMINGS["engine_s"] = time.monotonic() - t0
    try:
        yield eng
    finally:
        eng.stop()


@pytest.fixture(scope="module")
def built(engine: Engine, tmp_path_factory: pytest.TempPathFactory) -> Built:
    base = build_base()
    if base is not None:
        TIMINGS["base_image_s"], NOTES["base_image"] = base
    t0 = time.monotonic()
    Stack(tmp_path_factory.mktemp("build")).compose("build", timeout=900)
    TIMINGS["image_build_s"] = time.monotonic() - t0

    def size_mb(tag: str) -> float:
        return int(docker("image", "inspect", tag, "--format", "{{.Size}}").stdout) / 1e6

    return Built(engine, size_mb("uavmec:latest"), size_mb("python:3.11-slim"))


def test_compose_config_accepts_the_file(engine: Engine, tmp_path: Path) -> None:
    """The real tools, not a YAML parser: compose v2 (and Debian's v1, where installed)."""
    got = docker("compose", "-f", str(COMPOSE), "config", "-q", check=False)
    assert got.returncode == 0, got.stderr
    override = tmp_path / "k5.yml"
    override.write_text(subprocess.run(["sh", str(SCRIPTS / "agents.sh"), "5"], capture_output=True, text=True,
                                       check=True).stdout)
    files = ["-f", str(COMPOSE), "-f", str(override)]
    conf = json.loads(docker("compose", "--project-directory", str(REPO), *files, "config", "--format", "json").stdout)
    agents = {n: s for n, s in conf["services"].items() if n.startswith("agent-")}
    assert sorted(agents) == [f"agent-{k}" for k in range(5)]
    for name, s in agents.items():  # the script's agents are agent-0 but for their id and vehicle port
        k = int(name.split("-")[1])
        assert s["command"][s["command"].index("--id") + 1] == str(k)
        assert s["command"][-1] == f"udpout:twin:{14541 + k}"
        assert {**s, "command": None} == {**agents["agent-0"], "command": None}, name
    v1 = subprocess.run(["docker-compose", *files, "config", "-q"], capture_output=True, text=True, check=False,
                        cwd=REPO) if _which("docker-compose") else None
    assert v1 is None or v1.returncode == 0, v1.stderr


def _which(cmd: str) -> bool:
    import shutil

    return shutil.which(cmd) is not None


def test_the_image_runs_every_package(built: Built) -> None:
    names = ["core", "protocol", "runtime", "twin", "agents", "cloud", "uavmec"]
    conf = tomllib.loads((REPO / "pyproject.toml").read_text())
    names = sorted({*names, *(p.rstrip("*") for p in conf["tool"]["setuptools"]["packages"]["find"]["include"])})
    got = docker("run", "--rm", "uavmec:latest", "python", "-c",
                 f"import torch, {', '.join(names)}; print(torch.__version__)", timeout=120)
    assert "+cpu" in got.stdout or got.stdout.strip()


# ---------------------------------------------------------------------------------------------
# A run as users run it: K = 3, 200 slots


@dataclass
class Run:
    stack: Stack
    containers: dict[str, Container]
    logs: str
    live: dict[str, Any]
    report: dict[str, Any]
    mcap: Path
    gcs: dict[str, set[int]]
    gcs_datagrams: int
    rss: str
    wait_code: int
    twin_counters: dict[str, int]
    notes: dict[str, Any] = field(default_factory=dict)


def run_stack(stack: Stack, tmp: Path, timeout_s: float = 300,
              during: Any = None) -> Run:
    """up -d, watch from the host until the run is complete, wait for every service, report, copy, down."""
    services = [s for s in stack.services() if s != "router"]
    t0 = time.monotonic()
    try:
        with RssSampler(stack) as rss:
            stack.compose("up", "-d", "--no-build", timeout=300)
            t_up = time.monotonic()
            # `docker compose wait twin` (started while the twin runs): the twin's exit code
            waited: list[int] = []
            waiter = threading.Thread(target=lambda: waited.append(
                stack.compose("wait", "twin", timeout=timeout_s + 120, check=False).returncode), daemon=True)
            waiter.start()
            with watching(stack) as (obs, gcs):
                deadline = time.monotonic() + timeout_s
                last_check = 0.0
                while not obs.complete():
                    obs.pump(0.5)
                    if during is not None:
                        during(stack, obs)
                    if time.monotonic() - last_check > 3:
                        last_check = time.monotonic()
                        twin = stack.containers().get("twin")
                        if twin is not None and twin.status == "exited" and twin.exit_code != 0:
                            raise AssertionError(f"the twin exited {twin.exit_code}:\n{stack.logs('twin')[-4000:]}")
                    assert time.monotonic() < deadline, f"no complete run in {timeout_s:.0f} s\n{stack.logs()[-6000:]}"
                containers = stack.wait_exited(services, 120, on_wait=lambda _: obs.pump(0.2))
                obs.pump(0.5)  # the last Health reports
                live = obs.summary()
                twin_health = obs.asm.health.get("twin")
                twin_counters = dict(twin_health.counters) if twin_health is not None else {}
                heard = {kind: gcs.vehicles(kind) for kind in ("HEARTBEAT", "GLOBAL_POSITION_INT")}
                datagrams = gcs.datagrams
            t_run = time.monotonic()
        waiter.join(timeout=60)
        wait_code = waited[0] if waited else -1
        rep = stack.compose("run", "--rm", "report", timeout=300)
        assert "slots" in rep.stdout, rep.stdout + rep.stderr
        t_report = time.monotonic()
        rec = containers["recorder"]
        mcap = stack.copy_out(rec, f"/data/{stack.run_id}.mcap", tmp / f"{stack.run_id}.mcap")
        stack.copy_out(rec, f"/data/{stack.run_id}-report", tmp / "report")
        report = json.loads((tmp / "report" / "summary.json").read_text())
        logs = stack.logs()
        table = rss.table()
    finally:
        stack.down()
    notes = {"up_s": t_up - t0, "run_s": t_run - t_up, "report_s": t_report - t_run}
    return Run(stack, containers, logs, live, report, mcap, heard, datagrams, table, wait_code, twin_counters, notes)


@pytest.fixture(scope="module")
def run3(built: Built, tmp_path_factory: pytest.TempPathFactory) -> Run:
    tmp = tmp_path_factory.mktemp("run3")
    stack = Stack(tmp, uavs=3, slots=200, env={"UAVMEC_TWIN_ARGS": "--wait-for observer"}, name="k3")
    t0 = time.monotonic()
    run = run_stack(stack, tmp)
    TIMINGS["run3_s"] = time.monotonic() - t0
    TIMINGS.update({f"run3_{k}": v for k, v in run.notes.items()})
    return run


def test_every_service_exits_0(run3: Run) -> None:
    up = set(run3.stack.services())
    assert up == {"router", "twin", "cloud", "recorder", "agent-0", "agent-1", "agent-2"}
    codes = {n: (c.status, c.exit_code) for n, c in run3.containers.items()}
    for name in up - {"router"}:
        assert codes[name] == ("exited", 0), (name, codes, run3.logs[-6000:])
    assert codes["router"][0] == "running"  # restart: unless-stopped; `down` ends it
    assert run3.wait_code == 0  # `docker compose wait twin`: the twin's exit code


def test_the_books_balance_and_the_run_is_whole(run3: Run) -> None:
    for s in (run3.live, run3.report):
        assert s["slots"] == 200 and s["uavs"] == 3 and s["books_balanced"], s
        assert not s.get("recording_incomplete", False)
        assert s["run_id"] == run3.stack.run_id and s["mode"] == "lockstep"


def test_the_recording_validates_against_the_protocol_schemas(run3: Run) -> None:
    from mcap.reader import make_reader

    from protocol.codec import decode_weights
    from protocol.schema import GOLDEN_DIR

    with open(run3.mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = list(reader.iter_messages(log_time_order=False))
    assert summary is not None
    validators = {}
    for ch in summary.channels.values():
        if ch.message_encoding == "json":
            schema = summary.schemas[ch.schema_id]
            doc = json.loads(schema.data)
            Draft202012Validator.check_schema(doc)
            validators[ch.id] = Draft202012Validator(doc)
            if schema.name.startswith("uavmec."):
                assert doc == json.loads((GOLDEN_DIR / f"{schema.name[len('uavmec.'):]}.json").read_text())
    topics = {ch.topic for ch in summary.channels.values()}
    root = f"uavmec/{run3.stack.run_id}/"
    assert {root + "twin/slot", root + "meta", root + "twin/done"} <= topics, sorted(topics)
    n = 0
    for _schema, ch, m in msgs:
        if ch.id in validators:
            errors = list(validators[ch.id].iter_errors(json.loads(m.data)))
            assert not errors, (ch.topic, errors[0].message)
            n += 1
        else:
            header, _ = decode_weights(m.data)
            assert header.nbytes > 0
    assert n > 200


def test_report_equals_the_live_summary(run3: Run) -> None:
    from uavmec.runlog import WALL_CLOCK_KEYS

    mine = {k: v for k, v in run3.report.items() if k not in WALL_CLOCK_KEYS}
    live = {k: v for k, v in run3.live.items() if k not in WALL_CLOCK_KEYS}
    assert mine == live


def test_a_ground_station_on_the_host_hears_every_vehicle(run3: Run) -> None:
    """The twin streams every vehicle to UAVMEC_GCS (host.docker.internal: the host); the agents flew
    through the twin's flight controllers over MAVLink (setpoints counted by the twin)."""
    every = set(range(1, run3.stack.uavs + 1))
    assert run3.gcs["HEARTBEAT"] == every, (run3.gcs, run3.gcs_datagrams)
    assert run3.gcs["GLOBAL_POSITION_INT"] == every
    # the twin's last Health: its flight controllers took the agents' setpoints
    assert run3.twin_counters.get("mavlink_setpoints", 0) > 0, run3.twin_counters
    for k in range(run3.stack.uavs):
        assert f"agent {k}: flight controller udpout:twin:{14541 + k}" in run3.logs


def test_no_service_logs_an_os_error(run3: Run) -> None:
    for bad in ("Unable to create POSIX shm segment", "OS error", "Traceback", "ERROR"):
        assert bad not in run3.logs, [line for line in run3.logs.splitlines() if bad in line][:5]


# ---------------------------------------------------------------------------------------------
# K = 5, and an agent container killed mid-run


def test_k5_an_agent_container_killed_is_restarted_and_the_books_balance(built: Built, tmp_path: Path) -> None:
    override = tmp_path / "docker-compose.k5.yml"
    override.write_text(subprocess.run(["sh", str(SCRIPTS / "agents.sh"), "5"], capture_output=True, text=True,
                                       check=True).stdout)
    # Real time, as test_crash.py's agent crash: in lock-step an agent that rejoins mid-run stalls the run
    # for --answer-timeout (the action of the step it rejoins at, the telemetry of the slot it died in).
    # 200 slots at speed 4 are 25 s, of which a restarted agent container needs about 5.
    slots, kill_at = 200, 40
    stack = Stack(tmp_path, uavs=5, slots=slots, overrides=[override], name="k5",
                  env={"UAVMEC_TWIN_ARGS": "--wait-for observer", "UAVMEC_RUN_ARGS": "--realtime --speed 4"})
    killed: dict[str, int] = {}

    def kill_one(stack: Stack, obs: Any) -> None:
        if not killed and obs.slot >= kill_at:
            victim = stack.containers()["agent-1"]
            os.kill(victim.pid, signal.SIGKILL)  # a crash: compose's on-failure policy restarts it
            killed.update(slot=obs.slot, pid=victim.pid)

    t0 = time.monotonic()
    run = run_stack(stack, tmp_path, during=kill_one)
    TIMINGS["run5_kill_s"] = time.monotonic() - t0
    assert killed, "the run ended before the kill"
    agent = run.containers["agent-1"]
    assert agent.restarts >= 1 and (agent.status, agent.exit_code) == ("exited", 0), agent
    for name, c in run.containers.items():
        if name != "router":
            assert (c.status, c.exit_code) == ("exited", 0), (name, c)
    for s in (run.live, run.report):
        assert s["uavs"] == 5 and s["slots"] == slots and s["books_balanced"], s
        assert s["agent_rejoins"] >= 1 and s["mode"] == "realtime", s
    print(f"agent-1 killed at slot {killed['slot']}, restarted {agent.restarts}x, "
          f"{run.live['restored_bits']} bits handed back; peak RSS:\n{run.rss}")
    assert "agent 1 (re)joins at slot" in run.logs


# ---------------------------------------------------------------------------------------------
# Bad input: the twin says why and exits non-zero


JOIN_S = 30
BAD = {
    # UAVMEC_UAVS above the agent services: agent-3 never comes (the whole stack)
    "too_many": ({"UAVMEC_UAVS": "4"}, [],
                 rf"'agent-3'[^]]*\] never appeared within {JOIN_S} s \(the run has --uavs 4"),
    # below them: agent-2 asks for a run of 2 UAVs (the twin, and agent-2 beside it)
    "too_few": ({"UAVMEC_UAVS": "2"}, ["twin", "agent-2"], r"agent-2 asked to join a run of --uavs 2"),
    # the twin alone, no router
    "no_router": ({}, ["--no-deps", "twin"], r"no Zenoh router answered at tcp/router:7447 within \d+ s"),
}


def test_bad_input_ends_with_the_twins_exit_and_the_cause(built: Built, tmp_path: Path) -> None:
    results: dict[str, tuple[int, int, str]] = {}

    def one(case: str) -> None:
        env, up_args, _ = BAD[case]
        stack = Stack(tmp_path / case, slots=50, env={"UAVMEC_JOIN_TIMEOUT": str(JOIN_S), **env}, name=case)
        t0 = time.monotonic()
        try:
            stack.compose("up", "-d", "--no-build", *up_args, timeout=300)
            twin = stack.wait_exited(["twin"], 180)["twin"]
            results[case] = (twin.exit_code, twin.restarts, stack.logs("twin"))
        except Exception as err:  # reported below
            results[case] = (-1, -1, repr(err))
        finally:
            stack.down()
            TIMINGS[f"bad_{case}_s"] = time.monotonic() - t0

    threads = [threading.Thread(target=one, args=(case,)) for case in BAD]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=400)
    for case, (_, _, pattern) in BAD.items():
        exit_code, restarts, log = results[case]
        assert exit_code == 2 and restarts == 0, (case, exit_code, restarts, log[-3000:])
        assert re.search(pattern, log), (case, log[-3000:])
        assert "uavmec: error:" in log


# ---------------------------------------------------------------------------------------------


def test_figures(run3: Run, built: Built, capsys: pytest.CaptureFixture[str]) -> None:
    """Print what the compose tests measured (engine, base image, build, runs; image sizes; peak RSS)."""
    with capsys.disabled():
        la = ", ".join(f"{v:.2f}" for v in os.getloadavg())
        phases = ", ".join(f"{k} {v:.1f}" for k, v in TIMINGS.items())
        sys.stdout.write(f"\ncompose figures (load {la}): {phases}\n"
                         f"  image uavmec:latest {built.image_mb:.0f} MB, base {built.base_mb:.0f} MB\n"
                         f"  peak RSS per container (K = 3, 200 slots):\n{run3.rss}\n"
                         f"  {NOTES.get('base_image', '')}\n")
