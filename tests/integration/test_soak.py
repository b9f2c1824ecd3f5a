"""Opt-in soak (`pytest -m slow tests/integration/test_soak.py`): `uavmec up --realtime` with K = 32
agents at speed 1 for 30 minutes on this machine (UAVMEC_SOAK_S and UAVMEC_SOAK_UAVS shorten it).

Bounds: every process but the cloud stops growing after its warm-up; the cloud grows by no more
than its replay memory's frames (one 84 x 84 float32 frame per sample, K samples per path step) plus
a margin; and the run keeps up (the real-time targets): under 0.5 % of slot-UAV pairs miss their
deadline, and the latency from a collection to its allocation being applied is under 250 ms at p99 and
under 1 s at most (the figures are printed). Run it on a quiet machine: there it passed (0 misses, p99
95 ms, max 350 ms); at load 11-26 (other work on the 2 cores) it missed 0.21 %, p99 187 ms, max 1350 ms.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from servicerun import books_imbalance

from uavmec.loadtest import measure

pytestmark = [pytest.mark.slow, pytest.mark.timeout(3 * 3600)]
FRAME_BYTES = 84 * 84 * 4


def _grew_mb(samples: list[float]) -> float:
    """Growth after warm-up: the last quarter's peak over the second quarter's peak."""
    n = len(samples)
    return max(samples[3 * n // 4:]) - max(samples[n // 4:n // 2])


def test_realtime_soak(tmp_path: Path) -> None:
    soak_s = float(os.environ.get("UAVMEC_SOAK_S", 1800))
    k = int(os.environ.get("UAVMEC_SOAK_UAVS", 32))
    slots = int(soak_s / 0.5)  # tau = 0.5 s at speed 1
    fig = measure(k, slots, tmp_path / "up", speed=1.0, sample_s=max(1.0, soak_s / 200))
    print("\n".join(fig.lines()))
    assert fig.returncode == 0, fig.stderr[-3000:]
    assert books_imbalance(fig.summary) == 0, fig.summary  # type: ignore[arg-type]
    assert fig.miss_share < 0.005, fig.lines()[1]
    assert len(fig.latency_ms) > 0, fig.lines()
    assert np.percentile(fig.latency_ms, 99) < 250.0 and fig.latency_ms.max() < 1000.0, fig.lines()
    assert set(fig.memory_mb) >= {"twin", "cloud", *(f"agent{i}" for i in range(k))}, sorted(fig.memory_mb)
    replay_mb = k * (slots // 5) * FRAME_BYTES / 2**20
    for name, samples in fig.memory_mb.items():
        assert len(samples) >= 8, (name, samples)
        grew = _grew_mb(samples)
        if name == "cloud":
            assert samples[-1] - samples[len(samples) // 8] <= 1.2 * replay_mb + 200, (name, samples[::10])
        else:
            assert grew <= 0.05 * max(samples) + 10, (name, grew, samples[::10])
