"""`uavmec up` in lock-step gives `uavmec sim`'s run under the authors' profile too (issue 18): gliding UAVs
(coverage and d_k every slot) and regional rates redrawn every slot, with DQN learning on."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from uavmec.launcher import uavmec_command

pytestmark = pytest.mark.timeout(240)
ARGS = ["--profile", "authors", "--uavs", "3", "--seed", "7", "--policy", "dqn", "--no-pictures", "--quiet"]


def test_up_lockstep_agrees_with_sim_under_the_authors_profile(tmp_path: Path) -> None:
    from uavmec.cli import main

    slots = 120  # past the replay warm-up (32 samples) and into learning
    assert main(["sim", *ARGS, "--slots", str(slots), "--out", str(tmp_path / "sim")]) == 0
    res = subprocess.run([*uavmec_command(), "up", *ARGS, "--slots", str(slots), "--out", str(tmp_path / "up"),
                          "--answer-timeout", "60"], capture_output=True, text=True, timeout=200)
    assert res.returncode == 0, res.stderr[-3000:]
    a, b = (tmp_path / "sim" / "timeseries.csv").read_text(), (tmp_path / "up" / "timeseries.csv").read_text()
    assert a == b
    assert "motion = \"glide\"" in (tmp_path / "up" / "scenario.toml").read_text()
