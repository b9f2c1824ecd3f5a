"""The job store of `uavmec paper` (uavmec/paper/store.py): keys, round trips, and what it refuses."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from uavmec.paper import jobs as jb
from uavmec.paper.replay import ReplayResult, Trace
from uavmec.paper.store import Store

PATH = jb.PathJob("dqn_k9_m252_s0", "dqn", 9, 3, 40, trace=True)
REPLAY = jb.ReplayJob("dqn_k9_m252_s0/lyapunov/V6e+09/gateway", "dqn_k9_m252_s0", "lyapunov", 6e9)


def _path_out(code: str) -> jb.PathOut:
    rng = np.random.default_rng(0)
    tr = Trace(rng.integers(0, 9, (40, 9)), rng.random((40, 9)), rng.random((40, 9)))
    return jb.PathOut(PATH.key, rng.random(40), tr, 7, 1.5, 1.25, code)


def _replay_out(code: str) -> jb.ReplayOut:
    return jb.ReplayOut(REPLAY.key, ReplayResult(np.arange(40.0), np.ones(40), 11, 12), 0.5, 0.25, code)


def _store(out: Path, code: str, said: list[str]) -> Store:
    st = Store(out, code, said.append)
    return st


def test_round_trip_is_exact(tmp_path: Path) -> None:
    said: list[str] = []
    st = _store(tmp_path, "a" * 64, said)
    k = st.key_of(PATH)
    kr = st.key_of(REPLAY, 9)
    assert st.load(PATH, k) is None and said == []  # nothing there yet: no console line
    st.save(PATH, k, _path_out(st.code))
    st.save(REPLAY, kr, _replay_out(st.code), 9)
    got = st.load(PATH, k)
    assert isinstance(got, jb.PathOut) and got.trace is not None
    want = _path_out(st.code)
    assert want.trace is not None
    np.testing.assert_array_equal(got.urgency, want.urgency)
    for a, b in zip(got.trace, want.trace, strict=True):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    assert (got.train_steps, got.cpu_s, got.code) == (7, 1.25, st.code)
    rep = st.load(REPLAY, kr)
    assert isinstance(rep, jb.ReplayOut) and rep.result.processed_bits == 11
    np.testing.assert_array_equal(rep.result.mean_queue_bits, np.arange(40.0))
    assert not list(tmp_path.glob("jobs/*.tmp"))


def test_keys_change_with_spec_code_and_trace(tmp_path: Path) -> None:
    st = _store(tmp_path, "a" * 64, [])
    k = st.key_of(PATH)
    assert st.key_of(PATH) == k
    assert st.key_of(jb.PathJob(PATH.key, "dqn", 9, 3, 41, trace=True)) != k  # horizon
    assert st.key_of(jb.PathJob(PATH.key, "dqn", 9, 3, 40, seed=1, trace=True)) != k  # seed
    assert _store(tmp_path, "b" * 64, []).key_of(PATH) != k  # code
    st.key_of(PATH)
    kr = st.key_of(REPLAY, 9)
    st.keys[PATH.key] = "another trace"
    assert st.key_of(REPLAY, 9) != kr  # a replay's key follows its trace's


def test_other_code_is_recomputed_with_a_console_line(tmp_path: Path) -> None:
    a = _store(tmp_path, "a" * 64, [])
    a.save(PATH, a.key_of(PATH), _path_out(a.code))
    said: list[str] = []
    b = _store(tmp_path, "b" * 64, said)
    assert b.load(PATH, b.key_of(PATH)) is None
    b.report_stale()
    assert len(said) == 1 and "1 result(s)" in said[0] and "by other code (aaaaaaaaaaaa; this code is bbbbbbbbbbbb)" \
        in said[0] and "recomputing" in said[0]


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty", "renamed"])
def test_damaged_result_is_recomputed_not_fatal(tmp_path: Path, damage: str) -> None:
    said: list[str] = []
    st = _store(tmp_path, "a" * 64, said)
    k = st.key_of(PATH)
    st.save(PATH, k, _path_out(st.code))
    p = st.path(PATH.key, k)
    if damage == "truncate":
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    elif damage == "garbage":
        p.write_bytes(b"\x00not a zip" * 100)
    elif damage == "empty":
        p.write_bytes(b"")
    else:  # another job's file under this job's name
        other = jb.PathJob("dqn_k9_m168_s0", "dqn", 9, 2, 40)
        ko = st.key_of(other)
        st.save(other, ko, _path_out(st.code)._replace(key=other.key))
        shutil.copy(st.path(other.key, ko), p)
    assert st.load(PATH, k) is None
    assert len(said) == 1 and "unreadable" in said[0] and "recomputing" in said[0]
    assert not p.exists()


def test_the_report_attributes_the_jobs_of_interrupted_invocations() -> None:
    from uavmec.paper import report

    run = {"computed": 526, "wall_s": 7503.0, "workers": 2, "executor": "local", "finished": "today"}
    said = report._invocations({"jobs": 544, "invocations": [run]})
    assert said.startswith("7503 s wall over 1 invocation(s)") and "the other 18 jobs were computed by invocations " \
        "that were interrupted" in said
    assert "interrupted" not in report._invocations({"jobs": 526, "invocations": [run]})
    assert "interrupted" not in report._invocations({"jobs": 500, "invocations": [run]})  # some computed twice
