"""`uavmec up` never hangs and never leaves a process behind.

- Bad inputs (files, MAVLink URLs, endpoints) are refused before anything starts, one line each.
- An endpoint that accepts TCP but never speaks Zenoh: `up` and each service give up after
  --connect-timeout with one line naming it.
- A service blocked inside zenoh.open still ends on SIGINT and SIGTERM, and when its launcher is
  SIGKILLed (runtime.lifeline); on SIGINT also when its launcher ignores SIGINT (a background job).
- `up` killed with SIGINT, SIGTERM or SIGKILL while its services are starting and mid-run: no child
  of it is left.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from runtime.lifeline import PARENT_ENV
from uavmec.launcher import uavmec_command
from uavmec.loadtest import run_pids

pytestmark = pytest.mark.timeout(240)


@pytest.fixture
def mute_endpoint() -> Iterator[str]:
    """A TCP listener that completes handshakes and never says a word (a port of something else)."""
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(64)
        yield f"tcp/127.0.0.1:{srv.getsockname()[1]}"


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])  # closed again when the block ends: nothing listens there


def _gone(run_id: str, timeout_s: float) -> dict[int, str]:
    """The run's processes still alive after waiting up to timeout_s for them to end."""
    deadline = time.monotonic() + timeout_s
    while (left := run_pids(run_id)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def test_up_refuses_bad_inputs_before_starting(tmp_path: Path) -> None:
    out = tmp_path / "up"
    t0 = time.monotonic()
    res = subprocess.run([*uavmec_command(), "up", "--uavs", "2", "--slots", "10", "--out", str(out), "--quiet",
                          "--gcs", "notaurl", "--mavlink-key", str(tmp_path / "no.key"),
                          "--load-model", str(tmp_path / "no.pt")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert lines == [
        f"uavmec: error: --load-model {tmp_path / 'no.pt'}: no such file",
        f"uavmec: error: --mavlink-key {tmp_path / 'no.key'}: no such file",
        "uavmec: error: --gcs notaurl: expected [udpin:|udpout:|udp:]HOST:PORT with a port in 0..65535, got 'notaurl'",
    ], res.stderr
    assert not out.exists(), "nothing started, nothing written"
    (tmp_path / "bad.key").write_text("0123\n")
    port = _closed_port()
    res = subprocess.run([*uavmec_command(), "up", "--uavs", "2", "--slots", "10", "--out", str(out), "--quiet",
                          "--mavlink-key", str(tmp_path / "bad.key"), "--connect", f"tcp/127.0.0.1:{port}"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and res.stderr.count("uavmec: error:") == 1, res.stderr
    assert "--mavlink-key" in res.stderr and "64 hex characters" in res.stderr, res.stderr
    res = subprocess.run([*uavmec_command(), "up", "--uavs", "2", "--slots", "10", "--out", str(out), "--quiet",
                          "--connect", f"tcp/127.0.0.1:{port}"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert re.fullmatch(rf"uavmec: error: --connect tcp/127.0.0.1:{port}: nothing answers there \(.*\); start "
                        r"the router first .* or fix the locator", res.stderr.strip()), res.stderr
    print(f"three refusals in {time.monotonic() - t0:.1f} s")


def test_up_gives_up_on_a_mute_endpoint(tmp_path: Path, mute_endpoint: str) -> None:
    res = subprocess.run([*uavmec_command(), "up", "--uavs", "1", "--slots", "10", "--out", str(tmp_path / "up"),
                          "--quiet", "--connect", mute_endpoint, "--connect-timeout", "2", "--run-id", "mute"],
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines()[-1] == (
        f"uavmec: error: no Zenoh router or peer answered at {mute_endpoint} within 2 s (is it running? is the "
        "locator right?)"), res.stderr
    assert not _gone("mute", 10)


SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "launcher SIGKILL"])
def test_service_blocked_connecting_ends(tmp_path: Path, mute_endpoint: str, how: str) -> None:
    """A client session waits in native code until its router answers; the service still ends."""
    agent = [*uavmec_command(), "agent", "--id", "0", "--run-id", "blocked", "--connect", mute_endpoint,
             "--connect-timeout", "100"]
    if how in SIGNALS:
        proc = subprocess.Popen(agent, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        _until_connecting("blocked")
        proc.send_signal(SIGNALS[how])
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 130 and "uavmec: interrupted" in out, out
        return
    # A launcher (this stand-in starts the agent as `up` does), SIGKILLed while its child connects.
    launcher = subprocess.Popen([sys.executable, "-c", (
        "import os, subprocess, sys, time\n"
        f"subprocess.Popen({agent!r}, env={{**os.environ, {PARENT_ENV!r}: str(os.getpid())}}, "
        "start_new_session=True)\n"
        "time.sleep(300)\n")])
    try:
        _until_connecting("blocked")
    finally:
        launcher.kill()
        launcher.wait()
    assert not _gone("blocked", 20), "the agent outlived its launcher"


def test_service_of_a_launcher_that_ignores_sigint_still_stops_on_it(mute_endpoint: str) -> None:
    """`up` run as a background job ignores SIGINT and its children inherit that; `up` stops them with SIGINT."""
    agent = [*uavmec_command(), "agent", "--id", "0", "--run-id", "bgjob", "--connect", mute_endpoint,
             "--connect-timeout", "100"]
    launcher = subprocess.Popen([sys.executable, "-c", (
        "import os, signal, subprocess\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        f"p = subprocess.Popen({agent!r}, env={{**os.environ, {PARENT_ENV!r}: str(os.getpid())}}, "
        "start_new_session=True)\n"
        "print(p.pid, flush=True)\n"
        "p.wait()\n"
        "print(p.returncode, flush=True)\n")], stdout=subprocess.PIPE, text=True)
    try:
        assert launcher.stdout is not None
        pid = int(launcher.stdout.readline())
        _until_connecting("bgjob")
        os.kill(pid, signal.SIGINT)
        assert launcher.stdout.readline().strip() == "130", "the agent did not end on SIGINT as interrupted"
    finally:
        launcher.kill()
        launcher.wait()
    assert not _gone("bgjob", 20)


def _until_connecting(run_id: str, timeout_s: float = 90.0) -> None:
    """Wait for the run's agent to be inside zenoh.open (its runtime's `net-0` thread is up; with a
    connect timeout of 100 s it is still connecting)."""
    deadline = time.monotonic() + timeout_s
    while not any("net-0" in _threads(pid) for pid in run_pids(run_id)):
        assert time.monotonic() < deadline, "the service never started connecting"
        time.sleep(0.1)
    time.sleep(0.5)


def _threads(pid: int) -> set[str]:
    try:
        tasks = Path(f"/proc/{pid}/task")
        return {(t / "comm").read_text().strip() for t in tasks.iterdir()}
    except OSError:
        return set()


def _up(tmp_path: Path, run_id: str) -> tuple[subprocess.Popen[bytes], Path]:
    err = tmp_path / "up.err"
    proc = subprocess.Popen([*uavmec_command(), "up", "--uavs", "2", "--slots", "100000", "--policy", "random",
                             "--out", str(tmp_path / "up"), "--no-pictures", "--run-id", run_id],
                            stdout=subprocess.DEVNULL, stderr=open(err, "wb"))
    return proc, err


def _slots_done(err: Path) -> int:
    done = re.findall(rb"\| *(\d+)/100000", err.read_bytes())  # the progress bar
    return int(done[-1]) if done else 0


SLOW = pytest.mark.slow  # the same path as SIGTERM from the handler on (~30 s a run)


@pytest.mark.parametrize(("phase", "sig"), [("starting", "SIGINT"), ("starting", "SIGTERM"), ("starting", "SIGKILL"),
                                            pytest.param("running", "SIGINT", marks=SLOW), ("running", "SIGTERM"),
                                            ("running", "SIGKILL")])
def test_up_killed_leaves_no_child(tmp_path: Path, phase: str, sig: str) -> None:
    run_id = f"sig-{phase}-{sig.lower()}-{os.getpid()}"
    proc, err = _up(tmp_path, run_id)
    deadline = time.monotonic() + 150
    try:
        want = 5  # up, twin, cloud, two agents
        while len(run_pids(run_id)) < want:
            assert proc.poll() is None and time.monotonic() < deadline, err.read_text(errors="replace")[-3000:]
            time.sleep(0.05)
        while phase == "running" and _slots_done(err) < 20:
            assert proc.poll() is None and time.monotonic() < deadline, err.read_text(errors="replace")[-3000:]
            time.sleep(0.1)
        proc.send_signal(getattr(signal, sig))
        code = proc.wait(timeout=60)
        assert code == (-9 if sig == "SIGKILL" else 130), err.read_text(errors="replace")[-3000:]
        left = _gone(run_id, 25 if sig == "SIGKILL" else 1)
        assert not left, f"left behind: {left}"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in run_pids(run_id):
            os.kill(pid, signal.SIGKILL)
