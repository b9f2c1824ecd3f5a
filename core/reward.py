"""The DQN's reward for a path step (MODEL.md §1.8), one definition for every run mode."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from core.config import Learning


def path_step_reward(collected_bits: ArrayLike, learning: Learning) -> NDArray[np.float64]:
    """rew_k: the bits UAV k collected over the path step / reward_scale_bits."""
    return np.asarray(collected_bits, dtype=np.float64) / learning.reward_scale_bits
