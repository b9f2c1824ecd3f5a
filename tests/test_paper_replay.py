"""The pieces `uavmec paper` rests on: allocator-independent path runs and exact trace replays (the claim
tests: tests/test_paper_claims.py)."""

from __future__ import annotations

import numpy as np
import pytest

from cloud.network import configure_torch
from core.channel import channel_gain
from core.config import Scenario
from uavmec.engine import RunOptions, run
from uavmec.paper.jobs import profile_base
from uavmec.paper.replay import fading_of, gains_for, replay, trace_of


@pytest.fixture(scope="module")
def small() -> Scenario:
    configure_torch(1)
    return Scenario().with_(sensors={"count": 4000})


@pytest.mark.parametrize("profile", ["paper", "authors"])
def test_path_layer_does_not_depend_on_the_allocator(small: Scenario, profile: str) -> None:
    # MODEL.md §1.12: path planning never reads Q or the decisions, so the paper runs may use any scheme
    # (under either profile: `uavmec paper --profile authors` runs its path jobs with max-load too).
    scn = small if profile == "paper" else profile_base(profile).with_(sensors={"count": 4000}, fleet={"count": 9})
    a = run(scn, RunOptions(slots=60, policy="dqn", alloc="maxload", progress=False))
    b = run(scn, RunOptions(slots=60, policy="dqn", alloc="lyapunov", progress=False))
    assert a.train_steps > 0
    np.testing.assert_array_equal(a.log.urgency, b.log.urgency)
    np.testing.assert_array_equal(a.log.collected_bits, b.log.collected_bits)
    np.testing.assert_array_equal(a.log.gain, b.log.gain)
    assert not np.array_equal(a.log.queue_bits, b.log.queue_bits)


@pytest.mark.parametrize(("alloc", "profile"), [("lyapunov", "paper"), ("offload", "paper"), ("even", "paper"),
                                               ("lyapunov", "authors")])
def test_replay_reproduces_the_engine_bit_for_bit(small: Scenario, alloc: str, profile: str) -> None:
    scn = small if profile == "paper" else profile_base(profile).with_(sensors={"count": 4000})
    res = run(scn, RunOptions(slots=80, policy="random", alloc=alloc, progress=False))
    log = res.log
    tr = trace_of(scn, log.collected_bits, log.gain, log.uav_x_m, log.uav_y_m)
    rep = replay(tr, scn, alloc)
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
