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
    # every problem is said at once: here the empty results folder too
    assert code == 2 and err.splitlines()[0] == f"uavmec: error: --notes {missing}: no such file", err
    assert not (tmp_path / "p.md").exists()


def test_rendering_an_empty_results_folder_keeps_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A wrong --results with --render would blank the report; it is one line and the report stays."""
    from uavmec.cli import main

    report = tmp_path / "planner.md"
    report.write_text("the old report\n")
    empty = tmp_path / "nothing-here"
    code = main(["planner-report", "--render", "--results", str(empty), "--out", str(report)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == (f"uavmec: error: --results {empty}: none of the 60 runs asked for is there (run "
                                 f"without --render to compute them, or name the folder that holds them)"), err
    assert report.read_text() == "the old report\n"


@pytest.mark.parametrize(("policies", "said"), [
    ("greedy,grredy", "unknown grredy"),
    (",", "names none"),
])
def test_unknown_policies_are_one_line_before_any_run(policies: str, said: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    from uavmec.cli import main

    code = main(["planner-report", "--policies", policies, "--results", str(tmp_path / "r"),
                 "--out", str(tmp_path / "p.md")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == (f"uavmec: error: --policies {policies!r}: {said} "
                                 f"(choose from greedy,coordinated,prior,learned,random,dqn)"), err
    assert not (tmp_path / "r").exists()  # nothing ran


def test_an_unwritable_report_is_one_line_before_any_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from uavmec.cli import main

    a_file = tmp_path / "a-file"
    a_file.write_text("")
    code = main(["planner-report", "--uavs", "3", "--seeds", "1", "--slots", "50", "--policies", "greedy",
                 "--results", str(tmp_path / "r"), "--out", str(a_file / "p.md")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == f"uavmec: error: --out {a_file / 'p.md'}: {a_file} is not a folder", err
    assert not (tmp_path / "r").exists()  # nothing ran


def _result(policy: str, k: int, seed: int, urgency: float) -> dict[str, object]:
    return {"policy": policy, "uavs": k, "seed": seed, "slots": 100, "mean_urgency": urgency, "std_urgency": 1.0,
            "mean_queue_bits": float("nan"), "mean_power_w": float("nan"), "deciles": [urgency] * 10,
            "wall_s": 1.0, "slots_per_s": 100.0, "train_steps": 0, "path_only": True}


def test_the_learned_planner_is_measured_against_its_own_prior_when_that_is_the_best_rule(tmp_path: Path) -> None:
    import json

    from uavmec.planner_report import render

    for seed in (0, 1, 2):
        for policy, u in (("greedy", 100.0), ("coordinated", 95.0), ("prior", 80.0 + seed), ("learned", 79.0)):
            p = result_path(tmp_path, policy, 9, seed, 100)
            p.write_text(json.dumps(_result(policy, 9, seed, u + 0.1 * seed)))
    text = render(tmp_path, tmp_path / "p.md", (9,), (0, 1, 2), 100)
    assert "Learned vs the best hand-written rule (prior): 2.5 % lower mean urgency, CIs overlap" in text
    for seed in (0, 1, 2):  # a learned planner worse than the rule, its CI apart from the rule's
        result_path(tmp_path, "learned", 9, seed, 100).write_text(json.dumps(_result("learned", 9, seed, 90.0)))
    text = render(tmp_path, tmp_path / "p.md", (9,), (0, 1, 2), 100)
    assert "Learned vs the best hand-written rule (prior): 11.0 % higher mean urgency, CIs apart" in text
    assert "| prior rule (the learned planner's hand-written prior, zero correction) | 3 | 81.1 ±" in text


def test_the_prior_row_flies_the_learned_planner_with_a_zero_correction() -> None:
    import numpy as np

    from core.config import Scenario
    from core.coverage import ScoringNet
    from uavmec.planner_report import one_run
    from uavmec.train import fly

    got = one_run(Scenario(), "prior", 3, 5, 60)
    want = fly(Scenario(), 3, 5, 60, "learned", ScoringNet.zeros())
    assert got["policy"] == "prior" and got["path_only"] and got["mean_urgency"] == float(np.mean(want))


def test_the_verdict_line_says_whether_the_cis_are_apart() -> None:
    from uavmec.train import versus_best_rule

    assert versus_best_rule((80.0, 1.0), (100.0, 2.0), "prior").startswith(
        "Learned vs the best hand-written rule (prior): 20.0 % lower mean urgency, CIs apart")
    assert "5.0 % higher mean urgency, CIs overlap" in versus_best_rule((105.0, 3.0), (100.0, 3.0), "greedy")
    assert "no CIs (one seed)" in versus_best_rule((90.0, float("nan")), (100.0, float("nan")), "greedy")


def test_train_eval_measures_the_model_against_every_rule_and_its_prior(capsys: pytest.CaptureFixture[str]) -> None:
    from uavmec.cli import main

    assert main(["train", "--eval", "--load-model", str(DEFAULT_MODEL), "--uavs", "3", "--eval-seeds", "1,2",
                 "--eval-slots", "40", "--quiet"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("K=3, seeds 1,2, 40 slots: greedy ") and all(
        f" {p} " in line for p in ("coordinated", "prior", "learned")), line
    assert "Learned vs the best hand-written rule (" in line and "CIs " in line, line


def test_validation_ranks_a_planner_that_only_hovers_below_the_prior() -> None:
    import numpy as np

    from core.config import Scenario
    from core.coverage import FEATURES, ScoringNet
    from uavmec.train import validate

    zero = ScoringNet.zeros(hidden=(4,))
    hover = ScoringNet({k: v.copy() for k, v in zero.params.items()}, (4,))
    h = FEATURES.index("hover")  # the correction's extremes: +0.3 on hovering, -0.3 on every move
    hover.params["l0.weight"][0, h], hover.params["l0.weight"][1, h], hover.params["l0.bias"][1] = 50.0, -50.0, 50.0
    hover.params["l1.weight"][0, :2] = (1.0, -1.0)
    scores = validate(Scenario(), {"zero": zero, "hover": hover}, (9,), (104,), 600)
    assert set(scores) == {"zero", "hover"} and all(np.isfinite(v) and v > 0 for v in scores.values())
    assert scores["hover"] > 1.05 * scores["zero"], scores  # measured 54.1 against 48.8


def test_train_keeps_the_net_that_validates_better_and_says_so(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    from uavmec.cli import main
    from uavmec.planner_model import load_planner

    out = tmp_path / "m.planner"
    assert main(["train", "--uavs", "3", "--seeds", "100", "--episode-slots", "100", "--steps", "40",
                 "--validation-seeds", "104", "--validation-slots", "60", "--out", str(out), "--quiet"]) == 0
    said = capsys.readouterr().out
    assert "validation (seeds 104, 60 slots, K = 3): trained " in said and "keeping the trained net" in said, said
    _, meta = load_planner(out)
    assert meta["validation"]["kept"] == "trained" and meta["validation"]["seeds"] == [104]
    # 40 path steps never leave the replay's warm-up: the trained net is the untrained one, and a tie keeps it
    g = meta["validation"]["geometric_mean_urgency"]
    assert g["trained"] == g["untrained"], g
    assert "--validation-seeds 104" in meta["trained_by"]
    assert main(["train", "--uavs", "3", "--seeds", "100", "--episode-slots", "100", "--steps", "20",
                 "--validation-seeds", "none", "--out", str(out), "--quiet"]) == 0
    assert "validation" not in capsys.readouterr().out and "validation" not in load_planner(out)[1]
    assert main(["train", "--validation-seeds", "104,x", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "uavmec: error: --validation-seeds '104,x' is not a list of integers (e.g. 6,9 or 100-103)", err
