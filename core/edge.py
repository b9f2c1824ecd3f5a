"""The UAV's edge queue: local processing, offloading, power and the queue update (MODEL.md §1.10).

Pure numpy over the fleet axis K. Bits are counted as integers (int64) so that the accounting
identity of the whole model holds exactly, not to a tolerance: each slot a UAV can process
floor(D_l) and offload floor(D_tm) bits, which loses less than one bit per slot against the real
formulas (the decisions themselves use the real formulas).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from core.arrays import FloatArray, IntArray
from core.channel import offload_bits
from core.config import Compute, Radio


def process_bits(f_hz: FloatArray, compute: Compute, slot_s: float) -> FloatArray:
    """D_l,k = tau f_k / c_cpu, bits per slot (real-valued), shape (K,)."""
    return slot_s * np.asarray(f_hz, dtype=np.float64) / compute.cycles_per_bit


def compute_power_w(f_hz: FloatArray, compute: Compute) -> FloatArray:
    """p_l,k = kappa f_k^3, watts, shape (K,)."""
    return compute.kappa * np.asarray(f_hz, dtype=np.float64) ** 3


class QueueStep(NamedTuple):
    """One slot of every edge queue. Bit fields are int64, shape (K,); power in watts."""

    queue_bits: IntArray
    """Q_k(t+1)."""
    processed_bits: IntArray
    """bits actually processed on board this slot (<= capacity: the queue may run dry)."""
    offloaded_bits: IntArray
    """bits actually sent to the cloud this slot."""
    process_capacity_bits: IntArray
    """floor(D_l,k)."""
    offload_capacity_bits: IntArray
    """floor(D_tm,k)."""
    power_w: FloatArray
    """P_k = kappa f^3 + p_tm, charged even when the queue runs dry (MODEL.md §1.10)."""


def serve(queue_bits: IntArray, arrived_bits: IntArray, f_hz: FloatArray, p_w: FloatArray,
          share: FloatArray, gain: FloatArray, compute: Compute, radio: Radio, slot_s: float) -> QueueStep:
    """Apply one slot's decision (f, p, a) under channel gain Gamma to queues Q with arrivals A.

    Q(t+1) = max(Q + A - D_l - D_tm, 0). When the queue holds less than the capacity, the bits served
    are split between processing and offloading in proportion to the two capacities.
    """
    q = np.asarray(queue_bits, dtype=np.int64)
    a = np.asarray(arrived_bits, dtype=np.int64)
    cap_l = np.floor(process_bits(f_hz, compute, slot_s)).astype(np.int64)
    cap_tm = np.floor(offload_bits(share, p_w, gain, radio, slot_s)).astype(np.int64)
    cap = cap_l + cap_tm
    available = q + a
    served = np.minimum(available, cap)
    # Proportional split, rounded down on the processing side; integers keep the sum exact.
    processed = np.where(cap > 0, (served * cap_l) // np.maximum(cap, 1), 0)
    offloaded = served - processed
    power = compute_power_w(f_hz, compute) + np.asarray(p_w, dtype=np.float64)
    return QueueStep(available - served, processed, offloaded, cap_l, cap_tm, power)
