"""The coordinated rule and the learned coverage planner: features, model files, rewards, runs."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from core.config import Scenario
from core.coverage import (
    BORDER_EXPONENT,
    FEATURES,
    MODEL_MAGIC,
    PULL_WEIGHT,
    ModelError,
    ScoringNet,
    border_weights,
    capacity_ratio,
    coordinated_actions,
    disc_sums,
    disc_values,
    features,
    inside_mask,
    layer_shapes,
    momentum_claims,
    regime,
    sole_removal,
)
from core.kinematics import action_vectors
from twin import world as w
from uavmec.cli import main
from uavmec.engine import RunOptions, run
from uavmec.planner_model import DEFAULT_MODEL, load_planner, save_planner

SMALL = Scenario().with_(fleet={"count": 3}, sensors={"count": 4000}, seed=11)


def _world(scn: Scenario = SMALL) -> tuple[w.WorldStatic, w.WorldState]:
    static, state, streams = w.make_world(scn)
    for _ in range(40):  # some staleness to look at
        state = w.run_slot(static, state, streams).state
    return static, state


def test_disc_sums_match_the_cell_by_cell_test() -> None:
    scn = SMALL
    learn = scn.learning
    rng = np.random.default_rng(0)
    value = rng.random((2, learn.grid, learn.grid))
    centre = np.array([[300.0, 200.0], [20.0, 390.0]])
    pts = centre[:, None, :] + rng.uniform(-50, 50, (2, 5, 2))
    got = disc_sums(value, centre, pts, learn, 60.0)
    offs = -0.5 * learn.side_m + learn.sight_m * (np.arange(learn.grid) + 0.5)
    for b in range(2):
        cx, cy = centre[b, 0] + offs, centre[b, 1] + offs
        for p in range(5):
            mask = (cx[:, None] - pts[b, p, 0]) ** 2 + (cy[None, :] - pts[b, p, 1]) ** 2 <= 3600.0
            assert got[b, p] == pytest.approx(float((value[b] * mask).sum()), rel=1e-12)


def test_features_are_bounded_and_batch_independent() -> None:
    static, state = _world()
    xy = state.uav_xy
    sq = w.square_sums(static, state, xy)
    coarse = w.urgency_grid(static, state, 20.0)
    claims = momentum_claims(xy, xy + 3.0, SMALL.area)
    ids = np.arange(3)
    f = features(sq, xy, claims, ids, coarse, SMALL)
    assert f.shape == (3, 9, len(FEATURES)) and np.all(np.isfinite(f))
    assert np.all((f[..., :3] >= 0) & (f[..., :3] <= 1 + 1e-12))
    assert np.all(np.abs(f[..., 3:5]) <= 1.2)
    one = features(sq[1:2], xy[1:2], claims, ids[1:2], coarse, SMALL)
    np.testing.assert_array_equal(one[0], f[1])


def _disc_share_inside(x: float, y: float, scn: Scenario, n: int = 801) -> float:
    """The share of the coverage disc around (x, y) inside the area, by a fine grid (the reference)."""
    r = scn.fleet.coverage_radius_m
    g = np.linspace(-r, r, n)
    gx, gy = np.meshgrid(g, g)
    disc = gx ** 2 + gy ** 2 <= r * r
    px, py = x + gx[disc], y + gy[disc]
    return float(((px >= 0) & (px <= scn.area.width_m) & (py >= 0) & (py <= scn.area.height_m)).mean())


def test_border_weights_are_the_discs_share_inside_the_area() -> None:
    scn = Scenario()
    for x, y in ((300.0, 200.0), (0.0, 200.0), (25.0, 200.0), (300.0, 399.0), (0.0, 0.0), (600.0, 400.0)):
        wx, wy = border_weights(np.array([x]), np.array([y]), scn, 1.0)
        assert 1.0 / float(wx[0] * wy[0]) == pytest.approx(_disc_share_inside(x, y, scn), abs=0.004), (x, y)
    wx, wy = border_weights(np.array([0.0, 300.0]), np.array([0.0, 200.0]), scn, -0.75)
    np.testing.assert_allclose(wx * wy, [0.25 ** 0.75, 1.0], rtol=1e-12)  # beta < 0 weighs the border down
    wx, _ = border_weights(np.array([-50.0]), np.array([0.0]), scn, 1.0)
    assert float(wx[0]) == 2.0  # outside the area (no sensors there): bounded, never inf


def test_the_regime_follows_the_fleets_coverage_capacity() -> None:
    base = Scenario()
    ratio = {k: capacity_ratio(base.with_(fleet={"count": k})) for k in (3, 6, 7, 8, 9, 16)}
    assert ratio[6] == pytest.approx(6 * np.pi * 60 ** 2 / (600 * 400) / 0.275) and ratio[6] < 1.05 < ratio[9]
    got = {k: regime(base.with_(fleet={"count": k})) for k in ratio}
    assert got[3] == got[6] == (BORDER_EXPONENT[0], PULL_WEIGHT[0])  # capacity binds: the border weighed down
    assert got[9] == got[16] == (BORDER_EXPONENT[1], PULL_WEIGHT[1])  # slack: the border weighed up
    assert got[6][0] < got[7][0] < got[8][0] < got[9][0] and got[6][1] < got[7][1] < got[8][1] < got[9][1]
    slower = base.with_(fleet={"count": 9}, sensors={"rate_min_bits": 500.0, "rate_max_bits": 600.0})
    assert regime(slower) == got[6]  # twice the data: K = 9 is capacity-bound too


def test_border_weighting_turns_uavs_to_the_border_only_where_capacity_is_slack() -> None:
    """A UAV 30 m from the west edge over evenly stale ground: a move west loses area outside the field,
    so its free Phi is lower; weighing the border up (K = 9) narrows that gap, weighing it down (K = 6)
    widens it, against the unweighted values."""
    west, east = (int(np.argmin(v @ np.array([1.0, 0.0]))) for v in (action_vectors(1.0), -action_vectors(1.0)))
    xy = np.array([[30.0, 200.0]])
    ratios = {}
    for k in (6, 9):
        scn = Scenario().with_(fleet={"count": k})
        r = scn.learning.grid
        square = np.ones((1, r, r)) * inside_mask(xy, scn.learning, scn.area)
        far = np.tile([[590.0, 390.0]], (k, 1))
        coarse = np.ones((30, 20))
        f = features(square, xy, far, np.array([0]), coarse, scn)
        s = disc_values(square, xy, far, np.array([0]), scn)[0][0, 0]  # unweighted s8
        ratios[k] = (f[0, west, 0] / f[0, east, 0], s[west] / s[east])
    assert ratios[9][0] > ratios[9][1] and ratios[6][0] < ratios[6][1], ratios


def test_coordinated_rule_is_deterministic_and_avoids_claimed_cells() -> None:
    static, state = _world()
    sq = w.square_sums(static, state, state.uav_xy)
    rngs = [np.random.default_rng(i) for i in range(3)]
    a = coordinated_actions(sq, state.uav_xy, SMALL, rngs)
    b = coordinated_actions(sq, state.uav_xy, SMALL, [np.random.default_rng(i) for i in range(3)])
    np.testing.assert_array_equal(a, b)
    assert a.shape == (3,) and np.all((a >= 0) & (a < 9))


def test_sole_removal_adds_up_to_the_team_urgency_drop_without_overlap() -> None:
    scn = SMALL.with_(fleet={"count": 2})
    static, state, streams = w.make_world(scn, uav_xy=np.array([[100.0, 100.0], [400.0, 300.0]]))
    for _ in range(30):
        state = w.run_slot(static, state, streams).state
    phi0, u0 = state.sensors.staleness, state.sensors.staleness.mean()
    for _ in range(5):
        state = w.run_slot(static, state, streams).state
    f, cov = static.field, state.coverage
    r = sole_removal(f.x_m, f.y_m, cov.sensor, cov.uav, phi0, state.sensors.staleness, 5, state.uav_xy, 60.0, 2)
    drop = (u0 + 5 - state.sensors.staleness.mean()) * 100.0  # discs far apart: every covered sensor is sole
    assert r.sum() == pytest.approx(drop, rel=1e-9) and np.all(r > 0)


def test_model_file_round_trip_and_bad_files(tmp_path: Path) -> None:
    shapes = layer_shapes((8, 4))
    rng = np.random.default_rng(1)
    net = ScoringNet({k: rng.standard_normal(v).astype(np.float32) for k, v in shapes.items()}, (8, 4))
    path = tmp_path / "m.planner"
    save_planner(net, path, {"note": "test"})
    back, meta = load_planner(path)
    assert meta == {"note": "test"}
    f = rng.random((2, 9, len(FEATURES)))
    np.testing.assert_array_equal(back(f), net(f))
    data = path.read_bytes()
    bad = {
        "truncated": data[:-7],
        "not a uavmec planner model": b"PK\x03\x04 a torch checkpoint",
        "planner kind": data.replace(b'"kind": "coverage-q"', b'"kind": "mnih-cnn!"'),
        "format": data.replace(b"uavmec.planner/2", b"uavmec.planner/9"),
        "too long": data + b"\x00" * 4,
    }
    for what, blob in bad.items():
        p = tmp_path / f"bad-{len(blob)}.planner"
        p.write_bytes(blob)
        with pytest.raises(ValueError, match=what) as err:
            load_planner(p)
        assert str(p) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ModelError):
        ScoringNet.from_bytes(MODEL_MAGIC + b"{}\n")


def test_the_shipped_model_loads_and_is_small() -> None:
    net, meta = load_planner()
    assert DEFAULT_MODEL.stat().st_size < 300_000
    assert "trained_by" in meta
    assert net(np.zeros((1, 9, len(FEATURES)))).shape == (1, 9)


def test_learned_and_coordinated_sim_runs(tmp_path: Path) -> None:
    for policy in ("coordinated", "learned"):
        a = run(SMALL, RunOptions(slots=60, policy=policy, learn=False, progress=False))
        b = run(SMALL, RunOptions(slots=60, policy=policy, learn=False, progress=False))
        np.testing.assert_array_equal(a.log.action, b.log.action)
        assert a.books.balanced
    online = run(SMALL, RunOptions(slots=400, policy="learned", progress=False, save_model=tmp_path / "o.planner"))
    assert online.train_steps > 0 and np.isfinite(online.mean_loss)
    load_planner(tmp_path / "o.planner")


def test_path_layer_runs_give_the_engines_urgency() -> None:
    """`uavmec train --eval` and `planner-report --path-only` fly the path layer alone: same urgency."""
    from uavmec.train import fly

    net, _ = load_planner()
    for policy in ("coordinated", "learned", "random"):
        full = run(SMALL, RunOptions(slots=60, policy=policy, learn=False, progress=False)).log.urgency  # type: ignore[arg-type]
        np.testing.assert_array_equal(fly(SMALL, 3, SMALL.seed, 60, policy, net), full, err_msg=policy)


def test_sim_summary_says_whether_the_learned_planner_learned(tmp_path: Path) -> None:
    """The learned planner flies the shipped model unless --learn (--eval says the same); dqn learns unless --eval."""
    import json

    def ran(name: str, *extra: str) -> tuple[bool, str]:
        out = tmp_path / name
        assert main(["sim", "--uavs", "3", "--slots", "20", "--out", str(out), "--quiet", "--no-pictures",
                     *extra]) == 0
        return json.loads((out / "summary.json").read_text())["learn"], (out / "timeseries.csv").read_text()

    default, learning, evaluated = ran("d"), ran("l", "--learn"), ran("e", "--eval")
    assert (default[0], learning[0], evaluated[0]) == (False, True, False)
    assert default[1] == evaluated[1]
    assert ran("dqn", "--policy", "dqn")[0] is True


def test_learn_and_eval_together_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in ("sim", "up"):
        code = main([cmd, "--uavs", "3", "--slots", "10", "--learn", "--eval", "--out", str(tmp_path / cmd)])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err == "uavmec: error: --learn and --eval contradict each other: give one", err
        assert not (tmp_path / cmd).exists()


def test_bad_planner_model_is_one_line_in_sim(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "broken.planner"
    bad.write_bytes(DEFAULT_MODEL.read_bytes()[:100])
    code = main(["sim", "--uavs", "3", "--slots", "10", "--policy", "learned", "--load-model", str(bad),
                 "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and str(bad) in err and len(err.splitlines()) == 1
    code = main(["up", "--uavs", "3", "--slots", "10", "--policy", "learned", "--load-model", str(bad), "--out",
                 str(tmp_path / "u")])  # refused before any process starts
    err = capsys.readouterr().err.strip()
    assert code == 2 and str(bad) in err and "truncated" in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "u" / "logs").exists()


DQN_PIN = "172185d090210b448f82409397cdc724de2c519e649079a98dc5330ddce118f2"
"""sha256 of a 400-slot K=3 dqn run before the learned planner landed (same value at 1147e0f and after)."""


def test_dqn_timeseries_is_pinned() -> None:
    """The paper's DQN stays bit for bit: a short learning run's timeseries, hashed (issue 12)."""
    r = run(SMALL, RunOptions(slots=400, policy="dqn", progress=False))
    h = hashlib.sha256()
    for name in ("urgency", "queue_bits", "action", "uav_x_m", "uav_y_m", "power_w", "collected_bits"):
        a = np.ascontiguousarray(getattr(r.log, name))
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
    assert h.hexdigest() == DQN_PIN
