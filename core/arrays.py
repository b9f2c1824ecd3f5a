"""Array type aliases, one per dtype, for the whole code base."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
"""float64: positions, gains, powers, queues as reals (the model's own precision)."""
Float32Array = NDArray[np.float32]
"""float32: observation maps and network parameters (what the network reads and the replay stores)."""
IntArray = NDArray[np.int64]
"""int64: bits, actions, ids, counts."""
