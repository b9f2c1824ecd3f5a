"""Alg. 3 observations: shape, the centred grid, floor binning, penalty, zeros outside the area."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.observation import cell_centres, observe
from core.config import Scenario
from twin import world as w

SCN = Scenario().with_(sensors={"count": 6000})


def _world_with_staleness(scn: Scenario, seed: int) -> tuple[w.WorldStatic, w.WorldState]:
    static, state, _ = w.make_world(scn)
    phi = np.random.default_rng(seed).uniform(0, 50, static.field.x_m.size)
    return static, state._replace(sensors=state.sensors._replace(staleness=phi))


@settings(max_examples=40, deadline=None)
@given(x=st.floats(0, 600), y=st.floats(0, 400), sight=st.sampled_from([2, 3]), seed=st.integers(0, 1000))
def test_square_sum_equals_phi_in_the_square(x: float, y: float, sight: int, seed: int) -> None:
    scn = SCN.with_(learning={"sight_m": sight}, fleet={"count": 1})
    static, state = _world_with_staleness(scn, seed)
    c = np.array([[x, y]])
    raw = w.square_sums(static, state, c)
    assert raw.shape == (1, 84, 84)
    m = 84 * sight
    f = static.field
    inside = (f.x_m >= x - m / 2) & (f.x_m < x - m / 2 + m) & (f.y_m >= y - m / 2) & (f.y_m < y - m / 2 + m)
    phi = f.rate_bits * state.sensors.staleness
    assert np.isclose(raw.sum(), phi[inside].sum(), rtol=1e-12)
    # No other UAV: the observation is the square scaled by Phi_u, zero outside the area.
    o = observe(raw, c, c, np.array([0]), scn.learning, scn.area, 60.0)
    assert o.shape == (1, 84, 84) and o.dtype == np.float32
    cx, cy = cell_centres(c, scn.learning)
    out = ~(((cx >= 0) & (cx <= 600))[0][:, None] & ((cy >= 0) & (cy <= 400))[0][None, :])
    assert np.all(o[0][out] == 0)
    assert np.isclose(float(o.astype(np.float64).sum()) * 8000.0, raw[0][~out].sum(), rtol=1e-5)
    # Sensors outside the area do not exist, so cells outside it were empty before masking too.
    assert np.all(raw[0][out & ((cx[0][:, None] < -sight) | (cx[0][:, None] > 600 + sight)
                                | (cy[0][None, :] < -sight) | (cy[0][None, :] > 400 + sight))] == 0)


def test_each_sensor_lands_in_the_cell_that_contains_it() -> None:
    static, state = _world_with_staleness(SCN, 1)
    c = np.array([[300.0, 200.0]])
    raw = w.square_sums(static, state, c)
    f = static.field
    phi = f.rate_bits * state.sensors.staleness
    i = np.floor((f.x_m - (300 - 126)) / 3).astype(int)
    j = np.floor((f.y_m - (200 - 126)) / 3).astype(int)
    ok = (i >= 0) & (i < 84) & (j >= 0) & (j < 84)
    ref = np.zeros((84, 84))
    np.add.at(ref, (i[ok], j[ok]), phi[ok])
    assert np.allclose(raw[0], ref, rtol=1e-12, atol=0)


def test_penalty_counts_other_uavs_only() -> None:
    scn = SCN
    xy = np.array([[300.0, 200.0], [300.0, 200.0], [330.0, 200.0]])
    zero = np.zeros((3, 84, 84))
    o = observe(zero, xy, xy, np.arange(3), scn.learning, scn.area, 60.0)
    # The centre cell of UAV 0 is covered by UAVs 1 and 2, never by itself: -2 Phi_u -> -2 after scaling.
    assert o[0, 41, 41] == -2.0 and o[0, 42, 42] == -2.0
    # A cell 70 m north of UAV 0 (beyond UAV 1's disc, within UAV 2's? 40 m away): only UAV 2.
    i = (370 - (300 - 126)) // 3
    assert o[0, i, 42] == -1.0
    # Far corner of the grid: nobody.
    assert o[0, 0, 0] == 0.0


def test_batched_equals_one_at_a_time() -> None:
    static, state = _world_with_staleness(SCN, 2)
    xy = np.array([[100.0, 100.0], [120.0, 130.0], [500.0, 300.0], [590.0, 10.0]])
    raw = w.square_sums(static, state, xy)
    batch = observe(raw, xy, xy, np.arange(4), SCN.learning, SCN.area, 60.0)
    for k in range(4):
        one = observe(w.square_sums(static, state, xy[k:k + 1]), xy[k:k + 1], xy, np.array([k]),
                      SCN.learning, SCN.area, 60.0)
        assert np.array_equal(one[0], batch[k])
