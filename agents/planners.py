"""Path policies other than the DQN: the paper's random baseline, hover, and our greedy baseline.

Each works from what an agent has at a path step (its square's Phi sums, every UAV's position) and
its own random stream, so it runs the same in the engine (batched) and in an agent process (B = 1).
"""

from __future__ import annotations

import numpy as np

from agents.observation import cell_centres, inside_area, other_uav_counts
from core.arrays import FloatArray, IntArray
from core.config import Scenario
from core.kinematics import HOVER, N_ACTIONS, action_vectors, clip_to_area


def random_actions(rngs: list[np.random.Generator]) -> IntArray:
    """The paper's baseline: a uniform action per UAV, one draw from each UAV's stream."""
    return np.array([r.integers(0, N_ACTIONS) for r in rngs], dtype=np.int64)


def hover_actions(b: int) -> IntArray:
    """Every UAV holds its position."""
    return np.full(b, HOVER, dtype=np.int64)


def greedy_scores(square: FloatArray, centre: FloatArray, uav_xy: FloatArray, self_id: IntArray,
                  scn: Scenario) -> FloatArray:
    """(B, 9): Phi that each next position's coverage disc would hold, counting only cells in the area
    that no other UAV covers now. Cells are the observation grid's (their centres tested)."""
    learn, r = scn.learning, scn.fleet.coverage_radius_m
    c = np.asarray(centre, dtype=np.float64).reshape(-1, 2)
    free = (other_uav_counts(c, uav_xy, self_id, learn, r) == 0) & inside_area(c, learn, scn.area)
    value = np.asarray(square, dtype=np.float64) * free  # (B, R, R)
    cand = clip_to_area(c[:, None, :] + action_vectors(scn.fleet.step_m)[None], scn.area)  # (B, 9, 2)
    cx, cy = cell_centres(c, learn)
    dx2 = (cx[:, None, :] - cand[:, :, 0:1]) ** 2  # (B, 9, R)
    dy2 = (cy[:, None, :] - cand[:, :, 1:2]) ** 2
    disc = (dx2[:, :, :, None] + dy2[:, :, None, :]) <= r * r  # (B, 9, R, R)
    return np.einsum("bmij,bij->bm", disc, value)


def greedy_actions(square: FloatArray, centre: FloatArray, uav_xy: FloatArray, self_id: IntArray,
                   scn: Scenario, rngs: list[np.random.Generator]) -> IntArray:
    """Move to the neighbouring position with the most uncovered Phi; ties broken with each UAV's stream
    (one uniform per UAV per call, whatever the outcome)."""
    scores = greedy_scores(square, centre, uav_xy, self_id, scn)
    u = np.array([r.random() for r in rngs])
    best = scores >= scores.max(axis=1, keepdims=True)
    n_best = best.sum(axis=1)
    pick = np.minimum((u * n_best).astype(np.int64), n_best - 1)  # which of the tied actions
    order = np.cumsum(best, axis=1) - 1
    return np.argmax(best & (order == pick[:, None]), axis=1).astype(np.int64)
