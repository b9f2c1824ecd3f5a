"""Resource schemes replayed over one recorded collection trace (MODEL.md §1.12, common random numbers).

Path planning never reads the queues or the resource decisions, so the bits A_u,k(t) a path run
collected and its fading gam_k(t) fix everything a resource scheme sees. Replaying a scheme over
that trace runs exactly the engine's per-slot code (`core.allocate.allocator_for` + `core.edge.serve`),
so every scheme faces the same arrivals and the same fading, and a replay of the engine's own
allocator reproduces the engine's queues bit for bit (tests/test_paper_replay.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from core.allocate import allocate_and_serve, allocator_for
from core.arrays import FloatArray, IntArray
from core.channel import channel_gain, cloud_distance_m
from core.config import Scenario
from core.streams import Stream, rng


class Trace(NamedTuple):
    """What a path run leaves for the resource layer, arrays over slots T and UAVs K."""

    collected_bits: IntArray
    """(T, K) A_u,k(t)."""
    gain: FloatArray
    """(T, K) Gamma_k(t) as the run saw it (gateway distances from the UAV positions)."""
    fading: FloatArray
    """(T, K) gam_k(t) ~ Exp(1), the fading stream of the run's seed."""


def fading_of(seed: int, slots: int, k: int) -> FloatArray:
    """gam_k(t) of a run: the twin draws K values of its FADING stream per slot (`core.channel.draw_fading`),
    so the first T*K draws of that stream, row by row, are the run's fading."""
    out: FloatArray = rng(seed, Stream.FADING).standard_exponential((slots, k))
    return out


def trace_of(scn: Scenario, collected_bits: IntArray, gain: FloatArray, uav_x_m: FloatArray,
             uav_y_m: FloatArray) -> Trace:
    """The trace of a run of `scn`; checks that the regenerated fading reproduces the logged gain."""
    slots, k = collected_bits.shape
    fading = fading_of(scn.seed, slots, k)
    xy = np.stack([uav_x_m, uav_y_m], axis=2)
    dist = np.stack([cloud_distance_m(xy[t], scn.radio) for t in range(slots)])
    again = channel_gain(fading, dist, scn.radio)
    if not np.allclose(again, gain, rtol=1e-12, atol=0.0):
        raise ValueError("the regenerated fading does not reproduce the run's channel gains")
    return Trace(collected_bits.astype(np.int64), gain.astype(np.float64), fading)


def gains_for(trace: Trace, scn: Scenario) -> FloatArray:
    """Gamma_k(t) under the scenario's distance mode: the recorded gains (gateway) or the same fading at
    the fixed distance (the sensitivity panel)."""
    if scn.radio.distance_mode == "gateway":
        return trace.gain
    d = np.full(trace.fading.shape, scn.radio.fixed_distance_m)
    out: FloatArray = channel_gain(trace.fading, d, scn.radio)
    return out


class ReplayResult(NamedTuple):
    """Per-slot results of one scheme over a trace."""

    mean_queue_bits: FloatArray
    """(T,) (1/K) sum_k Q_k(t + 1), bits."""
    weighted_power_w: FloatArray
    """(T,) sum_k w_k P_k(t), watts."""
    processed_bits: int
    offloaded_bits: int


def replay(trace: Trace, scn: Scenario, alloc: str) -> ReplayResult:
    """Run scheme `alloc` (a key of core.lyapunov.ALLOCATORS) with the scenario's V and radio over the trace."""
    slots, k = trace.collected_bits.shape
    if scn.fleet.count != k:
        raise ValueError(f"trace has {k} UAVs, scenario {scn.fleet.count}")
    fn = allocator_for(scn, alloc)
    gain = gains_for(trace, scn)
    weights = np.full(k, 1.0 / k)
    queue = np.zeros(k, dtype=np.int64)
    mean_q = np.zeros(slots)
    power = np.zeros(slots)
    processed = offloaded = 0
    for t in range(slots):
        _, s = allocate_and_serve(fn, queue, trace.collected_bits[t], gain[t], scn)
        queue = s.queue_bits
        mean_q[t] = queue.mean()
        power[t] = float(np.dot(weights, s.power_w))
        processed += int(s.processed_bits.sum())
        offloaded += int(s.offloaded_bits.sum())
    return ReplayResult(mean_q, power, processed, offloaded)
