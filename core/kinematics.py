"""UAV path kinematics: the 9 actions and the clipped waypoint update (MODEL.md §1.3)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from core.arrays import FloatArray
from core.config import Area

N_ACTIONS = 9
HOVER = 8


def action_vectors(step_m: float) -> FloatArray:
    """Psi, shape (9, 2): action j < 8 moves `step_m` on heading j*pi/4 (from +x towards +y); 8 hovers."""
    beta = np.arange(8) * (np.pi / 4.0)
    moves = np.stack([np.cos(beta), np.sin(beta)], axis=1) * step_m
    return np.vstack([moves, np.zeros((1, 2))])


def clip_to_area(xy: FloatArray, area: Area) -> FloatArray:
    """Project ground positions (..., 2) into [0, width] x [0, height]."""
    return np.clip(xy, 0.0, np.array([area.width_m, area.height_m]))


def waypoints(xy: FloatArray, actions: NDArray[np.int64], step_m: float, area: Area) -> FloatArray:
    """p_k(t_p + 1) = clip(p_k(t_p) + Psi[j_k]), shape (K, 2). Raises on an action outside 0..8."""
    a = np.asarray(actions, dtype=np.int64)
    if a.shape != (np.asarray(xy).shape[0],) or np.any((a < 0) | (a >= N_ACTIONS)):
        raise ValueError(f"actions must be K integers in 0..8, got {actions!r}")
    return clip_to_area(np.asarray(xy, dtype=np.float64) + action_vectors(step_m)[a], area)


def start_positions(k: int, area: Area, rng: np.random.Generator) -> FloatArray:
    """K start positions i.i.d. uniform in the area, shape (K, 2)."""
    return rng.uniform(0.0, 1.0, size=(k, 2)) * np.array([area.width_m, area.height_m])
