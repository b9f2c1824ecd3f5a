"""What `uavmec up` checks before it starts anything, and what it reads from a failed service's log.

Every input that names something outside the process (a model file, a key file, a Zenoh endpoint, a
MAVLink URL) is checked up front; each problem is one line saying what to fix, and all of them are
reported together (`PreflightError`), before a single process starts.
"""

from __future__ import annotations

import re
import socket
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from protocol.mavlink.addresses import split_udp_spec

ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "vsock", "serial")
"""locator protocols zenoh knows (`PROTO/ADDRESS`)."""
PROBE_S = 2.0
"""how long a TCP probe of a --connect endpoint may take."""


class PreflightError(ValueError):
    """One line per problem found before starting (`str()` joins them, each line as the CLI's
    `uavmec: error:` line would start)."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("\nuavmec: error: ".join(problems))
        self.problems = problems

    @classmethod
    def raise_if(cls, problems: list[str]) -> None:
        """Raise one for `problems`, if there are any."""
        if problems:
            raise cls(problems)


def check_file(what: str, path: Path | None) -> list[str]:
    """A file an option names exists and can be read."""
    if path is None:
        return []
    if not path.exists():
        return [f"{what} {path}: no such file"]
    if not path.is_file():
        return [f"{what} {path}: not a file"]
    try:
        with open(path, "rb") as fh:
            fh.read(1)
    except OSError as err:
        return [f"{what} {path}: cannot be read ({err.strerror})"]
    return []


def read_json_object(option: str, path: Path) -> dict[str, Any]:
    """A JSON file holding an object (extra Zenoh configuration), or PreflightError saying what is wrong."""
    import json

    problems = check_file(option, path)
    if not problems:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            problems = [f"{option} {path}: not JSON ({err})"]
        else:
            if isinstance(data, dict):
                return data
            problems = [f"{option} {path}: holds a JSON {type(data).__name__}, not an object of Zenoh settings"]
    raise PreflightError(problems)


def check_key_file(path: Path | None) -> list[str]:
    """A MAVLink signing key file: readable, 32 raw bytes or 64 hex characters."""
    problems = check_file("--mavlink-key", path)
    if problems or path is None:
        return problems
    from protocol.mavlink.signing import load_key

    try:
        load_key(path)
    except ValueError as err:
        return [f"--mavlink-key {path}: {err} (make one with `python -m protocol.mavlink genkey FILE`)"]
    return []


def check_output_dir(what: str, path: Path | None) -> list[str]:
    """A file to be written: not a folder, and its folder exists (or can be made) and takes a file, tried with a
    real one (permission bits say nothing to root, nor of a read-only filesystem or /proc)."""
    if path is None:
        return []
    if path.is_dir():
        return [f"{what} {path}: is a folder (name a file)"]
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        return [f"{what} {path}: {folder} is not a folder"]
    import errno
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:  # the reason only where it tells more than "not writable" (/proc answers ENOENT)
        telling = err.errno in (errno.EROFS, errno.ENOSPC, errno.EDQUOT) and err.strerror
        return [f"{what} {path}: {folder} is not writable" + (f" ({err.strerror})" if telling else "")]
    return []


def require_writable(what: str, path: Path) -> None:
    """`check_output_dir` as a PreflightError, for a command about to work towards writing `path`."""
    PreflightError.raise_if(check_output_dir(what, path))


def check_udp_url(option: str, url: str | None) -> list[str]:
    """A MAVLink UDP connection string ([udpin:|udpout:|udp:]HOST:PORT)."""
    if url is None:
        return []
    try:
        _, (host, port) = split_udp_spec(url)
    except ValueError as err:
        return [f"{option} {url}: {err}"]
    return _check_host(option, url, host, port)


def check_fc_url(url: str | None) -> list[str]:
    """An agent's --fc: a UDP connection string as above, or tcp:HOST:PORT (an ArduPilot SITL)."""
    if url is None:
        return []
    from agents.mavlink_link import parse_link_address

    try:
        link = parse_link_address(url)
    except ValueError as err:
        return [f"--fc {url}: {err}"]
    host, port = link.send_to or link.listen_on or ("", 0)
    return _check_host("--fc", url, host, port)


def _check_host(option: str, url: str, host: str, port: int) -> list[str]:
    """A dotted-number host is an IPv4 address; a name resolves."""
    if re.fullmatch(r"[0-9.]+", host):
        import ipaddress

        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return [f"{option} {url}: {host} is not an IPv4 address"]
        return []
    if _resolves(host, port) is False:
        return [f"{option} {url}: no address is known for the host {host} (a typo?)"]
    return []


def _resolves(host: str, port: int) -> bool | None:
    """Whether `host` has an address; None when the resolver does not answer within PROBE_S (then say nothing:
    no answer is not a wrong name)."""
    import threading

    answer: list[bool] = []

    def ask() -> None:
        try:
            socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_DGRAM)
            answer.append(True)
        except (OSError, UnicodeError):
            answer.append(False)

    asker = threading.Thread(target=ask, daemon=True)
    asker.start()
    asker.join(PROBE_S)
    return answer[0] if answer else None


_LOCATOR = re.compile(r"^(?P<proto>[a-z0-9-]+)/(?P<addr>[^#?]+)(?:[#?].*)?$")


def check_locator(locator: str, *, probe: bool = True, option: str = "--connect") -> list[str]:
    """A Zenoh locator (`PROTO/ADDRESS`) given to `option`; with probe, a tcp/tls one that nothing listens on
    is reported too."""
    found = _LOCATOR.match(locator)
    if found is None or found["proto"] not in ZENOH_PROTOCOLS:
        return [f"{option} {locator}: not a Zenoh locator (expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447)"]
    if found["proto"] not in ("tcp", "tls"):
        return []
    host, sep, port = found["addr"].rpartition(":")
    host = host.strip("[]")
    lowest = 1 if option == "--connect" else 0  # one may listen on port 0 (the OS picks), not connect to it
    if not sep or not host or not port.isdigit() or not lowest <= int(port) <= 65535:
        return [f"{option} {locator}: expected {found['proto']}/HOST:PORT with a port in {lowest}..65535"]
    if not probe:
        return []
    try:
        with socket.create_connection((host, int(port)), timeout=PROBE_S):
            pass
    except OSError as err:
        why = err.strerror or type(err).__name__
        return [f"--connect {locator}: nothing answers there ({why}); start the router first "
                f"(`uavmec router --listen {locator}`) or fix the locator"]
    return []


def check_locators(locators: Iterable[str], *, probe: bool = True, option: str = "--connect") -> list[str]:
    return [p for loc in locators for p in check_locator(loc, probe=probe, option=option)]


def check_endpoint_syntax(listen: Iterable[str], connect: Iterable[str]) -> None:
    """--listen and --connect locators well formed (no probe: a service waits for its router), and at least
    one of them, else PreflightError with one line per problem."""
    listen, connect = list(listen), list(connect)
    problems = [*check_locators(listen, probe=False, option="--listen"), *check_locators(connect, probe=False)]
    if not listen and not connect:  # multicast scouting is off: such a session would find no one
        problems.append("no --connect or --listen locator: give --connect tcp/HOST:PORT of a router (`uavmec "
                        "router` listens on tcp/0.0.0.0:7447) or --listen tcp/HOST:PORT for others to join")
    PreflightError.raise_if(problems)


def check_model(policy: str, path: Path | None) -> list[str]:
    """--load-model: readable, and (--policy learned, also the shipped default) a planner model this version
    flies; a planner model given to the DQN is named as such."""
    problems = check_file("--load-model", path)
    if problems:
        return problems
    from core.coverage import MODEL_MAGIC
    from core.planner_file import read_model

    if policy == "learned":
        from uavmec.planner_model import DEFAULT_MODEL

        try:
            read_model(path or DEFAULT_MODEL)
        except ValueError as err:
            return [f"--load-model: {err}" if path is not None else str(err)]
    elif path is not None:
        with open(path, "rb") as fh:
            if fh.read(len(MODEL_MAGIC)) == MODEL_MAGIC:
                return [f"--load-model {path}: a learned planner model (`uavmec train`); it flies with --policy "
                        f"learned, not --policy {policy}"]
        import zipfile

        if policy == "dqn" and not zipfile.is_zipfile(path):  # torch.save writes a zip; torch's own error is a page
            return [f"--load-model {path}: not a DQN checkpoint (the zip file `--save-model` writes): truncated "
                    f"or another kind of file"]
    return []


def check_run_memory(slots: int, uavs: int) -> list[str]:
    """The run's per-slot log (`RunLog`, filled in memory and written at the end) fits in the memory this machine
    has free: a typo in --slots would otherwise run for days and then fail."""
    from uavmec.runlog import RunLog

    need = slots * sum(array.nbytes for array in vars(RunLog.empty(1, uavs)).values())
    free = available_memory_bytes()
    if free is None or need <= free:
        return []
    return [f"--slots {slots}: the run's per-slot log at {uavs} UAVs needs {need / 2**30:.1f} GiB of memory, and "
            f"this machine has {free / 2**30:.1f} GiB free (give fewer slots)"]


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (Linux); None where it cannot be read."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def run_file_problems(policy: str, load_model: Path | None, save_model: Path | None, out: Path) -> list[str]:
    """The files every run names (`sim` and `up`): the model it loads, the model and the run files it writes."""
    return [*check_model(policy, load_model), *check_output_dir("--save-model", save_model),
            *check_output_dir("--out", out / "summary.json")]


def check_sim(*, policy: str, load_model: Path | None, save_model: Path | None, out: Path, slots: int,
              uavs: int) -> None:
    """What `uavmec sim` checks before it starts (and forks its allocation process): `run_file_problems`, the
    run log's memory; PreflightError with one line per problem."""
    PreflightError.raise_if([*run_file_problems(policy, load_model, save_model, out),
                             *check_run_memory(slots, uavs)])


def check_up(*, policy: str, load_model: Path | None, save_model: Path | None, mavlink_key: Path | None,
             gcs: str | None, record: Path | None, out: Path, connect: Iterable[str], connect_timeout_s: float,
             slots: int, uavs: int) -> None:
    """What `uavmec up` checks before it starts anything: files (model, key, outputs), the run log's memory,
    MAVLink URLs, endpoints; PreflightError with one line per problem."""
    problems = [*run_file_problems(policy, load_model, save_model, out), *check_run_memory(slots, uavs),
                *check_key_file(mavlink_key), *check_udp_url("--gcs", gcs), *check_output_dir("--record", record)]
    if connect_timeout_s <= 0:
        problems.append(f"--connect-timeout {connect_timeout_s:g}: must be > 0")
    if not problems:  # probe the endpoints last: a probe takes time when nothing answers
        problems += check_locators(connect)
    PreflightError.raise_if(problems)


# -- a failed service's own words ------------------------------------------------------------------
def error_lines(log_path: Path, most: int = 3, since: int = 0) -> list[str]:
    """The last error line(s) of a service's log from byte `since` on (its last run's part): its
    `uavmec: error:` line, else the exception that ended it (a traceback's last line), else ERROR log
    lines; [] when the log says nothing of it."""
    try:
        with open(log_path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(since, size - 64_000))
            text = fh.read().decode("utf-8", "replace")
    except OSError:
        return []
    lines = [ln.rstrip() for ln in text.splitlines() if ln.strip()]
    mine = [ln for ln in lines if ln.startswith("uavmec: error:")]
    if mine:
        return [_short(ln) for ln in mine[-most:]]
    if any(ln.startswith("Traceback") for ln in lines):
        last = next((ln for ln in reversed(lines) if not ln.startswith((" ", "\t"))), "")
        return [_short(last)] if last else []
    errors = [ln for ln in lines if " ERROR " in ln or " CRITICAL " in ln]
    return [_short(ln) for ln in errors[-most:]]


def _short(line: str, width: int = 400) -> str:
    return line if len(line) <= width else line[: width - 3] + "..."
