"""World model: sensors, coverage, Alg. 2, lazy arrivals, channel, terrain, kinematics, accounting."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.books import Books
from core.channel import channel_gain, cloud_distance_m, offload_bits
from core.config import Scenario, Sensors
from core.edge import serve
from core.kinematics import HOVER, action_vectors, waypoints
from core.terrain import altitude_at, optimal_altitude_m, optimal_elevation_rad
from twin import sensors as sn
from twin import world as w
from twin.spatial import SpatialIndex

SMALL = Scenario().with_(sensors={"count": 3000}, fleet={"count": 4})
xy_strategy = st.lists(st.tuples(st.floats(0, 600), st.floats(0, 400)), min_size=1, max_size=6)


def test_spatial_index_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 600, 5000), rng.uniform(0, 400, 5000)
    index, order = SpatialIndex.sorting(x, y, 400.0)
    xs, ys = x[order], y[order]
    x0, y0 = rng.uniform(-100, 600, 20), rng.uniform(-100, 400, 20)
    side = rng.uniform(1, 300, 20)
    hits = index.query(x0, x0 + side, y0, y0 + side)
    for r in range(20):
        ref = np.flatnonzero((xs >= x0[r]) & (xs < x0[r] + side[r]) & (ys >= y0[r]) & (ys < y0[r] + side[r]))
        assert np.array_equal(np.sort(hits.point[hits.rect == r]), ref)


@settings(max_examples=60, deadline=None)
@given(xy=xy_strategy, seed=st.integers(0, 2**31))
def test_a_sensor_uploads_to_at_most_one_uav_within_radius(xy: list[tuple[float, float]], seed: int) -> None:
    static, _, _ = w.make_world(SMALL)
    f = static.field
    p = np.array(xy)
    cov = sn.cover(f, p, 60.0, np.random.default_rng(seed))
    assert np.unique(cov.sensor).size == cov.sensor.size  # at most one UAV per sensor
    assert np.intersect1d(cov.sensor, cov.uncovered).size == 0
    assert cov.sensor.size + cov.uncovered.size == f.x_m.size
    d2 = (f.x_m[:, None] - p[:, 0]) ** 2 + (f.y_m[:, None] - p[:, 1]) ** 2
    assert np.array_equal(cov.sensor, np.flatnonzero(d2.min(axis=1) <= 3600.0))
    assert np.all(d2[cov.sensor, cov.uav] <= 3600.0)
    assert np.all(d2[cov.sensor, cov.uav] == d2[cov.sensor].min(axis=1))  # nearest


def test_ties_are_broken_at_random() -> None:
    static, _, _ = w.make_world(SMALL)
    p = np.array([[300.0, 200.0], [300.0, 200.0]])
    owners = {int(sn.cover(static.field, p, 60.0, np.random.default_rng(s)).uav[0]) for s in range(20)}
    assert owners == {0, 1}


def test_alg2_freshness_by_hand() -> None:
    # Three sensors: one covered with a backlog, one covered and empty, one uncovered.
    index, _ = SpatialIndex.sorting(np.array([10.0, 20.0, 500.0]), np.array([10.0, 10.0, 10.0]), 400.0)
    field = sn.SensorField(index.x, index.y, np.array([0.0, 0.0, 0.0]), index, True)
    state = sn.SensorState(np.array([1500, 0, 700]), np.array([4.0, 2.0, 3.0]), np.zeros(3, dtype=np.int64))
    cov = sn.Coverage(np.array([0, 1]), np.array([0, 0]), 3)
    out = sn.collect(field, state, cov, 1000, 1000.0, 1, np.random.default_rng(0))  # rates 0: no arrivals
    assert out.collected_bits.tolist() == [1000]
    assert out.state.buffer_bits.tolist() == [500, 0, 700]
    assert out.state.staleness.tolist() == [4.0 * 500 / 1500, 0.0, 4.0]  # 0/0 -> 0; uncovered +1


def test_arrivals_are_capped_poisson() -> None:
    rng = np.random.default_rng(1)
    rates = np.full(200_000, 275.0)
    a = sn.draw_arrivals(rates, 1000, rng)
    assert a.dtype == np.int64
    assert a.mean() == pytest.approx(275.0, abs=0.2) and a.var() == pytest.approx(275.0, rel=0.02)
    assert sn.draw_arrivals(rates[:1000], 260, rng).max() == 260


@pytest.mark.parametrize("cap", [1000, 280])
def test_lazy_catch_up_has_the_per_slot_distribution(cap: int) -> None:
    # n pending slots drawn at once must match n separate capped draws (mean and variance).
    scn = Scenario().with_(sensors={"count": 20000, "arrival_cap_bits": cap, "rate_min_bits": 275.0,
                                    "rate_max_bits": 275.0})
    static, state, _ = w.make_world(scn)
    assert static.field.cap_inert == (cap == 1000)
    idx = np.arange(20000)
    sensors, bits = sn.catch_up(static.field, state.sensors, idx, 7, cap, np.random.default_rng(2))
    direct = np.minimum(np.random.default_rng(3).poisson(275.0, (7, 20000)), cap).sum(axis=0)
    assert bits == sensors.buffer_bits.sum()
    assert sensors.buffer_bits.mean() == pytest.approx(direct.mean(), rel=2e-3)
    assert sensors.buffer_bits.var() == pytest.approx(direct.var(), rel=0.05)
    assert np.all(sensors.drawn_until == 7)


def _run_random(scn: Scenario, slots: int, seed: int) -> tuple[w.WorldStatic, w.WorldState, list[Books]]:
    """World with random actions, random (f, p, a) decisions and the real queue update."""
    static, state, streams = w.make_world(scn)
    rng = np.random.default_rng(seed)
    k = scn.fleet.count
    q = np.zeros(k, dtype=np.int64)
    processed = offloaded = 0
    books = []
    for t in range(slots):
        if t % scn.fleet.slots_per_step == 0:
            new = waypoints(state.uav_xy, rng.integers(0, 9, k), scn.fleet.step_m, scn.area)
            state = w.move_uavs(static, state, new, streams)
        out = w.run_slot(static, state, streams)
        state = out.state
        share = rng.dirichlet(np.ones(k))
        step = serve(q, out.collected_bits, rng.uniform(0, 2e9, k), rng.uniform(0, 5, k), share, out.gain,
                     scn.compute, scn.radio, scn.slot_s)
        q = step.queue_bits
        assert np.all(q >= 0)
        processed += int(step.processed_bits.sum())
        offloaded += int(step.offloaded_bits.sum())
        books.append(Books(state.generated_bits, w.sensor_buffer_bits(state), int(q.sum()), processed, offloaded))
    final = w.flush(static, state, streams)
    books.append(Books(final.generated_bits, w.sensor_buffer_bits(final), int(q.sum()), processed, offloaded))
    return static, final, books


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), k=st.integers(1, 6), slots=st.integers(1, 40))
def test_accounting_identity_every_slot(seed: int, k: int, slots: int) -> None:
    scn = SMALL.with_(fleet={"count": k}, seed=seed)
    _, final, books = _run_random(scn, slots, seed)
    assert all(b.balanced for b in books), [b.imbalance_bits for b in books]
    assert np.all(final.sensors.drawn_until == final.slot)  # flushed: buffers hold every arrival
    assert books[-1].generated_bits > 0


def test_generation_rate_matches_the_model() -> None:
    # 20000 sensors x mean 275 bits/slot = 5.5e6 bits/slot (MODEL.md §4).
    _, final, books = _run_random(Scenario().with_(fleet={"count": 9}), 50, 0)
    assert final.generated_bits / 50 == pytest.approx(5.5e6, rel=0.005)
    assert books[-1].balanced


def test_uncovered_staleness_grows_and_urgency_is_mean_phi() -> None:
    scn = SMALL.with_(fleet={"count": 1})
    static, state, streams = w.make_world(scn, uav_xy=np.array([[30.0, 30.0]]))
    for _ in range(10):
        out = w.run_slot(static, state, streams)
        state = out.state
    unc = state.coverage.uncovered
    assert np.all(state.sensors.staleness[unc] == 10.0)
    assert out.urgency == pytest.approx(state.sensors.staleness.mean())
    # Covered sensors are drained every slot (1000 bits > ~275 arriving): staleness stays 0.
    assert np.all(state.sensors.staleness[state.coverage.sensor] == 0.0)


def test_kinematics_nine_actions_and_clipping() -> None:
    psi = action_vectors(8.0)
    assert psi.shape == (9, 2) and np.allclose(np.hypot(psi[:8, 0], psi[:8, 1]), 8.0)
    assert np.allclose(psi[0], [8, 0]) and np.allclose(psi[2], [0, 8]) and np.all(psi[HOVER] == 0)
    area = Scenario().area
    p = waypoints(np.array([[599.0, 1.0], [300.0, 200.0]]), np.array([1, 8]), 8.0, area)
    assert np.allclose(p, [[600.0, 1.0 + 8 * math.sin(math.pi / 4)], [300.0, 200.0]])
    with pytest.raises(ValueError):
        waypoints(np.zeros((1, 2)), np.array([9]), 8.0, area)


def test_optimal_altitude() -> None:
    # MODEL.md §1.2: urban, linear averaging: theta* = 55.65 deg, h* = 87.8 m at r_c = 60.
    assert math.degrees(optimal_elevation_rad("urban")) == pytest.approx(55.65, abs=0.01)
    assert optimal_altitude_m("urban", 60.0) == pytest.approx(87.8, abs=0.05)
    static, _, _ = w.make_world(Scenario())
    alt = altitude_at(static.terrain, np.array([[0.0, 0.0], [599.9, 399.9]]))
    assert set(np.round(static.terrain.altitude_m, 1)) >= {87.8}
    assert np.all(np.isin(alt, static.terrain.altitude_m))


def test_channel_distances_gain_and_spec_rates() -> None:
    radio = Scenario().radio
    d = cloud_distance_m(np.array([[300.0, 200.0], [0.0, 200.0]]), radio)
    assert d.tolist() == [50.0, 300.0]
    fixed = Scenario().with_(radio={"distance_mode": "fixed", "fixed_distance_m": 250.0}).radio
    assert cloud_distance_m(np.zeros((3, 2)), fixed).tolist() == [250.0] * 3
    g = channel_gain(np.array([1.0]), np.array([300.0]), radio)
    snr = g[0] * 5.0 / ((1 / 9) * radio.noise_w_per_hz * radio.bandwidth_hz)
    assert snr == pytest.approx(13.9, abs=0.05)  # MODEL.md §4
    fading = np.random.default_rng(4).standard_exponential(400_000)
    mean = offload_bits(np.full(fading.size, 1 / 9), np.full(fading.size, 5.0),
                        channel_gain(fading, np.full(fading.size, 300.0), radio), radio, 0.5).mean()
    assert mean == pytest.approx(3.66e5, rel=0.01)  # MODEL.md §4 table, d = 300, a = 1/9
    assert offload_bits(np.array([0.0]), np.array([5.0]), g, radio, 0.5)[0] == 0.0


@settings(max_examples=100, deadline=None)
@given(q=st.integers(0, 10**9), a=st.integers(0, 10**7), f=st.floats(0, 2e9), p=st.floats(0, 5),
       share=st.floats(1e-3, 1), fading=st.floats(0, 50))
def test_queue_update(q: int, a: int, f: float, p: float, share: float, fading: float) -> None:
    scn = Scenario()
    gain = channel_gain(np.array([fading]), np.array([300.0]), scn.radio)
    s = serve(np.array([q]), np.array([a]), np.array([f]), np.array([p]), np.array([share]), gain,
              scn.compute, scn.radio, scn.slot_s)
    cap = s.process_capacity_bits[0] + s.offload_capacity_bits[0]
    assert s.queue_bits[0] == max(q + a - cap, 0)  # MODEL.md §1.10 with integer capacities
    assert s.processed_bits[0] + s.offloaded_bits[0] == min(q + a, cap)
    assert 0 <= s.processed_bits[0] <= s.process_capacity_bits[0]
    assert 0 <= s.offloaded_bits[0] <= s.offload_capacity_bits[0]
    assert s.power_w[0] == pytest.approx(1e-26 * f**3 + p)


def test_sensor_config_rejects_inverted_rates() -> None:
    with pytest.raises(ValueError):
        Sensors(rate_min_bits=300.0, rate_max_bits=250.0)


def test_a_uav_whose_agent_is_down_collects_nothing() -> None:
    scn = Scenario().with_(fleet={"count": 3}, sensors={"count": 5000}, seed=2)
    static, state, streams = w.make_world(scn)
    _, state2, streams2 = w.make_world(scn)
    everyone = w.move_uavs(static, state, state.uav_xy, streams, active=np.ones(3, dtype=bool))
    plain = w.move_uavs(static, state2, state2.uav_xy, streams2)
    np.testing.assert_array_equal(everyone.coverage.uav, plain.coverage.uav)  # all active = no mask
    down = w.move_uavs(static, everyone, everyone.uav_xy, streams, active=np.array([True, False, True]))
    assert 1 not in set(down.coverage.uav.tolist()) and len(down.coverage.sensor) > 0
    out = w.run_slot(static, down, streams)
    assert out.collected_bits[1] == 0 and out.collected_bits.sum() > 0
