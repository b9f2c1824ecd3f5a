"""What the learned coverage planner (`--policy learned`, core.coverage) needs from the world each path step
beyond a UAV's square: the coarse staleness map, every UAV's previous position and the difference rewards.

The engine and the twin service both compute them here, from the same world states, so a lock-step
`uavmec up` feeds the agents exactly what `uavmec sim` feeds its planner.
"""

from __future__ import annotations

from core.arrays import FloatArray
from core.coverage import COARSE_CELL_M, sole_removal
from protocol.messages import PlannerView, pack_array
from twin import world as w


def coarse_map(static: w.WorldStatic, state: w.WorldState) -> FloatArray:
    """(nx, ny) mean staleness per COARSE_CELL_M cell over the area (the map the features read)."""
    return w.urgency_grid(static, state, COARSE_CELL_M)


def step_rewards(static: w.WorldStatic, phi_start: FloatArray, state: w.WorldState, slots: int) -> FloatArray:
    """(K,) difference rewards of the path step that started with staleness `phi_start` and left `state`
    after its `slots` slots (core.coverage.sole_removal over the step's coverage)."""
    f, cov = static.field, state.coverage
    return sole_removal(f.x_m, f.y_m, cov.sensor, cov.uav, phi_start, state.sensors.staleness, slots, state.uav_xy,
                        static.scenario.fleet.coverage_radius_m, len(state.uav_xy))


class PlannerFeed:
    """The twin's PlannerView of each path step, from the world at the step's start (before the UAVs move):
    the rewards are those of the path step since the previous view."""

    def __init__(self) -> None:
        self.prev_xy: FloatArray | None = None
        self.phi_start: FloatArray | None = None
        self.start_slot = 0

    def view(self, static: w.WorldStatic, state: w.WorldState, step: int) -> PlannerView:
        grid = coarse_map(static, state)
        prev = self.prev_xy
        rewards = ([] if prev is None or self.phi_start is None else
                   [float(v) for v in step_rewards(static, self.phi_start, state, state.slot - self.start_slot)])
        msg = PlannerView(step=step, cell_m=COARSE_CELL_M, nx=grid.shape[0], ny=grid.shape[1],
                          phi=pack_array(grid, "<f8"),
                          prev_x_m=[] if prev is None else [float(v) for v in prev[:, 0]],
                          prev_y_m=[] if prev is None else [float(v) for v in prev[:, 1]], reward=rewards)
        self.prev_xy, self.phi_start, self.start_slot = state.uav_xy.copy(), state.sensors.staleness, state.slot
        return msg
