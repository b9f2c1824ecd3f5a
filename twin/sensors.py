"""Ground sensors: placement, arrivals, coverage, collection and freshness (MODEL.md §1.4-1.6, Alg. 2).

All per-sensor arrays are stored in the spatial index's order (`SensorField.spatial`), so a query's
hits address them directly. Buffers are int64 bits; staleness phi is float64.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.stats import poisson

from core.arrays import FloatArray, IntArray
from core.config import Area, Sensors
from twin.spatial import SpatialIndex


class SensorField(NamedTuple):
    """Static sensor layout of a run."""

    x_m: FloatArray
    """shape (L,), ground x of each sensor."""
    y_m: FloatArray
    """shape (L,)."""
    rate_bits: FloatArray
    """lam_l, mean arrivals in bits per slot, shape (L,)."""
    spatial: SpatialIndex
    cap_inert: bool
    """A_max practically never binds, so pending arrivals may be drawn as one Poisson(n lam)."""


class SensorState(NamedTuple):
    """Dynamic sensor state after a slot.

    Arrivals are drawn lazily for sensors no UAV covers: such a sensor's buffer affects nothing until a
    UAV covers it again (its staleness, which observations and the metric read, grows by 1 per slot
    regardless), so its arrivals since `drawn_until` are drawn in one go when it is next covered, or at
    a `flush`. The books count bits when they are drawn, so the accounting identity holds exactly at
    every slot; `flush` brings every buffer up to date (the end of a run does).
    """

    buffer_bits: IntArray
    """b_l, shape (L,): bits waiting, counting arrivals of slots before `drawn_until`."""
    staleness: FloatArray
    """phi_l (Alg. 2), shape (L,)."""
    drawn_until: IntArray
    """shape (L,): for uncovered sensors, arrivals of slots < drawn_until are in the buffer. Covered
    sensors are always up to date (the value is refreshed when they leave coverage)."""


class Coverage(NamedTuple):
    """Who uploads to whom at the current UAV positions (MODEL.md §1.5)."""

    sensor: IntArray
    """indices of covered sensors, shape (n,), ascending."""
    uav: IntArray
    """the nearest UAV of each covered sensor, shape (n,)."""
    uncovered: IntArray
    """indices of the other sensors, shape (L - n,)."""


def make_field(sensors: Sensors, area: Area, rng: np.random.Generator) -> SensorField:
    """Sensors i.i.d. uniform on the area with lam_l ~ U[rate_min, rate_max], drawn once per run."""
    x = rng.uniform(0.0, area.width_m, sensors.count)
    y = rng.uniform(0.0, area.height_m, sensors.count)
    rate = rng.uniform(sensors.rate_min_bits, sensors.rate_max_bits, sensors.count)
    index, order = SpatialIndex.sorting(x, y, area.height_m)
    return SensorField(index.x, index.y, rate[order], index, _cap_is_inert(sensors))


def _cap_is_inert(sensors: Sensors) -> bool:
    """True when P(Poisson(lam_max) > A_max) < 1e-30: then a sum of n capped draws equals one
    Poisson(n lam) draw in distribution up to that probability (7e-222 at the paper's values)."""
    if sensors.rate_max_bits == 0:
        return True
    return float(poisson.logsf(sensors.arrival_cap_bits, sensors.rate_max_bits)) < -30.0 * np.log(10.0)


def empty_state(field: SensorField) -> SensorState:
    """b = 0, phi = 0 for every sensor (start of an epoch)."""
    n = field.x_m.size
    return SensorState(np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.float64), np.zeros(n, dtype=np.int64))


def cover(field: SensorField, uav_xy: FloatArray, radius_m: float, rng: np.random.Generator,
          active: NDArray[np.bool_] | None = None) -> Coverage:
    """Each sensor within `radius_m` of a UAV goes to its nearest one; exact ties are broken at random.

    Only sensors in each UAV's bounding square are examined (spatial index). One random priority per
    UAV is drawn per call, so the stream's use does not depend on the geometry. UAVs outside `active`
    (their agent is down) cover nothing: their sensors keep their data.
    """
    xy = np.asarray(uav_xy, dtype=np.float64)
    priority = rng.permutation(xy.shape[0])
    hits = field.spatial.query(xy[:, 0] - radius_m, np.nextafter(xy[:, 0] + radius_m, np.inf),
                             xy[:, 1] - radius_m, np.nextafter(xy[:, 1] + radius_m, np.inf))
    d2 = (field.x_m[hits.point] - xy[hits.rect, 0]) ** 2 + (field.y_m[hits.point] - xy[hits.rect, 1]) ** 2
    inside = d2 <= radius_m * radius_m
    if active is not None:
        inside &= np.asarray(active, dtype=bool)[hits.rect]
    idx, uav, d2 = hits.point[inside], hits.rect[inside], d2[inside]
    n = field.x_m.size
    best = np.full(n, np.inf)
    np.minimum.at(best, idx, d2)
    nearest = d2 == best[idx]
    # Exact ties (UAVs at equal distance): the highest random priority of this call wins.
    top = np.full(n, -1, dtype=np.int64)
    np.maximum.at(top, idx[nearest], priority[uav[nearest]])
    win = nearest & (priority[uav] == top[idx])
    owner = np.full(n, -1, dtype=np.int64)
    owner[idx[win]] = uav[win]
    covered = owner >= 0
    sensor = np.flatnonzero(covered).astype(np.int64)
    return Coverage(sensor, owner[sensor], np.flatnonzero(~covered).astype(np.int64))


def draw_arrivals(rate_bits: FloatArray, cap_bits: int, rng: np.random.Generator) -> IntArray:
    """A_l(t) = min(Poisson(lam_l), A_max), int64, one slot for each given rate."""
    return np.minimum(rng.poisson(rate_bits), cap_bits).astype(np.int64, copy=False)


def catch_up(field: SensorField, state: SensorState, idx: IntArray, now: int, cap_bits: int,
             rng: np.random.Generator) -> tuple[SensorState, int]:
    """Draw the pending arrivals of sensors `idx` for slots drawn_until..now-1; returns (state, bits).

    One Poisson(n lam) draw per sensor when the cap is inert (`SensorField.cap_inert`), otherwise n
    capped draws each: both exact.
    """
    n = now - state.drawn_until[idx]
    todo = idx[n > 0]
    n = n[n > 0]
    if todo.size == 0:
        return state, 0
    if field.cap_inert:
        bits = np.minimum(rng.poisson(field.rate_bits[todo] * n), cap_bits * n).astype(np.int64)
    else:
        draws = draw_arrivals(np.repeat(field.rate_bits[todo], n), cap_bits, rng)
        bits = np.add.reduceat(draws, np.cumsum(n) - n)
    b = state.buffer_bits.copy()
    b[todo] += bits
    until = state.drawn_until.copy()
    until[todo] = now
    return state._replace(buffer_bits=b, drawn_until=until), int(bits.sum())


def leave_coverage(state: SensorState, coverage: Coverage, now: int) -> SensorState:
    """Mark the sensors of `coverage` as drawn up to `now` (call before the UAVs move)."""
    until = state.drawn_until.copy()
    until[coverage.sensor] = now
    return state._replace(drawn_until=until)


class Collection(NamedTuple):
    """What one slot of sensor activity produced."""

    state: SensorState
    collected_bits: IntArray
    """A_u,k(t): bits each UAV received, shape (K,)."""
    generated_bits: int
    """arrivals drawn this slot (the covered sensors')."""


def collect(field: SensorField, state: SensorState, coverage: Coverage, cap_bits: int,
            upload_cap_bits: float, k: int, rng: np.random.Generator) -> Collection:
    """One slot of Alg. 2 for every sensor.

    Covered sensors: arrival drawn, upload min(b, B_l), b' = b - upload, phi <- phi b'/b (0 if b = 0).
    Uncovered: phi <- phi + 1; their arrivals are drawn later (`SensorState`).
    """
    cov = coverage.sensor
    arrivals = draw_arrivals(field.rate_bits[cov], cap_bits, rng)
    bc = state.buffer_bits[cov] + arrivals
    sent = np.minimum(bc, np.int64(upload_cap_bits))
    left = bc - sent
    ratio = np.divide(left, bc, out=np.zeros(bc.size), where=bc > 0)
    phi = state.staleness + 1.0
    phi[cov] = state.staleness[cov] * ratio
    b = state.buffer_bits.copy()
    b[cov] = left
    collected = np.bincount(coverage.uav, weights=sent, minlength=k)
    return Collection(state._replace(buffer_bits=b, staleness=phi), np.rint(collected).astype(np.int64),
                      int(arrivals.sum()))


def urgency(state: SensorState) -> float:
    """The paper's metric: (1/L) sum_l phi_l (staleness, not Phi)."""
    return float(state.staleness.mean())


def service_requirement_at(field: SensorField, state: SensorState, idx: IntArray) -> FloatArray:
    """Phi_l = lam_l phi_l for the sensors `idx` (MODEL.md §1.6): what UAVs observe."""
    return field.rate_bits[idx] * state.staleness[idx]
