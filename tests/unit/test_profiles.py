"""Scenario profiles (issue 18): the paper's default and the authors' simulator (MODEL.md §2.4).

Gliding UAVs, regional per-second rates with per-slot redraws, the shipped profile table, bad input,
and this project's urgency curve under the authors' profile against the committed reference curves of
their own code (bench/authors_crosscheck.py).
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.books import Books
from core.config import ConfigError, Scenario
from core.kinematics import waypoints
from core.profiles import PROFILES, profile_of, profile_scenario, profile_values
from twin import sensors as sn
from twin import world as w

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "tests" / "data" / "authors_reference.json"
AUTHORS = profile_scenario("authors")
SMALL_AUTHORS = AUTHORS.with_(sensors={"count": 3000})


def test_paper_is_the_default_and_authors_is_their_main_loop() -> None:
    assert PROFILES[0] == "paper"
    assert profile_scenario("paper") == profile_scenario(None) == Scenario()
    a = AUTHORS
    assert (a.fleet.count, a.fleet.step_m, a.fleet.motion, a.lyapunov.V) == (6, 40.0, "glide", 1e10)
    assert a.fleet.step_m / a.fleet.slots_per_step / a.slot_s == 16.0  # m/s: 8 m every 0.5 s slot
    assert (a.sensors.rate_unit, a.sensors.rate_scope) == ("second", "region")
    assert (a.sensors.rate_min_bits, a.sensors.rate_max_bits) == (280.0, 300.0)
    assert (a.sensors.rate_redraw_min, a.sensors.rate_redraw_max, a.sensors.border_m) == (0.9, 1.2, 10.0)
    assert a.radio.noise_w_per_hz == pytest.approx(2e-20, rel=1e-12)
    assert profile_of(a) == "authors" and profile_of(Scenario()) == "paper"
    assert profile_values("paper").keys() == profile_values("authors").keys()
    # every other value is the paper's
    assert a.with_(fleet={"count": 9, "step_m": 8.0, "motion": "jump"}, lyapunov={"V": 6e9},
                   radio={"noise_dbm_per_hz": -167.0}, sensors=Scenario().sensors) == Scenario()


def test_a_config_may_add_values_but_not_contradict(tmp_path: Path) -> None:
    ok = tmp_path / "ok.toml"
    ok.write_text("seed = 4\n[sensors]\ncount = 5000\n[fleet]\ncount = 6\n")
    s = profile_scenario("authors", ok)
    assert (s.seed, s.sensors.count, s.fleet.motion) == (4, 5000, "glide")
    bad = tmp_path / "bad.toml"
    bad.write_text("[fleet]\ncount = 9\nmotion = \"jump\"\n[lyapunov]\nV = 6e9\n")
    with pytest.raises(ConfigError) as err:
        profile_scenario("authors", bad)
    text = str(err.value)
    assert "\n" not in text and "fleet.count = 9 (profile 6)" in text and "fleet.motion" in text
    assert "lyapunov.V" in text and "sensors" not in text
    with pytest.raises(ConfigError, match="unknown profile 'nope'"):
        profile_scenario("nope")


@pytest.mark.parametrize("command", ["sim", "up", "train"])
def test_cli_bad_profile_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str) -> None:
    from uavmec.cli import main

    slots = ["--slots", "5"] if command != "train" else []
    assert main([command, "--profile", "nope", *slots, "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "unknown profile 'nope' (known: paper, authors)" in err
    cfg = tmp_path / "c.toml"
    cfg.write_text("[radio]\nnoise_dbm_per_hz = -167.0\n[fleet]\ncount = 9\n")
    argv = [command, "--profile", "authors", "--config", str(cfg), *slots, "--out", str(tmp_path / "b")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "radio.noise_dbm_per_hz = -167.0 (profile -166.98" in err
    assert "fleet.count = 9 (profile 6)" in err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), actions=st.lists(st.integers(0, 8), min_size=3, max_size=3))
def test_gliding_moves_a_slot_at_a_time_and_covers_like_cover(seed: int, actions: list[int]) -> None:
    scn = SMALL_AUTHORS.with_(fleet={"count": 3}, seed=seed % 1000)
    static, state, streams = w.make_world(scn)
    start = state.uav_xy.copy()
    target = waypoints(start, np.array(actions), scn.fleet.step_m, scn.area)
    state = w.move_uavs(static, state, target, streams)
    assert np.array_equal(state.uav_xy, start)  # nothing moves before the step's first slot
    ties = np.random.default_rng(0)
    for s in range(1, 6):
        state = w.run_slot(static, state, streams).state
        d = np.hypot(*(state.uav_xy - start).T)
        assert np.all(d <= 8.0 * s + 1e-9) and np.all((d >= 8.0 * s - 1e-9) | np.all(state.uav_xy == target, axis=1))
        ref = sn.cover(static.field, state.uav_xy, 60.0, ties)
        assert np.array_equal(state.coverage.sensor, ref.sensor) and np.array_equal(state.coverage.uav, ref.uav)
        assert np.array_equal(state.coverage.uncovered, ref.uncovered)
    assert np.array_equal(state.uav_xy, target)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), actions=st.lists(st.integers(0, 8), min_size=8, max_size=8))
def test_a_crowded_glide_hands_contested_sensors_like_cover_ties_included(seed: int, actions: list[int]) -> None:
    # Eight UAVs within 40 m of each other (sensors inside up to eight discs), two of them on the same spot
    # and flying the same way: exact ties at every slot, broken by the slot's random priorities as `cover` does.
    scn = SMALL_AUTHORS.with_(fleet={"count": 8}, seed=seed % 1000)
    rng = np.random.default_rng(seed)
    start = np.array([300.0, 200.0]) + rng.uniform(-20, 20, (8, 2))
    start[1], actions[1] = start[0], actions[0]
    static, state, streams = w.make_world(scn, start)
    for step in range(2):
        moves = np.array(actions) if step == 0 else rng.integers(0, 9, 8)
        moves[1] = moves[0]
        state = w.move_uavs(static, state, waypoints(state.uav_xy, moves, scn.fleet.step_m, scn.area), streams)
        for _ in range(scn.fleet.slots_per_step):
            ties = copy.deepcopy(streams.ties)  # the permutation the slot is about to draw
            state = w.run_slot(static, state, streams).state
            ref = sn.cover(static.field, state.uav_xy, 60.0, ties)
            assert np.array_equal(state.coverage.sensor, ref.sensor) and np.array_equal(state.coverage.uav, ref.uav)


def test_cover_among_breaks_exact_ties_like_cover() -> None:
    static, _, _ = w.make_world(SMALL_AUTHORS)
    p = np.array([[300.0, 200.0], [300.0, 200.0], [320.0, 200.0]])
    cand = sn.candidates(static.field, p - 10, p + 10, 60.0)
    for s in range(10):
        a = sn.cover(static.field, p, 60.0, np.random.default_rng(s))
        b = sn.cover_among(static.field, cand, p, 60.0, np.random.default_rng(s))
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_regional_rates_books_and_generation() -> None:
    scn = AUTHORS.with_(seed=3)
    static, state, streams = w.make_world(scn)
    f = static.field
    assert f.region is not None and f.region_mean_bits is not None and f.region_mean_bits.size == 20
    assert np.all((f.region_mean_bits >= 140.0) & (f.region_mean_bits <= 150.0))  # U[280, 300] bits/s x 0.5 s
    assert f.x_m.min() >= 10.0 and f.x_m.max() <= 590.0 and f.y_m.min() >= 10.0 and f.y_m.max() <= 390.0
    rng = np.random.default_rng(0)
    slots, queued = 60, 0
    for t in range(slots):
        if t % 5 == 0:
            state = w.move_uavs(static, state, waypoints(state.uav_xy, rng.integers(0, 9, 6), 40.0, scn.area), streams)
        out = w.run_slot(static, state, streams)
        state, queued = out.state, queued + int(out.collected_bits.sum())
        assert state.sensors.rates is not None
        now = state.sensors.rates.now / f.region_mean_bits
        assert np.all((now >= 0.9) & (now <= 1.2)) and np.unique(now).size == 20  # redrawn each slot, per region
        assert Books(state.generated_bits, w.sensor_buffer_bits(state), queued, 0, 0).balanced
    final = w.flush(static, state, streams)
    assert np.all(final.sensors.drawn_until == slots)
    assert Books(final.generated_bits, w.sensor_buffer_bits(final), queued, 0, 0).balanced
    # generated = every sensor's region's summed rates, in distribution: 20000 x ~145 x 1.05 per slot
    expect = float(final.sensors.rates.cum[f.region].sum())  # type: ignore[union-attr]
    assert final.generated_bits == pytest.approx(expect, rel=0.003)
    assert expect / slots == pytest.approx(20000 * f.region_mean_bits.mean() * 1.05, rel=0.02)


def _window_bands(curves: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    sys.path.insert(0, str(ROOT / "bench"))
    from authors_crosscheck import window_stats

    st_ = window_stats(curves)
    return np.array(st_["mean"]), np.array(st_["half_width"])


def test_authors_profile_matches_the_committed_curves_of_their_code() -> None:
    # bench/authors_crosscheck.py ran their code (random actions, K = 6, 300 slots); its reference curves are
    # committed. Three seeds of ours (seconds): at every 30-slot window the two 95 % bands overlap.
    sys.path.insert(0, str(ROOT / "bench"))
    from authors_crosscheck import our_curve

    ref = json.loads(REFERENCE.read_text())
    assert ref["uavs"] == 6 and ref["slots"] == 300 and len(ref["seeds"]) >= 5
    theirs_mean, theirs_half = _window_bands(ref["curves"])
    mine = [our_curve(seed, 300) for seed in (0, 1, 2)]
    ours_mean, ours_half = _window_bands(mine)
    gap = np.abs(ours_mean - theirs_mean)
    assert np.all(gap <= ours_half + theirs_half), list(zip(ours_mean.round(1), theirs_mean.round(1), strict=True))
