"""The slot's allocation bound to a scenario: (Q, Gamma) -> SlotAllocation, and its restriction to live UAVs.

The engine and the cloud service call the same two functions, so both run modes allocate alike.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from core.arrays import FloatArray
from core.config import Scenario
from core.edge import QueueStep, serve
from core.lyapunov import ALLOCATORS, SlotAllocation

Allocate = Callable[[FloatArray, FloatArray], SlotAllocation]
"""(Q, Gamma) -> SlotAllocation for the slot."""


def allocator_for(scn: Scenario, name: str) -> Allocate:
    """(Q, Gamma) -> SlotAllocation with the scenario's parameters and w_k = 1/K."""
    fn = ALLOCATORS[name]
    k = scn.fleet.count

    def alloc(queue_bits: FloatArray, gain: FloatArray) -> SlotAllocation:
        weights = np.full(len(queue_bits), 1.0 / k)  # w_k = 1/K also when only some UAVs take part
        return fn(queue_bits, gain, scn.lyapunov.V, weights=weights, compute=scn.compute, radio=scn.radio,
                  slot_s=scn.slot_s, control=scn.lyapunov)

    return alloc


def allocate_live(alloc: Allocate, queue_bits: FloatArray,
                  gain: FloatArray, live: NDArray[np.bool_]) -> SlotAllocation:
    """The slot's allocation among the live UAVs only (they share the whole band); nothing for the others."""
    if live.all():
        return alloc(queue_bits, gain)
    k = len(queue_bits)
    f, p, a = np.zeros(k), np.zeros(k), np.zeros(k)
    idx = np.flatnonzero(live)
    if idx.size == 0:
        return SlotAllocation(f, p, a, 0.0, 0, 0.0)
    sub = alloc(queue_bits[idx], gain[idx])
    f[idx], p[idx], a[idx] = sub.f_hz, sub.p_w, sub.share
    return SlotAllocation(f, p, a, sub.objective, sub.rounds, sub.mu)


def allocate_and_serve(alloc: Allocate, queue_bits: NDArray[np.int64], collected_bits: NDArray[np.int64],
                       gain: FloatArray, scn: Scenario) -> tuple[SlotAllocation, QueueStep]:
    """One system slot at the edge: the allocation for queues Q(t) and gains Gamma(t), then the queues
    served by it with the slot's collections (MODEL.md §1.10-1.11)."""
    a = alloc(queue_bits.astype(np.float64), gain)
    return a, serve(queue_bits, collected_bits, a.f_hz, a.p_w, a.share, gain, scn.compute, scn.radio, scn.slot_s)
