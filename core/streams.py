"""One independent random stream per component, derived from the run's seed (ARCHITECTURE.md §2).

Each stream is `SeedSequence(seed, spawn_key=(component, *ids))`, so any process can build its own
stream from the seed alone (agent k needs neither K nor the other agents), and adding a component
never shifts another one's numbers.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Stream(IntEnum):
    """Component ids; never renumber (it would change every seeded run)."""

    PLACEMENT = 1  # sensor positions and rates
    ARRIVALS = 2  # Poisson arrivals
    FADING = 3  # UAV-cloud small-scale fading
    TERRAIN = 4  # region environments
    STARTS = 5  # UAV start positions
    TIES = 6  # coverage tie-breaks
    EXPLORATION = 7  # per agent: epsilon-greedy draws
    LEARNER_INIT = 8  # network initialisation
    LEARNER_SAMPLING = 9  # replay minibatches
    POLICY = 10  # per UAV: random/greedy baselines' draws
    RATES = 11  # regional rates redrawn each slot (the authors' profile)


def rng(seed: int, component: Stream, *ids: int) -> np.random.Generator:
    """The numpy Generator of `component` (and sub-ids such as an agent id) for a run seed."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(component), *ids)))


def torch_seed(seed: int, component: Stream, *ids: int) -> int:
    """A 63-bit integer seed for torch generators, from the same derivation."""
    ss = np.random.SeedSequence(seed, spawn_key=(int(component), *ids))
    return int(ss.generate_state(2, dtype=np.uint32).astype(np.uint64) @ np.array([1, 2**31], dtype=np.uint64))
