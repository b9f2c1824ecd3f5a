"""uavmec planner-report's result files: a new shipped model is never reported with an old model's runs."""

from __future__ import annotations

import hashlib
from pathlib import Path

from uavmec.planner_model import DEFAULT_MODEL
from uavmec.planner_report import result_path


def test_learned_results_are_keyed_by_the_shipped_model() -> None:
    digest = hashlib.sha256(DEFAULT_MODEL.read_bytes()).hexdigest()[:12]
    assert result_path(Path("r"), "learned", 9, 3, 10_000) == Path(f"r/learned-{digest}-K9-seed3-10000.json")
    assert result_path(Path("r"), "greedy", 6, 0, 10_000) == Path("r/greedy-K6-seed0-10000.json")
