"""The in-process engine and `uavmec sim`: determinism, the files it writes, checkpoints, evaluation."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from core.config import Scenario
from uavmec.cli import main
from uavmec.engine import RunOptions, run
from uavmec.runlog import WALL_CLOCK_KEYS

SMALL = Scenario().with_(fleet={"count": 3}, sensors={"count": 4000}, seed=11)
SUMMARY_KEYS = ("mean_urgency", "std_urgency", "mean_queue_bits", "final_mean_queue_bits", "mean_power_w",
                "collected_bits", "generated_bits", "sensor_buffer_bits", "queue_bits_end", "processed_bits",
                "offloaded_bits", "slots", "uavs", "seed", "wall_s", "slots_per_s")


def test_dqn_runs_are_identical_for_a_seed() -> None:
    """Learning on, past the warm-up and a target sync: two runs agree bit for bit, another seed does not."""
    opts = RunOptions(slots=700, policy="dqn", progress=False)
    a, b = run(SMALL, opts), run(SMALL, opts)
    c = run(SMALL.with_(seed=12), RunOptions(slots=100, policy="dqn", progress=False))
    assert a.train_steps == b.train_steps > 100  # past target sync G = 100
    for name in ("urgency", "queue_bits", "action", "uav_x_m", "uav_y_m", "power_w", "collected_bits"):
        np.testing.assert_array_equal(getattr(a.log, name), getattr(b.log, name), err_msg=name)
    assert a.mean_loss == b.mean_loss and a.books == b.books
    assert not np.array_equal(a.log.action[:100], c.log.action)
    assert a.books.balanced and c.books.balanced


def _sim(out: Path, *extra: str) -> dict:
    code = main(["sim", "--uavs", "3", "--slots", "60", "--seed", "4", "--out", str(out), "--quiet", *extra])
    assert code == 0
    return json.loads((out / "summary.json").read_text())


def test_sim_writes_summary_timeseries_and_pictures(tmp_path: Path) -> None:
    s = _sim(tmp_path / "a", "--policy", "random")
    for key in SUMMARY_KEYS:
        assert key in s, key
    assert s["slots"] == 60 and s["uavs"] == 3 and s["seed"] == 4
    # the books: every generated bit is somewhere, exactly
    assert s["generated_bits"] == (s["sensor_buffer_bits"] + s["queue_bits_end"] + s["processed_bits"]
                                   + s["offloaded_bits"])
    rows = list(csv.DictReader((tmp_path / "a" / "timeseries.csv").open()))
    assert len(rows) == 60
    assert {"slot", "urgency", "mean_queue_bits", "weighted_power_w", "x2_m", "y2_m", "queue2_bits",
            "action2"} <= set(rows[0])
    assert [int(r["slot"]) for r in rows] == list(range(60))
    assert float(rows[-1]["urgency"]) == pytest.approx(s["final_urgency"])
    pngs = sorted(p.name for p in (tmp_path / "a").glob("*.png"))
    assert len(pngs) >= 2 and all((tmp_path / "a" / p).stat().st_size > 5000 for p in pngs)


def test_same_command_twice_same_files(tmp_path: Path) -> None:
    a, b = _sim(tmp_path / "a", "--no-pictures"), _sim(tmp_path / "b", "--no-pictures")
    for k in WALL_CLOCK_KEYS:
        a.pop(k), b.pop(k)
    assert a == b
    assert (tmp_path / "a" / "timeseries.csv").read_bytes() == (tmp_path / "b" / "timeseries.csv").read_bytes()


def test_save_load_and_evaluate(tmp_path: Path) -> None:
    model = tmp_path / "m.pt"
    trained = _sim(tmp_path / "t", "--policy", "dqn", "--no-pictures", "--save-model", str(model))
    assert model.stat().st_size > 1_000_000 and trained["learn"] is True
    ev = _sim(tmp_path / "e", "--policy", "dqn", "--no-pictures", "--load-model", str(model), "--eval")
    assert ev["learn"] is False and ev["train_steps"] == trained["train_steps"]  # nothing more trained
    again = _sim(tmp_path / "e2", "--policy", "dqn", "--no-pictures", "--load-model", str(model), "--eval")
    assert ev["mean_urgency"] == again["mean_urgency"]


def test_bad_invocations_are_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--policy", "dqn", "--slots", "5", "--eval", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "needs --load-model" in capsys.readouterr().err
    assert main(["sim", "--policy", "dqn", "--slots", "5", "--load-model", str(tmp_path / "none.pt"), "--out",
                 str(tmp_path / "y"), "--quiet"]) == 2
    assert "none.pt" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensors]\nrate_min_bits = -1\n")
    assert main(["sim", "--slots", "5", "--config", str(bad), "--out", str(tmp_path / "z"), "--quiet"]) == 2
    assert "rate_min_bits" in capsys.readouterr().err


def test_allocation_among_live_uavs_only() -> None:
    from core.allocate import allocate_live, allocator_for
    from core.lyapunov import allocate

    scn = Scenario()
    alloc = allocator_for(scn, "lyapunov")
    rng = np.random.default_rng(3)
    q, g = rng.uniform(1e4, 1e6, 9), 10 ** rng.uniform(-9, -6, 9)
    live = np.array([1, 1, 0, 1, 0, 1, 1, 1, 1], dtype=bool)
    a = allocate_live(alloc, q, g, live)
    assert (a.f_hz[~live] == 0).all() and (a.p_w[~live] == 0).all() and (a.share[~live] == 0).all()
    ref = allocate(q[live], g[live], scn.lyapunov.V, weights=np.full(7, 1 / 9))
    np.testing.assert_allclose(a.share[live], ref.share, rtol=1e-12)
    np.testing.assert_allclose(a.f_hz[live], ref.f_hz, rtol=1e-12)
    full = allocate_live(alloc, q, g, np.ones(9, dtype=bool))
    np.testing.assert_array_equal(full.share, alloc(q, g).share)
    # the survivors take the band the others left: none gets less than with everyone up
    assert a.share.sum() <= 1 + 1e-12 and (a.share[live] >= full.share[live] - 1e-12).all()
    assert allocate_live(alloc, q, g, np.zeros(9, dtype=bool)).share.sum() == 0
