"""Which file a learned run's agent or cloud reads its planner model from (runtime.service.with_local_model):
RunMeta names the twin's path, which on another host (or container) may not exist."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from protocol.messages import RunMeta
from runtime.service import ServiceError, ServiceOptions, with_local_model
from uavmec.planner_model import DEFAULT_MODEL

SHA = hashlib.sha256(DEFAULT_MODEL.read_bytes()).hexdigest()


def _meta(model: str, sha: str = SHA, policy: str = "learned") -> RunMeta:
    return RunMeta(run_id="r", uavmec_version="0", seed=0, uavs=3, slots=10, policy=policy, alloc="lyapunov",  # type: ignore[arg-type]
                   mode="lockstep", model=model, model_sha256=sha, scenario_toml="", started_unix_ns=0)


def test_the_twins_path_when_it_is_here(tmp_path: Path) -> None:
    copy = tmp_path / "m.planner"
    copy.write_bytes(DEFAULT_MODEL.read_bytes())
    assert with_local_model(_meta(str(copy)), ServiceOptions(model_candidates=(DEFAULT_MODEL,))).model == str(copy)


def test_the_packaged_model_when_the_twins_path_is_another_hosts() -> None:
    meta = _meta("/home/someone-else/venv/models/coverage-q.planner")
    assert with_local_model(meta, ServiceOptions(model_candidates=(DEFAULT_MODEL,))).model == str(DEFAULT_MODEL)


def test_an_explicit_copy_wins_and_must_be_the_runs_file(tmp_path: Path) -> None:
    copy, other = tmp_path / "copy.planner", tmp_path / "other.planner"
    copy.write_bytes(DEFAULT_MODEL.read_bytes())
    other.write_bytes(DEFAULT_MODEL.read_bytes() + b"x")
    meta = _meta(str(DEFAULT_MODEL))
    assert with_local_model(meta, ServiceOptions(planner_model=copy)).model == str(copy)
    with pytest.raises(ServiceError, match=r"--planner-model .*other\.planner: not the run's model \(SHA-256"):
        with_local_model(meta, ServiceOptions(planner_model=other))
    with pytest.raises(ServiceError, match=r"--planner-model .*none\.planner: cannot read it"):
        with_local_model(meta, ServiceOptions(planner_model=tmp_path / "none.planner"))


def test_no_copy_here_is_one_line_saying_what_to_give() -> None:
    meta = _meta("/elsewhere/trained.planner", sha="ab" * 32)
    with pytest.raises(ServiceError, match=r"/elsewhere/trained\.planner is not on this host: give --planner-model"):
        with_local_model(meta, ServiceOptions(model_candidates=(DEFAULT_MODEL,)))


def test_other_policies_need_no_model() -> None:
    meta = _meta("", sha="", policy="dqn")
    assert with_local_model(meta, ServiceOptions()) is meta
