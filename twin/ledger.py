"""What each agent holds, as far as the twin knows, so that an agent that crashes loses no bit.

Per UAV: the queue its agent last reported (AgentTelemetry after slot t) plus every bit the twin
delivered to it after slot t. An agent that restarts starts empty; the twin hands it this amount in
its first collection, so the accounting identity holds over the whole run.

Reports come from the network: a repeated or older one (a duplicate, a replay) changes nothing, and
neither does one for a slot the twin has not run (taken, it would make the ledger forget the
deliveries up to that slot); `reported` names the refusal for the twin to count.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

Refusal = Literal["duplicate", "stale", "range", "unknown_uav"]


class QueueLedger:
    def __init__(self, uavs: int) -> None:
        self.acked_slot = np.full(uavs, -1, dtype=np.int64)
        self.acked_queue = np.zeros(uavs, dtype=np.int64)
        self.sent: list[dict[int, int]] = [{} for _ in range(uavs)]
        self.last_slot = -1
        """the last slot the twin delivered (every slot it runs, bits or none)."""

    def delivered(self, slot: int, bits: NDArray[np.int64]) -> None:
        """The twin sent `bits[k]` to agent k for `slot`."""
        self.last_slot = max(self.last_slot, slot)
        for k in np.flatnonzero(bits):
            if slot > self.acked_slot[k]:
                self.sent[k][slot] = self.sent[k].get(slot, 0) + int(bits[k])

    def reported(self, uav: int, slot: int, queue_bits: int) -> Refusal | None:
        """Agent `uav` served `slot` and holds `queue_bits` after it; None if taken, else why not."""
        if not 0 <= uav < len(self.sent):
            return "unknown_uav"
        if slot > self.last_slot:
            return "range"
        if slot <= self.acked_slot[uav]:
            return "duplicate" if slot == self.acked_slot[uav] else "stale"
        self.acked_slot[uav], self.acked_queue[uav] = slot, queue_bits
        self.sent[uav] = {t: b for t, b in self.sent[uav].items() if t > slot}
        return None

    def owed(self, uav: int) -> int:
        """Bits agent `uav` holds now if it is alive (what a restarted one must get back)."""
        return int(self.acked_queue[uav]) + sum(self.sent[uav].values())

    def restore(self, uav: int) -> int:
        """Hand the owed bits over (to a restarted agent, which starts empty): returns them."""
        n = self.owed(uav)
        self.acked_queue[uav] = 0
        self.sent[uav] = {}
        return n
