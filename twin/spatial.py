"""Static spatial index over fixed ground points: rectangle queries without scanning every point.

Points are stored sorted by (band, x), where bands are horizontal strips of height `band_m`. A
rectangle then covers a few bands, and inside each band its points are one contiguous run found by
binary search, so a query costs O(bands + points returned), independent of the total count. Queries
are batched: many rectangles (one per UAV) in one vectorized call.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from core.arrays import FloatArray, IntArray


class Hits(NamedTuple):
    """Result of a batched query: point `point[i]` lies in rectangle `rect[i]` (both int64, shape (n,))."""

    point: IntArray
    rect: IntArray


class SpatialIndex:
    """Band-sorted index of points (x, y) in [0, width] x [0, height].

    Build it with `SpatialIndex.sorting(x, y, ...)`, which returns the index and the permutation that
    puts the points into index order; callers store their per-point arrays in that order, so a hit's
    `index` addresses their arrays directly.
    """

    def __init__(self, x_sorted: FloatArray, y_sorted: FloatArray, height_m: float, band_m: float) -> None:
        self.x = x_sorted
        self.y = y_sorted
        self.band_m = float(band_m)
        self.n_bands = max(1, int(np.ceil(height_m / band_m)))
        band = self._band_of(y_sorted)
        self._span = float(np.max(x_sorted, initial=0.0)) + 1.0
        self._key = band * self._span + x_sorted
        if np.any(np.diff(self._key) < 0):
            raise ValueError("points are not in (band, x) order: build with SpatialIndex.sorting")

    @classmethod
    def sorting(cls, x: FloatArray, y: FloatArray, height_m: float, band_m: float = 4.0
                ) -> tuple[SpatialIndex, IntArray]:
        """Return (index, order): `x[order], y[order]` are the indexed points."""
        band = np.minimum((np.asarray(y) // band_m).astype(np.int64), max(1, int(np.ceil(height_m / band_m))) - 1)
        order = np.lexsort((x, band)).astype(np.int64)
        return cls(np.ascontiguousarray(x[order]), np.ascontiguousarray(y[order]), height_m, band_m), order

    def _band_of(self, y: FloatArray) -> IntArray:
        return np.clip((np.asarray(y) // self.band_m).astype(np.int64), 0, self.n_bands - 1)

    def query(self, x0: FloatArray, x1: FloatArray, y0: FloatArray, y1: FloatArray, *,
              filter_y: bool = True) -> Hits:
        """Points with x0 <= x < x1 and y0 <= y < y1, for R rectangles given as arrays of shape (R,).

        With `filter_y=False` the y test is left to the caller: hits then include every point of the
        bands the rectangle touches (at most one band height beyond y0 and y1).
        """
        x0, x1, y0, y1 = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (x0, x1, y0, y1))
        b_lo = self._band_of(y0)
        b_hi = self._band_of(y1)
        n_b = b_hi - b_lo + 1
        rect = np.repeat(np.arange(x0.size), n_b)
        # Band of each (rectangle, band) pair: b_lo[rect] + position within the rectangle's run.
        first = np.cumsum(n_b) - n_b
        band = b_lo[rect] + (np.arange(rect.size) - first[rect])
        xs0 = np.clip(x0[rect], 0.0, self._span - 0.5)
        xs1 = np.clip(x1[rect], 0.0, self._span - 0.5)
        lo = np.searchsorted(self._key, band * self._span + xs0, side="left")
        hi = np.searchsorted(self._key, band * self._span + xs1, side="left")
        idx, run = _expand_runs(lo, np.maximum(hi - lo, 0))
        r = rect[run]
        if not filter_y:
            return Hits(idx, r)
        y = self.y[idx]
        keep = (y >= y0[r]) & (y < y1[r])
        return Hits(idx[keep], r[keep])


def _expand_runs(start: IntArray, length: IntArray) -> tuple[IntArray, IntArray]:
    """Concatenate ranges [start_i, start_i + length_i): (indices, run id of each index)."""
    total = int(length.sum())
    run = np.repeat(np.arange(length.size), length)
    offsets = np.cumsum(length) - length
    return np.arange(total, dtype=np.int64) - offsets[run] + start[run], run
