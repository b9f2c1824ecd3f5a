"""The pieces `uavmec paper` rests on: allocator-independent path runs, exact trace replays, claim tests."""

from __future__ import annotations

import numpy as np
import pytest

from cloud.network import configure_torch
from core.channel import channel_gain
from core.config import Scenario
from uavmec.engine import RunOptions, run
from uavmec.paper import claims as cl
from uavmec.paper.replay import fading_of, gains_for, replay, trace_of


@pytest.fixture(scope="module")
def small() -> Scenario:
    configure_torch(1)
    return Scenario().with_(sensors={"count": 4000})


def test_path_layer_does_not_depend_on_the_allocator(small: Scenario) -> None:
    # MODEL.md §1.12: path planning never reads Q or the decisions, so the paper runs may use any scheme.
    a = run(small, RunOptions(slots=60, policy="dqn", alloc="maxload", progress=False))
    b = run(small, RunOptions(slots=60, policy="dqn", alloc="lyapunov", progress=False))
    assert a.train_steps > 0
    np.testing.assert_array_equal(a.log.urgency, b.log.urgency)
    np.testing.assert_array_equal(a.log.collected_bits, b.log.collected_bits)
    np.testing.assert_array_equal(a.log.gain, b.log.gain)
    assert not np.array_equal(a.log.queue_bits, b.log.queue_bits)


@pytest.mark.parametrize("alloc", ["lyapunov", "offload", "even"])
def test_replay_reproduces_the_engine_bit_for_bit(small: Scenario, alloc: str) -> None:
    res = run(small, RunOptions(slots=80, policy="random", alloc=alloc, progress=False))
    log = res.log
    tr = trace_of(small, log.collected_bits, log.gain, log.uav_x_m, log.uav_y_m)
    rep = replay(tr, small, alloc)
    np.testing.assert_array_equal(rep.mean_queue_bits, log.queue_bits.mean(axis=1))
    np.testing.assert_array_equal(rep.weighted_power_w, log.weighted_power_w)
    assert rep.processed_bits == res.books.processed_bits and rep.offloaded_bits == res.books.offloaded_bits


def test_fixed_distance_replay_keeps_the_fading(small: Scenario) -> None:
    res = run(small, RunOptions(slots=20, policy="hover", alloc="maxload", progress=False))
    log = res.log
    tr = trace_of(small, log.collected_bits, log.gain, log.uav_x_m, log.uav_y_m)
    np.testing.assert_array_equal(tr.fading, fading_of(small.seed, 20, small.fleet.count))
    fixed = small.with_(radio={"distance_mode": "fixed", "fixed_distance_m": 250.0})
    g = gains_for(tr, fixed)
    np.testing.assert_allclose(g, channel_gain(tr.fading, np.full_like(g, 250.0), fixed.radio), rtol=0)
    assert g[0, 0] == pytest.approx(tr.fading[0, 0] * 1e-4 / 250.0**4)
    with pytest.raises(ValueError, match="fading"):
        trace_of(small.with_(seed=1), log.collected_bits, log.gain, log.uav_x_m, log.uav_y_m)


def _stats(slope: float, arrivals: float = 6e5, mean: float = 1e6) -> dict[str, float]:
    return {"slope_last_half_bits_per_slot": slope, "arrivals_per_uav_bits_per_slot": arrivals,
            "mean_buffer_bits": mean, "final_buffer_bits": mean, "mean_power_w": 50.0}


def test_buffer_claims_follow_their_thresholds() -> None:
    row = {"edge": _stats(0.02 * 6e5), "offload": _stats(0.005 * 6e5), "lyapunov": _stats(0.0, mean=4e5),
           "even": _stats(0.0, mean=1e6)}
    far = {"edge": _stats(1e5), "offload": _stats(1e5), "lyapunov": _stats(0.0, mean=9e5),
           "even": _stats(0.0, mean=1e6)}
    buf = {"gateway": row, "200": row, "400": far}
    got = {c["id"]: c for c in cl.buffer_claims(buf)}
    assert got["C11"]["holds"] and not got["C12"]["holds"] and got["C13"]["holds"]
    assert got["C12"]["sensitivity"] == {"200": False, "400": True}
    assert got["C13"]["sensitivity"] == {"200": True, "400": False}
    assert got["C13"]["evidence"]["ratio"] == pytest.approx(0.4)


def _gamma_rows(values: list[float], se: float) -> list[dict[str, float]]:
    from uavmec.paper.experiments import GAMMAS

    return [{"g_disc": g, "mean": v, "mean_sem": se, "var": 10 * v, "var_sem": 10 * se}
            for g, v in zip(GAMMAS, values, strict=True)]


def test_gamma_claims_on_a_u_shape_and_on_noise() -> None:
    u = [200, 170, 150, 130, 120, 110, 100, 95, 100, 120, 160]  # minimum at 0.8, rising after
    got = {c["id"]: c["holds"] for c in cl.gamma_claims({"M168": _gamma_rows(u, 2.0), "M252": _gamma_rows(u, 2.0)})}
    assert got == {"C6": True, "C7": True, "C8": True, "C9": True, "C10": True}
    flat = [100.0 + (i % 2) for i in range(11)]  # no trend beyond the standard errors
    got = {c["id"]: c["holds"] for c in cl.gamma_claims({"M168": _gamma_rows(flat, 5.0),
                                                          "M252": _gamma_rows(flat, 5.0)})}
    assert not got["C6"] and not got["C7"] and not got["C10"]
    better = [v - 40 for v in u]  # the wider view wins at small g: C8 fails
    got = {c["id"]: c["holds"] for c in cl.gamma_claims({"M168": _gamma_rows(u, 2.0),
                                                          "M252": _gamma_rows(better, 2.0)})}
    assert not got["C8"]
