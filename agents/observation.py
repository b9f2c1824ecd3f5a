"""The agent's observation (Alg. 3): penalty for cells other UAVs cover, zeros outside the area, scaling.

Input is the per-cell sum of Phi over the UAV's square (`twin.world.square_sums`, which the twin
computes or serves); this module adds what the agent knows itself: where the other UAVs are.
Batched over B observers.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from core.arrays import FloatArray
from core.config import Area, Learning


def cell_centres(centre: FloatArray, learn: Learning) -> tuple[FloatArray, FloatArray]:
    """Centres of the grid cells along x and y, each shape (B, R) (MODEL.md §1.7, centred grid)."""
    c = np.asarray(centre, dtype=np.float64).reshape(-1, 2)
    offs = -0.5 * learn.side_m + learn.sight_m * (np.arange(learn.grid) + 0.5)
    return c[:, 0:1] + offs, c[:, 1:2] + offs


def other_uav_counts(centre: FloatArray, uav_xy: FloatArray, self_id: NDArray[np.int64], learn: Learning,
                     coverage_radius_m: float) -> FloatArray:
    """Ktilde (B, R, R): per cell of each observer's grid, how many OTHER UAVs' discs hold its centre."""
    cx, cy = cell_centres(centre, learn)  # (B, R)
    xy = np.asarray(uav_xy, dtype=np.float64)
    dx2 = (cx[:, None, :] - xy[None, :, 0, None]) ** 2  # (B, K, R)
    dy2 = (cy[:, None, :] - xy[None, :, 1, None]) ** 2
    others = np.arange(xy.shape[0])[None, :] != np.asarray(self_id).reshape(-1, 1)  # (B, K)
    jc = (xy[None, :, 1] - cy[:, 0:1]) / learn.sight_m
    return _cover_counts(dx2, dy2, jc, others, coverage_radius_m, learn)


def inside_area(centre: FloatArray, learn: Learning, area: Area) -> NDArray[np.bool_]:
    """(B, R, R): cells whose centre lies in the area (MODEL.md §1.7: the others are 0, no penalty)."""
    cx, cy = cell_centres(centre, learn)
    in_x = (cx >= 0.0) & (cx <= area.width_m)
    in_y = (cy >= 0.0) & (cy <= area.height_m)
    return in_x[:, :, None] & in_y[:, None, :]


def observe(square: FloatArray, centre: FloatArray, uav_xy: FloatArray, self_id: NDArray[np.int64],
            learn: Learning, area: Area, coverage_radius_m: float) -> NDArray[np.float32]:
    """Network input O / Phi_u, shape (B, R, R) float32.

    square: (B, R, R) Phi sums of each observer's cells; centre: (B, 2) the observer's position;
    uav_xy: (K, 2) every UAV's position; self_id: (B,) the observer's own index in uav_xy.
    o_ij <- o_ij - Phi_u * #{k' != self : ||centre_ij - p_k'|| <= r_c}; cells whose centre lies
    outside the area are 0 with no penalty.
    """
    count = other_uav_counts(centre, uav_xy, self_id, learn, coverage_radius_m)
    o = np.asarray(square, dtype=np.float64) - learn.overlap_penalty * count
    o *= inside_area(centre, learn, area)
    return (o / learn.overlap_penalty).astype(np.float32)


def _cover_counts(dx2: FloatArray, dy2: FloatArray, jc: FloatArray, others: NDArray[np.bool_],
                  radius_m: float, learn: Learning) -> FloatArray:
    """Ktilde, shape (B, R, R): how many other UAVs' discs hold each cell centre (dx^2 + dy^2 <= r^2).

    dx2, dy2: (B, K, R) squared offsets of each observer's cell-centre rows/columns from each UAV;
    jc: (B, K) each UAV's y in the observer's column units (column j's centre is at jc = j).

    A disc meets each grid row in one run of cells [lo, hi]. The run ends come from the circle
    equation and are then corrected by the exact test at their neighbours, so the result equals the
    cell-by-cell test; counts are summed as +1/-1 marks and a cumulative sum along each row.
    """
    b_n, _, r = dx2.shape
    r2 = radius_m * radius_m
    near = others & (dx2.min(axis=2) <= r2) & (dy2.min(axis=2) <= r2)
    b_idx, k_idx = np.nonzero(near)
    dxp = dx2[b_idx, k_idx]  # (P, R) per row
    dyp = dy2[b_idx, k_idx]  # (P, R) per column
    apex = jc[b_idx, k_idx][:, None]
    half = np.sqrt(np.maximum(r2 - dxp, 0.0)) / learn.sight_m
    lo = np.clip(np.ceil(apex - half).astype(np.int64), 0, r - 1)
    hi = np.clip(np.floor(apex + half).astype(np.int64), 0, r - 1)
    rows = np.arange(dxp.shape[0])[:, None]

    def test(j: NDArray[np.int64]) -> NDArray[np.bool_]:
        return dxp + dyp[rows, np.clip(j, 0, r - 1)] <= r2

    for _ in range(2):  # the estimate is off by at most one cell in either direction
        lo = np.where((lo > 0) & test(lo - 1), lo - 1, np.where(~test(lo) & (lo < apex), lo + 1, lo))
        hi = np.where((hi < r - 1) & test(hi + 1), hi + 1, np.where(~test(hi) & (hi > apex), hi - 1, hi))
    ok = test(lo) & test(hi) & (lo <= hi)
    p, i = np.nonzero(ok)
    base = (b_idx[p] * r + i) * (r + 1)
    marks = np.concatenate([base + lo[p, i], base + hi[p, i] + 1])
    weights = np.concatenate([np.ones(p.size), -np.ones(p.size)])
    diff = np.bincount(marks, weights=weights, minlength=b_n * r * (r + 1)).reshape(b_n, r, r + 1)
    return np.cumsum(diff[:, :, :r], axis=2)
