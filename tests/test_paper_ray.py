"""`uavmec paper --executor ray`: a --quick subset on a real two-node Ray cluster on loopback (a head and
one worker node, started here and stopped by their process ids) gives bit-identical results to the
local pool; a missing Ray or an unreachable head is one clear line, fast."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from uavmec.cli import main
from uavmec.paper.executors import THREAD_ENV

SUBSET = ["paper", "power", "--quick", "--seeds", "1", "--quiet"]
"""Fig. 7 at --quick with one seed: two DQN path runs with traces and 28 replays over them."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _wait_port(port: int, proc: subprocess.Popen[bytes], timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, "ray start exited"
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"no Ray head on port {port} after {timeout} s")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """`ray start --block` (its own session, so its own process group) and the Ray processes it started:
    SIGTERM to its process id; its reaper then ends its process group; what is left gets SIGKILL."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)  # the group whose leader was proc (start_new_session)
        except ProcessLookupError:
            return
        time.sleep(2)


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[str]:
    pytest.importorskip("ray", reason="Ray is not installed: pip install -e '.[ray]' (it is in the test extras)")
    ray_bin = str(Path(sys.executable).with_name("ray"))
    tmp = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: Ray's socket paths must stay < 108 bytes
    port = _free_port()
    # Ray >= 2.5x authenticates every connection with a token: one for this cluster, for its nodes and
    # for the drivers this process starts
    token = {"RAY_AUTH_TOKEN": secrets.token_hex(32)}
    saved = os.environ.get("RAY_AUTH_TOKEN")
    os.environ.update(token)
    env = os.environ | THREAD_ENV | {"RAY_USAGE_STATS_ENABLED": "0"}
    common = ["--block", "--num-cpus=1", "--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    procs: list[subprocess.Popen[bytes]] = []
    log = open(Path(tmp) / "start.log", "wb")
    try:
        procs.append(subprocess.Popen([ray_bin, "start", "--head", f"--port={port}", "--include-dashboard=false",
                                       f"--temp-dir={tmp}", *common], env=env, stdout=log, stderr=subprocess.STDOUT,
                                      start_new_session=True))
        _wait_port(port, procs[0], 90)
        procs.append(subprocess.Popen([ray_bin, "start", f"--address=127.0.0.1:{port}", *common], env=env,
                                      stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        yield f"127.0.0.1:{port}"
    finally:
        for p in reversed(procs):
            _stop(p)
        log.close()
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN", None)
        else:
            os.environ["RAY_AUTH_TOKEN"] = saved
        shutil.rmtree(tmp, ignore_errors=True)


def _store(out: Path) -> dict[str, dict[str, np.ndarray]]:
    got = {}
    for f in sorted((out / "jobs").glob("*.npz")):
        with np.load(f) as z:
            got[f.name] = {k: z[k] for k in z.files if k != "meta"}
    return got


def _results(out: Path) -> dict[str, object]:
    res = json.loads((out / "results.json").read_text())
    res.pop("jobs")  # timings
    return res


@pytest.mark.timeout(900)
def test_ray_cluster_matches_the_local_pool_bit_for_bit(ray_cluster: str, tmp_path: Path) -> None:
    import ray

    from uavmec.paper import jobs

    first = jobs.code_hash(refresh=True)

    def same_code() -> None:  # in a tree another process edits meanwhile, the runs rightly refuse mixed code
        if jobs.code_hash(refresh=True) != first:
            pytest.skip("source files of the jobs changed during the test (edited meanwhile): not comparable")

    t0 = time.perf_counter()
    rc = main([*SUBSET, "--workers", "2", "--out", str(tmp_path / "pool")])
    same_code()
    assert rc == 0
    pool_s = time.perf_counter() - t0
    # both nodes joined: the head's CPU and the worker's
    deadline = time.monotonic() + 60
    ray.init(address=ray_cluster, logging_level="warning")
    try:
        while ray.cluster_resources().get("CPU", 0) < 2:
            assert time.monotonic() < deadline, ray.cluster_resources()
            time.sleep(0.5)
    finally:
        ray.shutdown()
    t0 = time.perf_counter()
    rc = main([*SUBSET, "--executor", "ray", "--address", ray_cluster, "--out", str(tmp_path / "ray")])
    ray_s = time.perf_counter() - t0
    same_code()
    assert rc == 0
    print(f"\nlocal pool (2 workers) {pool_s:.1f} s, Ray (head + 1 worker node, 1 CPU each) {ray_s:.1f} s")
    a, b = _store(tmp_path / "pool"), _store(tmp_path / "ray")
    assert list(a) == list(b) and len(a) == 2 + 28  # same jobs under the same keys (spec + scenario + code)
    for name in a:
        assert a[name].keys() == b[name].keys()
        for k in a[name]:
            np.testing.assert_array_equal(a[name][k], b[name][k], err_msg=f"{name}:{k}")
    assert _results(tmp_path / "pool") == _results(tmp_path / "ray")
    assert (tmp_path / "pool" / "claims.json").read_text() == (tmp_path / "ray" / "claims.json").read_text()


def test_unreachable_address_is_one_line_within_30_s(tmp_path: Path) -> None:
    port = _free_port()  # nothing listens there
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "uavmec.cli", *SUBSET, "--executor", "ray", "--address",
                           f"127.0.0.1:{port}", "--out", str(tmp_path / "x")], capture_output=True, text=True,
                          timeout=60)
    assert time.perf_counter() - t0 < 30
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    try:
        import ray  # noqa: F401

        assert f"127.0.0.1:{port}" in lines[0] and "no Ray head" in lines[0]
    except ImportError:
        assert "pip install -e '.[ray]'" in lines[0]


def test_executor_ray_without_ray_installed_is_one_line(tmp_path: Path) -> None:
    # a Python that cannot import ray: a sitecustomize on the path blocks it
    block = tmp_path / "noray"
    block.mkdir()
    (block / "sitecustomize.py").write_text(
        "import sys\nclass _B:\n    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'ray' or name.startswith('ray.'):\n            raise ImportError('blocked')\n"
        "sys.meta_path.insert(0, _B())\n")
    env = os.environ | {"PYTHONPATH": f"{block}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "uavmec.cli", *SUBSET, "--executor", "ray", "--out",
                           str(tmp_path / "x")], capture_output=True, text=True, timeout=60, env=env)
    assert time.perf_counter() - t0 < 30
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines == ["uavmec paper: --executor ray needs Ray, which is not installed: pip install -e '.[ray]'"]
