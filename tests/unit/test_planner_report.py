"""uavmec planner-report's result files: a new shipped model is never reported with an old model's runs."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from uavmec.planner_model import DEFAULT_MODEL
from uavmec.planner_report import result_path


def test_learned_results_are_keyed_by_the_shipped_model() -> None:
    digest = hashlib.sha256(DEFAULT_MODEL.read_bytes()).hexdigest()[:12]
    assert result_path(Path("r"), "learned", 9, 3, 10_000) == Path(f"r/learned-{digest}-K9-seed3-10000.json")
    assert result_path(Path("r"), "greedy", 6, 0, 10_000) == Path("r/greedy-K6-seed0-10000.json")


def test_a_missing_notes_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from uavmec.cli import main

    missing = tmp_path / "notes.md"
    code = main(["planner-report", "--render", "--results", str(tmp_path), "--out", str(tmp_path / "p.md"),
                 "--notes", str(missing)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == f"uavmec planner-report: --notes {missing}: no such file"
    assert not (tmp_path / "p.md").exists()
