"""Smoke test of `uavmec paper all --quick`: every claim C1-C19 decided, files in place."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from uavmec.cli import main


@pytest.mark.timeout(600)  # ~1.5 min on two idle cores; the margin is for a shared machine
def test_quick_all_decides_every_claim(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    assert main(["paper", "all", "--quick", "--workers", "2", "--quiet", "--out", str(out)]) == 0
    claims = json.loads((out / "claims.json").read_text())
    assert [c["id"] for c in claims] == [f"C{i}" for i in range(1, 20)]
    for c in claims:
        assert set(c) >= {"id", "figure", "statement", "holds", "evidence"}
        assert isinstance(c["holds"], bool)
        assert c["statement"] and c["figure"]
        assert c["evidence"], c["id"]
        for k, v in c["evidence"].items():
            assert isinstance(v, float) and math.isfinite(v), (c["id"], k, v)
    # Fig. 6's claims carry the distance sensitivity panel's verdicts.
    for cid in ("C11", "C12", "C13"):
        sens = next(c for c in claims if c["id"] == cid)["sensitivity"]
        assert set(sens) == {"200", "250", "300", "350", "400"}
    # Max-load runs f_max and P_max on every UAV: 80 + 5 W whatever V (MODEL.md §1.12).
    c14 = next(c for c in claims if c["id"] == "C14")
    assert c14["holds"] and c14["evidence"]["maxload_power_w_V6e+09"] == pytest.approx(85.0)
    report = (out / "REPORT.md").read_text()
    for i in range(1, 20):
        assert f"| C{i} |" in report
    assert "## Deviations from the paper" in report
    for png in ("fig4a_coverage", "fig4b_alpha", "fig5_gamma", "fig6_buffer", "fig6_sensitivity", "fig7_power"):
        assert (out / f"{png}.png").stat().st_size > 10_000
        assert f"({png}.png)" in report
    results = json.loads((out / "results.json").read_text())
    assert results["plan"]["quick"] is True
    assert len(results["gamma"]["M252"]) == 11
    assert (out / "coverage.csv").exists() and (out / "buffer.csv").exists()
