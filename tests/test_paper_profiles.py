"""`uavmec paper --profile`: every job under the chosen scenario profile, the default profile's job keys as they
were, the two profiles never mixed in one store, the float environment of each result, and REPORT.md's
side-by-side table of both profiles' claims (from synthetic claims.json inputs)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uavmec.cli import main
from uavmec.paper import experiments as ex
from uavmec.paper import jobs as jb
from uavmec.paper import report
from uavmec.paper.floatenv import describe, float_environment
from uavmec.paper.replay import ReplayResult
from uavmec.paper.run import OtherProfile, _manifest
from uavmec.paper.store import Store

CODE = "0" * 64


def _keys(plan: ex.Plan, tmp: Path) -> dict[str, str]:
    st = Store(tmp, CODE, lambda _: None)
    paths, replays = ex.path_jobs(ex.FIGURES, plan), ex.replay_jobs(ex.FIGURES, plan)
    uavs = {j.key: j.uavs for j in paths}
    out = {j.key: st.key_of(j) for j in paths}
    return out | {r.key: st.key_of(r, uavs[r.trace_key]) for r in replays}


@pytest.mark.parametrize(("quick", "n", "pinned"), [(True, 156, "d7898f1ce0e5d6ca"), (False, 544, "3185cdb753fec1dd")])
def test_the_paper_profile_keeps_every_job_key(tmp_path: Path, quick: bool, n: int, pinned: str) -> None:
    # Pinned from the store's keys before profiles existed (same code string): a store of the default
    # profile stays valid.
    keys = _keys(ex.Plan.make(quick), tmp_path)
    items = sorted((f"{quick}:{k}", v) for k, v in keys.items())
    assert len(items) == n
    assert hashlib.sha256(json.dumps(items).encode()).hexdigest()[:16] == pinned
    assert "profile" not in ex.Plan.make(quick).as_dict()


def test_authors_jobs_run_its_world_with_the_figures_values(tmp_path: Path) -> None:
    plan = ex.Plan.make(True, profile="authors")
    assert plan.as_dict()["profile"] == "authors"
    authors, paper = _keys(plan, tmp_path / "a"), _keys(ex.Plan.make(True), tmp_path / "p")
    assert authors.keys() == paper.keys() and not set(authors.values()) & set(paper.values())
    jobs = {j.key: j for j in ex.path_jobs(ex.FIGURES, plan)}
    scn = jobs["dqn_k9_m252_s0"].scenario()
    # the profile's world ...
    assert (scn.fleet.motion, scn.fleet.step_m, scn.sensors.rate_unit, scn.sensors.rate_scope) == (
        "glide", 40.0, "second", "region")
    # ... and the figure's own K, sight, discount (the profile's K = 6 does not win)
    assert (scn.fleet.count, scn.learning.sight_m, scn.learning.discount) == (9, 3, 0.8)
    assert jobs["random_k6_s1"].scenario().fleet.count == 6 and jobs["random_k6_s1"].scenario().seed == 1
    low = jobs["dqn_k9_m252_low_s0"].scenario().sensors
    assert (low.rate_min_bits, low.rate_max_bits) == (140.0, 150.0)  # Fig. 7's halved rate of theirs
    replays = {r.key: r for r in ex.replay_jobs(ex.FIGURES, plan)}
    r6 = replays["dqn_k9_m252_s0/lyapunov/V6e+09/gateway"].scenario(9)
    assert (r6.lyapunov.V, r6.fleet.count) == (6e9, 9)  # Fig. 6's V, not the profile's 1e10
    assert r6.radio.noise_dbm_per_hz == pytest.approx(-166.9897, abs=1e-4)
    gammas = [j for j in jobs.values() if j.key.startswith("gamma_")]
    assert {j.discount for j in gammas} == set(ex.GAMMAS) - {0.8}  # the sweep still sweeps
    assert {j.profile for j in jobs.values()} == {"authors"} == {r.profile for r in replays.values()}


def _out(job: jb.ReplayJob, env: dict[str, Any] | None) -> jb.ReplayOut:
    return jb.ReplayOut(job.key, ReplayResult(np.arange(5.0), np.ones(5), 1, 2), 0.1, 0.1, CODE, env)


def test_a_store_of_the_other_profile_is_recomputed_with_a_console_line(tmp_path: Path) -> None:
    said: list[str] = []
    paper = ex.replay_jobs(("buffer",), ex.Plan.make(True))[0]
    authors = ex.replay_jobs(("buffer",), ex.Plan.make(True, profile="authors"))[0]
    st = Store(tmp_path, CODE, said.append)
    st.keys[paper.trace_key] = "t" * 20
    st.save(paper, st.key_of(paper, 9), _out(paper, None), 9)
    assert st.load(authors, st.key_of(authors, 9)) is None
    st.report_stale()
    assert said == [f"store: 1 result(s) in {tmp_path / 'jobs'} were computed under --profile paper (this run: "
                    "--profile authors): not used, recomputing them"]


def test_a_directory_with_the_other_profiles_run_is_refused(tmp_path: Path) -> None:
    """One store, one profile: a second profile's run must not rewrite the first one's manifest."""
    st = Store(tmp_path, CODE, print)
    st.write_manifest({"figures": ["buffer"], "plan": ex.Plan.make(True).as_dict(), "invocations": [{"computed": 1}]})
    with pytest.raises(OtherProfile, match=r"holds a --profile paper run; give --profile authors its own --out DIR"):
        _manifest(st, ("buffer",), ex.Plan.make(True, profile="authors"))
    assert st.manifest()["invocations"] == [{"computed": 1}]
    assert _manifest(st, ("buffer",), ex.Plan.make(True))["invocations"] == [{"computed": 1}]  # same profile: resumes


def test_the_other_profiles_directory_is_one_line_on_the_console(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    Store(tmp_path, CODE, print).write_manifest({"figures": ["buffer"], "plan": ex.Plan.make(True).as_dict(),
                                                 "invocations": [{"computed": 1}]})
    code = main(["paper", "buffer", "--quick", "--profile", "authors", "--out", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and f"{tmp_path} holds a --profile paper run" in err


def test_results_record_their_float_environment_and_mixing_is_said(tmp_path: Path) -> None:
    env = float_environment()
    assert env["numpy"] == np.__version__ and env["torch_cpu"] in ("DEFAULT", "AVX2", "AVX512", "ZVECTOR", "VSX")
    assert isinstance(env["numpy_dispatch"], list) and env["cpu"]
    said: list[str] = []
    st = Store(tmp_path, CODE, said.append)
    jobs = ex.replay_jobs(("buffer",), ex.Plan.make(True))[:3]
    st.keys[jobs[0].trace_key] = "t" * 20
    other = env | {"numpy_dispatch": ["X86_V9"], "torch_cpu": "DEFAULT"}  # differs from any real one
    for job, e in zip(jobs, (env, env, other), strict=True):
        st.save(job, st.key_of(job, 9), _out(job, e), 9)
    got = [st.load(j, st.key_of(j, 9)) for j in jobs]
    assert [g.float_env for g in got if g is not None] == [env, env, other]
    st.report_float_envs([g for g in got if g is not None][:2])
    assert said == []  # one environment: nothing to say
    st.report_float_envs([g for g in got if g is not None])
    assert len(said) == 1 and "come from 2 float environments" in said[0] and "torch 2" in said[0]
    assert "2 in [" in said[0] and "X86_V9" in said[0] and "CPU capability DEFAULT" in said[0]
    assert describe(None) == "not recorded"


def _claim(cid: str, verdict: str, runs: int, margin: float | None) -> dict[str, Any]:
    return {"id": cid, "figure": "4a", "statement": f"statement of {cid}", "verdict": verdict, "runs": runs,
            "runs_needed": 5, "margin": margin, "reason": "r", "evidence": {"x": 1.0}}


def _run_dir(root: Path, name: str, profile: str | None, claims: list[dict[str, Any]]) -> Path:
    d = root / name
    d.mkdir()
    plan = ex.Plan.make(False).as_dict() | ({} if profile is None else {"profile": profile})
    (d / "claims.json").write_text(json.dumps(claims))
    (d / "results.json").write_text(json.dumps({"format": 2, "plan": plan}))
    return d


def test_report_shows_both_profiles_claims_side_by_side(tmp_path: Path) -> None:
    paper = [_claim("C1", "holds", 5, 1.8), _claim("C2", "undecided", 5, 0.4), _claim("C14", "holds", 5, 0.02)]
    authors = [_claim("C1", "fails", 5, -2.5), _claim("C2", "undecided", 5, -0.3), _claim("C14", "holds", 5, 0.0)]
    other = report.other_run(_run_dir(tmp_path, "authors", "authors", authors), "paper")
    assert other["profile"] == "authors"
    lines = report.profiles_section("paper", paper, ex.Plan.make(False).as_dict(), other)
    text = "\n".join(lines)
    assert "| claim | verdict, paper | verdict, authors | runs (paper / authors) | margin (paper / authors) |" in text
    assert "| C1 | **holds** | **fails** | 5 / 5 | 1.8 / -2.5 |" in text
    assert "| C2 | **undecided** | **undecided** | 5 / 5 | 0.4 / -0.3 |" in text
    assert "| C14 | **holds** | **holds** | 5 / 5 | 0.02 / 0 |" in text
    changed = [ln for ln in lines if ln.startswith("* ")]
    assert changed == ["* **C1** holds under the paper profile and fails under the authors profile (margin 1.8 -> "
                       "-2.5, runs 5 / 5): statement of C1"]
    assert "1 of 3 claims change verdict between the profiles:" in text
    assert "different plans" not in text
    # from the authors' side the paper profile's column still comes first
    back = report.other_run(_run_dir(tmp_path, "paper", None, paper), "authors")
    assert report.profiles_section("authors", authors, ex.Plan.make(False, profile="authors").as_dict(), back)[4:] \
        == lines[4:]
    quick = ex.Plan.make(True, profile="authors").as_dict()
    assert "different plans" in "\n".join(report.profiles_section("authors", authors, quick, back))


def test_a_wrong_compare_directory_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    same = _run_dir(tmp_path, "p2", None, [_claim("C1", "holds", 5, 1.0)])
    with pytest.raises(report.BadCompare, match="also under --profile paper"):
        report.other_run(same, "paper")
    with pytest.raises(report.BadCompare, match=r"claims\.json and results\.json"):
        report.other_run(tmp_path / "nowhere", "paper")
    out = tmp_path / "run"
    assert main(["paper", "all", "--quick", "--out", str(out), "--compare", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--compare" in err and not out.exists()


def test_bad_profile_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["paper", "all", "--quick", "--profile", "nope", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "uavmec paper: --profile: unknown profile 'nope' (known: paper, authors)"
    assert main(["paper", "rerender", str(tmp_path), "--profile", "authors"]) == 2
    assert "the run's profile is in its store" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
