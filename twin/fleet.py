"""The twin following real vehicles (`twin --fleet-from-autopilots`): each UAV's ground position is where
its autopilot says the vehicle is, not where the kinematic model would put it.

Agents that fly a real autopilot (agents.autopilot) relay their vehicle's position at the end of every
slot on the vehicle's own clock as UavPose (`uav/<k>/pose`), mapped to the area frame with the area's
georeference exactly as their setpoints are. The twin places the UAVs there before it runs the slot, so
coverage, channels and the books follow the real flight. Lock-step: the slot waits until every live,
reporting vehicle has reported it (SITL's --speedup sets how fast that comes). A vehicle that does not
report in time (its agent's vehicle stopped flying for us: link lost, someone else's mode, a failsafe)
holds where it was last seen and covers nothing, like a crashed agent's UAV; logged once, and the run
goes on without waiting for it again until it reports again.
"""

from __future__ import annotations

import logging
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from core.arrays import FloatArray
from protocol.messages import UavPose

log = logging.getLogger("uavmec.twin")


class VehicleFleet:
    """The latest position each UAV's vehicle reported, and which vehicles the twin still waits for."""

    def __init__(self, start_xy: FloatArray) -> None:
        self.xy: FloatArray = np.array(start_xy, dtype=np.float64)
        """(K, 2) the position each vehicle last reported (before any: the twin's start position)."""
        n = self.xy.shape[0]
        self.reported = np.full(n, -1, dtype=np.int64)
        """the last slot each vehicle reported."""
        self.reporting = np.ones(n, dtype=bool)
        """vehicles the twin waits for (False: missed a slot, held until it reports again)."""
        self.held = 0
        """times a vehicle was held for not reporting."""

    def take(self, pose: UavPose) -> Literal["stale"] | None:
        """File a vehicle's report; the kind of refusal (a repeated or older slot), else None."""
        k = pose.uav_id
        if pose.slot <= self.reported[k]:
            return "stale"
        self.reported[k] = pose.slot
        self.xy[k] = (pose.x_m, pose.y_m)
        if not self.reporting[k]:
            log.warning("vehicle of UAV %d reports again (slot %d): its UAV follows it again", k, pose.slot)
            self.reporting[k] = True
        return None

    def waiting_for(self, slot: int, live: list[int]) -> list[int]:
        """The live vehicles the twin waits for that have not reported `slot` yet."""
        return [k for k in live if self.reporting[k] and self.reported[k] < slot]

    def hold_late(self, slot: int, live: list[int], why: str) -> list[int]:
        """Hold the vehicles still missing `slot` (logged once each, until they report again)."""
        late = self.waiting_for(slot, live)
        for k in late:
            log.warning("vehicle of UAV %d has not reported slot %d (%s): its UAV holds at (%.1f, %.1f) and "
                        "covers nothing", k, slot, why, self.xy[k, 0], self.xy[k, 1])
            self.reporting[k] = False
        self.held += len(late)
        return late

    def active(self, live: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """The UAVs that collect: live agents whose vehicles report."""
        out: NDArray[np.bool_] = live & self.reporting
        return out
