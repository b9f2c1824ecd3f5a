"""Opt-in (-m slow, minutes to an hour): this project under `--profile authors` against the authors' own code.

bench/authors_crosscheck.py runs their environment loop (their sensor, map and UAV code, random actions)
from a checkout of their repository, UAVMEC_AUTHORS_CHECKOUT=PATH (GitHub wan-s17/Simulation-of-UAV-based-
edge-data-processing-Dqn-based-path-planning-; never vendored). Five seeds of theirs and five of
`uavmec sim --profile authors --policy random`, 300 slots at K = 6: the two mean urgency curves agree within
their 95 % bands at every 30-slot window. Their loop takes about 15 minutes a seed on a loaded 2-core machine;
UAVMEC_AUTHORS_JOBS=N runs N seeds at once, UAVMEC_AUTHORS_CURVES=FILE reuses the curves of an earlier run
of the script (it must hold five seeds of 300 slots at K = 6).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

SEEDS = "0-4"


@pytest.mark.slow
@pytest.mark.timeout(3 * 3600)
def test_authors_profile_agrees_with_their_code(tmp_path: Path) -> None:
    from authors_crosscheck import compare, main, our_curve, window_stats

    reuse = os.environ.get("UAVMEC_AUTHORS_CURVES")
    if reuse:
        theirs = json.loads(Path(reuse).read_text())
    else:
        checkout = os.environ.get("UAVMEC_AUTHORS_CHECKOUT")
        if not checkout:
            pytest.skip("set UAVMEC_AUTHORS_CHECKOUT to a checkout of the authors' repository")
        out = tmp_path / "authors.json"
        assert main([checkout, "--seeds", SEEDS, "--slots", "300", "--uavs", "6", "--out", str(out),
                     "--jobs", os.environ.get("UAVMEC_AUTHORS_JOBS", "1")]) == 0
        theirs = json.loads(out.read_text())
    assert theirs["uavs"] == 6 and theirs["slots"] == 300 and len(theirs["curves"]) >= 5
    ours = window_stats([our_curve(seed, 300) for seed in range(5)])
    rows = compare(ours, window_stats(theirs["curves"]))
    assert all(r["agree"] for r in rows), rows
