"""Smoke test of `uavmec paper all --quick`: every claim C1-C19 decided, files in place; the job store
resumes a finished run from disk, recomputes a damaged result, and `rerender` rebuilds from it alone."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest

from uavmec.cli import main
from uavmec.paper import jobs


def _same_code(first: str) -> None:
    """The resume checks need one version of the code: in a tree that another process edits meanwhile, the
    store rightly recomputes everything."""
    if jobs.code_hash(refresh=True) != first:
        pytest.skip("source files of the jobs changed during the test (edited meanwhile): resume not checkable")

QUICK = ["paper", "all", "--quick", "--workers", "2", "--quiet"]


def _check_outputs(out: Path) -> list[dict[str, object]]:
    claims = json.loads((out / "claims.json").read_text())
    assert [c["id"] for c in claims] == [f"C{i}" for i in range(1, 20)]
    for c in claims:
        assert set(c) >= {"id", "figure", "statement", "verdict", "runs", "runs_needed", "margin", "reason",
                          "evidence"}
        assert c["verdict"] in ("holds", "fails", "undecided")
        assert c["statement"] and c["figure"] and c["reason"]
        assert c["evidence"], c["id"]
        for k, v in c["evidence"].items():
            assert isinstance(v, float) and math.isfinite(v), (c["id"], k, v)
    # 2 seeds, 2 runs per Fig. 5 point: every spread-based claim is undecided, whatever its numbers
    for c in claims[:13]:
        assert c["verdict"] == "undecided" and c["runs"] == 2 and c["margin"] is None, c["id"]
    # Fig. 6's claims carry the distance sensitivity panel's verdicts.
    for cid in ("C11", "C12", "C13"):
        sens = next(c for c in claims if c["id"] == cid)["sensitivity"]
        assert set(sens) == {"200", "250", "300", "350", "400"}
    # Max-load runs f_max and P_max on every UAV: 80 + 5 W whatever V (MODEL.md §1.12).
    c14 = next(c for c in claims if c["id"] == "C14")
    assert c14["verdict"] == "holds" and c14["evidence"]["maxload_power_w_V6e+09"] == pytest.approx(85.0)
    report = (out / "REPORT.md").read_text()
    assert report.splitlines()[2].startswith("**Smoke test (`--quick`)")
    assert "verdicts and figures mean nothing" in report
    n = {v: sum(c["verdict"] == v for c in claims) for v in ("holds", "fails", "undecided")}
    assert f"{n['holds']} of 19 claims hold, {n['fails']} fail, {n['undecided']} undecided" in report
    for i in range(1, 20):
        assert f"| C{i} |" in report
    assert "## Deviations from the paper" in report
    for png in ("fig4a_coverage", "fig4b_alpha", "fig5_gamma", "fig6_buffer", "fig6_sensitivity", "fig7_power"):
        assert (out / f"{png}.png").stat().st_size > 10_000
        assert f"({png}.png)" in report
    results = json.loads((out / "results.json").read_text())
    assert results["plan"]["quick"] is True and results["plan"]["seeds"] == 2
    assert len(results["gamma"]["M252"]) == 11
    assert len(results["coverage"]["dqn_k9_m252"]["runs"]["mean"]) == 2
    assert (out / "coverage.csv").exists() and (out / "buffer.csv").exists()
    return claims


@pytest.mark.timeout(900)  # ~2 min on two idle cores; the margin is for a shared machine
def test_quick_all_decides_every_claim_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "paper"
    first = jobs.code_hash(refresh=True)
    assert main([*QUICK, "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "smoke test" in said and "mean nothing" in said
    claims = _check_outputs(out)
    stored = sorted((out / "jobs").glob("*.npz"))
    assert len(stored) == 156

    # a finished run: nothing recomputed, outputs kept, in seconds
    _same_code(first)
    t0 = time.perf_counter()
    assert main([*QUICK, "--out", str(out)]) == 0
    assert time.perf_counter() - t0 < 10
    said = capsys.readouterr().out
    assert "all 156 jobs already done" in said and "up to date" in said

    # a damaged result and a missing one are recomputed; the others are read
    stored[0].write_bytes(stored[0].read_bytes()[:100])
    stored[1].unlink()
    _same_code(first)
    assert main([*QUICK[:3], "--workers", "1", "--quiet", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"{stored[0].name} is unreadable" in said and "154 of 156 jobs already done" in said
    assert json.loads((out / "claims.json").read_text()) == claims

    # rerender from the store alone
    _same_code(first)
    (out / "REPORT.md").unlink()
    (out / "fig5_gamma.png").unlink()
    assert main(["paper", "rerender", str(out)]) == 0
    assert json.loads((out / "claims.json").read_text()) == claims
    assert (out / "fig5_gamma.png").exists() and "| C19 |" in (out / "REPORT.md").read_text()
    # results.json counts every recorded invocation's work, not the rerender's own (none)
    done = json.loads((out / "results.json").read_text())["jobs"]
    assert done["computed"] == 156 + 2 and done["invocations"] == 2 and done["pool_wall_s"] > 1

    # after an edit of the jobs' sources, rerender still renders the last run's results, and says so
    capsys.readouterr()
    monkeypatch.setattr(jobs, "code_hash", lambda refresh=False: "f" * 64)
    assert main(["paper", "rerender", str(out)]) == 0
    said = capsys.readouterr().out
    assert "rendering that run's results" in said and "computed by other code" not in said
    assert json.loads((out / "claims.json").read_text()) == claims
