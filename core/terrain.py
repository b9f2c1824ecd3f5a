"""Terrain: Al-Hourani air-ground path loss, the optimal altitude, and the region map (MODEL.md §1.2, §2.2).

The altitude changes no simulated bit (the sensor link is a fixed 2000 bit/s inside r_c); it is what a
flight controller is told to hold, and what the twin reports.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from core.arrays import FloatArray
from core.config import ENVIRONMENTS, Area, Terrain


def los_probability(theta_deg: FloatArray, a_env: float, b_env: float) -> FloatArray:
    """P_LOS = 1 / (1 + a exp(-b (theta - a))), theta the elevation angle in degrees."""
    return 1.0 / (1.0 + a_env * np.exp(-b_env * (np.asarray(theta_deg) - a_env)))


def edge_loss_shape(theta_rad: FloatArray, a_env: float, b_env: float, eta0: float, eta1: float) -> FloatArray:
    """F(theta) = sec^2(theta) [eta1 - (eta1 - eta0) P_LOS(theta)]: mean loss at the coverage edge / r^2."""
    p = los_probability(np.degrees(theta_rad), a_env, b_env)
    return (eta1 - (eta1 - eta0) * p) / np.cos(theta_rad) ** 2


def _edge_loss_slope(theta: float, a_env: float, b_env: float, eta0: float, eta1: float) -> float:
    """F'(theta) / sec^2(theta) = 2 tan(theta) [eta1 - (eta1-eta0) P] - (eta1-eta0) dP/dtheta."""
    e = math.exp(-b_env * (math.degrees(theta) - a_env))
    p = 1.0 / (1.0 + a_env * e)
    dp = p * p * a_env * b_env * e * (180.0 / math.pi)
    return 2.0 * math.tan(theta) * (eta1 - (eta1 - eta0) * p) - (eta1 - eta0) * dp


def optimal_elevation_rad(environment: str, iterations: int = 200) -> float:
    """theta_b* = argmin F(theta) on (0, 90 deg): a grid bracket, then bisection on F' (paper eq. (4)).

    Path-loss factors are averaged linearly (paper eq. (3), MODEL.md §3 item 7).
    """
    a_env, b_env, eta0_db, eta1_db = ENVIRONMENTS[environment]
    eta0, eta1 = 10.0 ** (eta0_db / 10.0), 10.0 ** (eta1_db / 10.0)
    grid = np.linspace(1e-4, math.pi / 2 - 1e-4, 2001)
    i = int(np.argmin(edge_loss_shape(grid, a_env, b_env, eta0, eta1)))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if _edge_loss_slope(mid, a_env, b_env, eta0, eta1) > 0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def optimal_altitude_m(environment: str, coverage_radius_m: float) -> float:
    """h* = r_c tan(theta_b*): 87.8 m for urban at r_c = 60 (MODEL.md §1.2)."""
    return coverage_radius_m * math.tan(optimal_elevation_rad(environment))


class TerrainMap(NamedTuple):
    """Regions on a regular grid over the area, each with an environment and its optimal altitude."""

    env_index: NDArray[np.int64]
    """shape (regions_y, regions_x): index into `names` of each region."""
    names: tuple[str, ...]
    altitude_m: FloatArray
    """shape (len(names),): h* of each environment."""
    region_w_m: float
    region_h_m: float


def make_terrain(terrain: Terrain, area: Area, coverage_radius_m: float, rng: np.random.Generator) -> TerrainMap:
    """Draw each region's environment uniformly from `terrain.environments`."""
    names = tuple(terrain.environments)
    env = rng.integers(0, len(names), size=(terrain.regions_y, terrain.regions_x)).astype(np.int64)
    alt = np.array([optimal_altitude_m(n, coverage_radius_m) for n in names])
    return TerrainMap(env, names, alt, area.width_m / terrain.regions_x, area.height_m / terrain.regions_y)


def altitude_at(tmap: TerrainMap, xy: FloatArray) -> FloatArray:
    """Optimal altitude of the region under each ground position, shape (K,), metres."""
    xy = np.asarray(xy, dtype=np.float64)
    ny, nx = tmap.env_index.shape
    ix = np.clip((xy[:, 0] // tmap.region_w_m).astype(np.int64), 0, nx - 1)
    iy = np.clip((xy[:, 1] // tmap.region_h_m).astype(np.int64), 0, ny - 1)
    return tmap.altitude_m[tmap.env_index[iy, ix]]
