"""`uavmec paper compare NEW OLD` (uavmec/paper/compare.py): two runs' results, job by job, to the bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavmec.cli import main
from uavmec.paper import jobs as jb
from uavmec.paper.replay import ReplayResult, Trace
from uavmec.paper.store import Store

PATH = jb.PathJob("dqn_k9_m252_s0", "dqn", 9, 3, 40, trace=True)
REPLAY = jb.ReplayJob("dqn_k9_m252_s0/lyapunov/V6e+09/gateway", "dqn_k9_m252_s0", "lyapunov", 6e9)
OTHER = jb.PathJob("random_k9_m252_s1", "random", 9, 3, 40, seed=1)


def _store(out: Path, code: str, *, urgency_bump: float = 0.0, processed: int = 11, wall_s: float = 1.5,
           jobs: tuple[jb.PathJob, ...] = (PATH,)) -> Path:
    """A store like a `uavmec paper` run's: the path jobs in `jobs` and the replay of PATH."""
    st = Store(out, code, lambda _: None)
    rng = np.random.default_rng(0)
    for job in jobs:
        tr = Trace(rng.integers(0, 9, (40, 9)), rng.random((40, 9)), rng.random((40, 9))) if job.trace else None
        urgency = rng.random(40)
        urgency[3] += urgency_bump
        st.save(job, st.key_of(job), jb.PathOut(job.key, urgency, tr, 7, wall_s, 1.25, code))
    st.save(REPLAY, st.key_of(REPLAY, 9),
            jb.ReplayOut(REPLAY.key, ReplayResult(np.arange(40.0), np.ones(40), processed, 12), wall_s, 0.25, code), 9)
    return out


def _run(new: Path, old: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = main(["paper", "compare", str(new), str(old)])
    cap = capsys.readouterr()
    return rc, cap.out + cap.err


def test_the_same_results_of_other_code_are_the_same(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    new = _store(tmp_path / "new", "b" * 64, wall_s=9.0)  # other code, other timings: provenance only
    old = _store(tmp_path / "old", "a" * 64)
    rc, out = _run(new, old, capsys)
    assert rc == 0, out
    assert "2 jobs in both: 2 the same to the bit" in out and "0 differ" in out
    assert f"{new}: 2 by code bbbbbbbbbbbb; {old}: 2 by code aaaaaaaaaaaa" in out


def test_a_changed_array_or_result_figure_differs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    old = _store(tmp_path / "old", "a" * 64)
    rc, out = _run(_store(tmp_path / "urgency", "b" * 64, urgency_bump=1e-12), old, capsys)
    assert rc == 1
    assert "1 the same to the bit" in out and "1 differ" in out
    assert "differs: dqn_k9_m252_s0: urgency (max |difference| 1e-12)" in out
    rc, out = _run(_store(tmp_path / "bits", "b" * 64, processed=10), old, capsys)
    assert rc == 1
    assert f"differs: {REPLAY.key}: meta processed_bits" in out


def test_jobs_in_one_run_only_are_counted_not_compared(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    new = _store(tmp_path / "new", "b" * 64, jobs=(PATH, OTHER))
    old = _store(tmp_path / "old", "a" * 64)
    rc, out = _run(new, old, capsys)
    assert rc == 0, out
    assert f"2 jobs in both: 2 the same to the bit (every array and result figure), 0 differ; 1 only in {new}, " \
           f"0 only in {old}" in out


def test_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    old = _store(tmp_path / "old", "a" * 64)
    rc, out = _run(tmp_path / "nothing", old, capsys)
    assert rc == 2 and out.strip().count("\n") == 0
    assert "no job store there" in out and str(tmp_path / "nothing") in out
    assert main(["paper", "compare", str(old)]) == 2
    assert "give two output directories" in capsys.readouterr().err
    new = _store(tmp_path / "new", "b" * 64)
    (new / "jobs" / "broken.0123.npz").write_bytes(b"not a zip")
    rc, out = _run(new, old, capsys)
    assert rc == 0 and "unreadable, not compared:" in out and "broken.0123.npz" in out
