"""docker-compose.yml, right by construction: parsed, checked, and every service's command run here.

No Docker engine runs on this machine, so the compose file is parsed (pyyaml), its variables are
interpolated the way compose does (`${VAR:-default}`), and each service's `uavmec ...` command line
runs as a local process, the way `uavmec up` starts its children, with the router's address
rewritten to loopback and /data to a temporary directory, for a few slots.
"""

from __future__ import annotations

import json
import re
import shlex
import uuid
from pathlib import Path
from typing import Any

import pytest
import yaml
from servicerun import Services

from runtime.bus import free_port
from uavmec.recording import open_recording
from uavmec.report import report

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "docker-compose.yml"
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::?-([^}]*))?\}")


def interpolate(text: str, env: dict[str, str]) -> str:
    """Compose's variable substitution: ${VAR}, ${VAR:-default}, ${VAR-default}."""
    return _VAR.sub(lambda m: env.get(m.group(1)) or (m.group(2) or ""), text)


def load() -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load(COMPOSE.read_text())
    return doc


def command_of(service: dict[str, Any], env: dict[str, str]) -> list[str]:
    cmd = service["command"]
    argv = shlex.split(interpolate(cmd, env)) if isinstance(cmd, str) else [interpolate(a, env) for a in cmd]
    return argv


def started_by_up(doc: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The services `docker compose up` starts (no profile)."""
    return {name: s for name, s in doc["services"].items() if not s.get("profiles")}


def test_compose_file_is_consistent() -> None:
    doc = load()
    services = doc["services"]
    up = started_by_up(doc)
    assert {"router", "twin", "cloud", "recorder"} <= set(up)
    agents = sorted(n for n in up if n.startswith("agent-"))
    argvs = {name: command_of(s, {}) for name, s in services.items()}
    # K agents with ids 0..K-1, and the twin's default K equals their number.
    ids = [int(argvs[n][argvs[n].index("--id") + 1]) for n in agents]
    assert sorted(ids) == list(range(len(agents))) and len(agents) >= 2
    twin = argvs["twin"]
    assert int(twin[twin.index("--uavs") + 1]) == len(agents)
    assert twin[twin.index("--wait-for") + 1] == "recorder"  # the recorder hears the run from its start
    # A crashed cloud or agent comes back and rejoins (the cloud from its checkpoint); the twin cannot.
    for name in ("cloud", *agents):
        assert str(up[name]["restart"]).startswith("on-failure"), name
    assert "--checkpoint" in argvs["cloud"] and up["twin"]["restart"] == "no"
    for name, s in services.items():
        assert argvs[name][0] == "uavmec", f"{name}: commands are `uavmec ...` lines"
        # One image, built by the project's Dockerfile.
        assert s["build"]["dockerfile"] == "Dockerfile" and (REPO / s["build"]["context"] / "Dockerfile").is_file()
        assert s["image"] == services["router"]["image"]
        if name != "router":
            argv = argvs[name]
            if name != "report":
                assert argv[argv.index("--connect") + 1] == "tcp/router:7447", name
                assert argv[argv.index("--run-id") + 1] == "compose", name
    assert interpolate(services["router"]["ports"][0], {}) == "7447:7447"
    # The command lines parse with uavmec's own parser.
    from uavmec.cli import build_parser

    for argv in argvs.values():
        build_parser().parse_args(argv[1:])


def test_dockerfile_installs_cpu_torch_then_the_project() -> None:
    text = (REPO / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim", text, re.M)
    runs = [line for line in text.splitlines() if line.startswith("RUN ")]
    torch = next(i for i, r in enumerate(runs) if "--index-url" in r and "torch" in r)
    project = next(i for i, r in enumerate(runs) if re.search(r"pip install \.(\s|$)", r))
    assert torch < project  # torch first, so the project resolves against the CPU wheel
    assert "ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu" in text
    for path in ("protocol", "uavmec", "twin", "agents", "cloud", "pyproject.toml", "README.md"):
        assert path in text and (REPO / path).exists()


def test_every_service_command_runs_locally(tmp_path: Path) -> None:
    """The compose services' own command lines, run as local processes over a real router, for 20 slots."""
    port = free_port()
    run_id = f"compose-{uuid.uuid4().hex[:6]}"
    env = {"UAVMEC_RUN_ID": run_id, "UAVMEC_SLOTS": "20", "UAVMEC_LOG": "INFO"}
    doc = load()
    up = started_by_up(doc)
    data = tmp_path / "data"
    data.mkdir()

    def local(argv: list[str]) -> list[str]:
        text = [a.replace("tcp/router:7447", f"tcp/127.0.0.1:{port}").replace("tcp/0.0.0.0:7447",
                                                                            f"tcp/127.0.0.1:{port}")
                for a in argv]
        return [str(data) + a[len("/data"):] if a.startswith("/data/") else a for a in text]

    procs = Services(tmp_path / "logs")
    try:
        procs.start("router", local(command_of(up["router"], env))[1:])
        for name in up:
            if name != "router":
                procs.start(name, local(command_of(up[name], env))[1:])
        names = [n for n in up if n != "router"]
        codes = procs.wait(names, timeout_s=240)
        assert all(c == 0 for c in codes.values()), f"{codes}\n{procs.describe(names)}"
    finally:
        procs.stop()
    recording = data / f"{run_id}.mcap"
    rec = open_recording([recording])
    assert not rec.truncated
    assert rec.metadata["uavmec.run"]["run_id"] == run_id
    summary = report([recording], tmp_path / "report", pictures=False)
    k = sum(1 for n in up if n.startswith("agent-"))
    assert summary["slots"] == 20 and summary["uavs"] == k and summary["books_balanced"]
    assert (data / f"{run_id}-model.pt").is_file()  # the cloud's --save-model went to the volume
    # The `report` tool service's command line works on that recording as well.
    report_argv = local(command_of(doc["services"]["report"], env))
    from uavmec.cli import main

    assert main([*report_argv[1:], "--no-pictures"]) == 0
    out = Path(report_argv[report_argv.index("--out") + 1])
    assert json.loads((out / "summary.json").read_text())["slots"] == 20


@pytest.mark.parametrize("var", ["UAVMEC_SLOTS", "UAVMEC_SEED", "UAVMEC_POLICY", "UAVMEC_RUN_ID"])
def test_environment_configures_the_run(var: str) -> None:
    value = {"UAVMEC_SLOTS": "77", "UAVMEC_SEED": "5", "UAVMEC_POLICY": "greedy", "UAVMEC_RUN_ID": "r9"}[var]
    doc = load()
    twin = command_of(doc["services"]["twin"], {var: value})
    assert value in twin
