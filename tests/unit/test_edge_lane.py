"""The edge layer in a forked child (`uavmec sim`'s default): the same run to the bit, errors that say what
happened, and no child left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

import uavmec.edge_lane as edge_lane
from core.config import Scenario
from uavmec.edge_lane import ForkedEdge
from uavmec.engine import RunOptions, run
from uavmec.runlog import RunLog

SMALL = Scenario().with_(fleet={"count": 4}, sensors={"count": 4000}, seed=5)
REPO = Path(__file__).resolve().parents[2]


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "\nState:\tZ" in state  # a zombie has ended; reaping it is its new parent's business


@pytest.mark.parametrize(("policy", "alloc", "slots"), [("random", "lyapunov", 300), ("dqn", "lyapunov", 250),
                                                        ("learned", "even", 200)])
def test_forked_edge_gives_the_serial_run_to_the_bit(policy: str, alloc: str, slots: int) -> None:
    serial = run(SMALL, RunOptions(slots=slots, policy=policy, alloc=alloc, progress=False))  # type: ignore[arg-type]
    forked = run(SMALL, RunOptions(slots=slots, policy=policy, alloc=alloc, progress=False,  # type: ignore[arg-type]
                                   pipeline=True))
    for f in fields(RunLog):
        a, b = getattr(serial.log, f.name), getattr(forked.log, f.name)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), f.name
    assert serial.books == forked.books and serial.books.balanced
    assert serial.log.queue_bits.any() and serial.log.p_w.any()  # the edge fields were filled, not left at zero
    assert serial.train_steps == forked.train_steps
    assert serial.mean_loss == forked.mean_loss or (np.isnan(serial.mean_loss) and np.isnan(forked.mean_loss))


def test_an_allocation_error_in_the_child_is_raised_with_its_slot(monkeypatch: pytest.MonkeyPatch) -> None:
    real = edge_lane.allocate_and_serve
    calls = {"n": 0}

    def failing(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 38:
            raise ValueError("queue_bits, gain or V too large")
        return real(*args, **kwargs)

    monkeypatch.setattr(edge_lane, "allocate_and_serve", failing)  # the forked child inherits it
    with pytest.raises(RuntimeError, match=r"allocation process failed at slot 37: ValueError: queue_bits"):
        run(SMALL, RunOptions(slots=400, policy="random", progress=False, pipeline=True))
    assert calls["n"] == 0  # it failed in the child, not here


def test_a_killed_child_is_one_clear_error() -> None:
    edge = ForkedEdge(SMALL, "lyapunov", 100)
    pid = edge._proc.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    edge._proc.join(5.0)
    with pytest.raises(RuntimeError, match=r"allocation process ended unexpectedly \(exit code -9\)"):
        edge.push(np.zeros((5, 4), dtype=np.int64), np.ones((5, 4)))
        edge.finish()
    assert _gone(pid)


def test_close_ends_the_child() -> None:
    edge = ForkedEdge(SMALL, "lyapunov", 100)
    edge.push(np.zeros((5, 4), dtype=np.int64), np.ones((5, 4)))
    pid = edge._proc.pid
    assert pid is not None and not _gone(pid)
    edge.close()
    assert _gone(pid)


def test_the_child_ends_with_a_killed_parent() -> None:
    """SIGKILL leaves no atexit: the child must see its pipe close and end by itself."""
    script = textwrap.dedent("""
        import sys, time
        from core.config import Scenario
        from uavmec.edge_lane import ForkedEdge
        edge = ForkedEdge(Scenario().with_(fleet={"count": 3}, sensors={"count": 1000}), "lyapunov", 10)
        print(edge._proc.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        assert not _gone(child)
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 10.0
        while not _gone(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _gone(child)
    finally:
        parent.kill()


def test_sim_forks_its_edge_layer_unless_serial(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`uavmec sim` pipelines on a multi-core machine; --serial runs one process; the files are the same."""
    from uavmec import edge_lane as lane
    from uavmec.cli import main

    forked: list[bool] = []
    real_open = lane.open_edge

    def spy(scn, alloc, slots, fork):  # type: ignore[no-untyped-def]
        forked.append(fork)
        return real_open(scn, alloc, slots, fork)

    monkeypatch.setattr("uavmec.engine.open_edge", spy)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    base = ["sim", "--uavs", "3", "--slots", "60", "--seed", "4", "--quiet", "--no-pictures"]
    assert main([*base, "--out", str(tmp_path / "p")]) == 0
    assert main([*base, "--out", str(tmp_path / "s"), "--serial"]) == 0
    assert forked == [True, False]
    assert (tmp_path / "p" / "timeseries.csv").read_bytes() == (tmp_path / "s" / "timeseries.csv").read_bytes()


def test_sim_checks_its_files_before_it_forks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """A bad --load-model is one line, before any process (the allocation child included) starts."""
    from uavmec.cli import main

    def no_fork(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise AssertionError("the run started")

    monkeypatch.setattr("uavmec.engine.open_edge", no_fork)
    bad = tmp_path / "bad.planner"
    bad.write_bytes(b"not a model")
    base = ["sim", "--uavs", "3", "--slots", "10", "--quiet", "--out", str(tmp_path / "out")]
    assert main([*base, "--policy", "learned", "--load-model", str(bad)]) == 2
    assert main([*base, "--policy", "dqn", "--load-model", str(tmp_path / "missing.ckpt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"uavmec: error: --load-model: planner model {bad}: not a uavmec planner model (no UAVMEC-PLANNER "
                   "header; a dqn checkpoint goes with --policy dqn)",
                   f"uavmec: error: --load-model {tmp_path / 'missing.ckpt'}: no such file"]
