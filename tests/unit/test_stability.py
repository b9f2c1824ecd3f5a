"""MODEL.md §1.10-1.11 on a long random collection trace: drift-plus-penalty keeps the edge queues
bounded where edge-only processing (the most the UAVs can do alone) grows without bound."""

from __future__ import annotations

import numpy as np

from core.config import Scenario
from uavmec.engine import RunOptions, run

SLOTS = 3000


def _last_half_slope(mean_queue: np.ndarray) -> float:
    """bits per slot, least squares over the second half of the run."""
    h = mean_queue[len(mean_queue) // 2:]
    return float(np.polyfit(np.arange(len(h)), h, 1)[0])


def test_lyapunov_bounded_where_edge_only_grows() -> None:
    scn = Scenario()  # MODEL.md defaults: K = 9, L = 20000, V = 6e9
    lyap = run(scn, RunOptions(slots=SLOTS, policy="random", alloc="lyapunov", progress=False))
    edge = run(scn, RunOptions(slots=SLOTS, policy="random", alloc="edge", progress=False))
    # The world does not depend on the queues: both saw the same collection trace.
    np.testing.assert_array_equal(lyap.log.collected_bits, edge.log.collected_bits)
    ql, qe = lyap.log.queue_bits.mean(axis=1), edge.log.queue_bits.mean(axis=1)
    sl, se = _last_half_slope(ql), _last_half_slope(qe)
    arrivals = float(lyap.log.collected_bits.mean())
    msg = (f"mean queue at the end: lyapunov {ql[-1]:.3g} bits, edge-only {qe[-1]:.3g} bits; last-half slope: "
           f"lyapunov {sl:.3g}, edge-only {se:.3g} bits/slot; arrivals {arrivals:.3g} bits/slot/UAV")
    print(msg)
    # "grows without bound": the edge-only backlog rises by more than 10% of the arrival rate every slot
    assert se > 0.1 * arrivals, msg
    # "bounded": Lyapunov's backlog stays within a few slots of arrivals and its trend is < 1% of edge-only's
    assert ql.max() < 5 * arrivals * scn.fleet.slots_per_step, msg
    assert abs(sl) < 0.01 * se, msg
    assert qe[-1] > 100 * ql[-1], msg
    assert lyap.books.balanced and edge.books.balanced
