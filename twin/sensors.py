"""Ground sensors: placement, arrivals, coverage, collection and freshness (MODEL.md §1.4-1.6, Alg. 2).

All per-sensor arrays are stored in the spatial index's order (`SensorField.spatial`), so a query's
hits address them directly. Buffers are int64 bits; staleness phi is float64.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.special import pdtrc

from core.arrays import FloatArray, IntArray
from core.config import Scenario
from twin.spatial import SpatialIndex


class SensorField(NamedTuple):
    """Static sensor layout of a run."""

    x_m: FloatArray
    """shape (L,), ground x of each sensor."""
    y_m: FloatArray
    """shape (L,)."""
    rate_bits: FloatArray
    """lam_l, mean arrivals in bits per slot, shape (L,) (regional rates: the sensor's region's mean)."""
    spatial: SpatialIndex
    cap_inert: bool
    """A_max practically never binds, so pending arrivals may be drawn as one Poisson(n lam)."""
    region: IntArray | None = None
    """regional rates (`Sensors.rate_scope = "region"`): each sensor's terrain region, shape (L,)."""
    region_mean_bits: FloatArray | None = None
    """regional rates: each region's mean rate, bits per slot, shape (regions,)."""


class RegionRates(NamedTuple):
    """Regional rates redrawn every slot (the authors' simulator, MODEL.md §2.4): the rate of the slot last
    run and the running sums that let an uncovered sensor's pending arrivals be drawn in one go."""

    now: FloatArray
    """each region's rate in the slot last run (before the first slot: its mean), bits, shape (regions,)."""
    cum: FloatArray
    """each region's summed rates over slots 0 .. slot - 1, bits, shape (regions,)."""
    drawn_cum: FloatArray
    """each sensor's region's `cum` at its `drawn_until`, shape (L,)."""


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
    rates: RegionRates | None = None
    """regional rates only (None: each sensor keeps its lam_l)."""


class Coverage(NamedTuple):
    """Who uploads to whom at the current UAV positions (MODEL.md §1.5)."""

    sensor: IntArray
    """indices of covered sensors, shape (n,), ascending."""
    uav: IntArray
    """the nearest UAV of each covered sensor, shape (n,)."""
    n_sensors: int
    """L, the number of sensors."""

    @property
    def uncovered(self) -> IntArray:
        """indices of the other sensors, shape (L - n,), ascending (computed on demand: only a flush reads
        them, and gliding UAVs recompute coverage every slot)."""
        free = np.ones(self.n_sensors, dtype=bool)
        free[self.sensor] = False
        return np.flatnonzero(free).astype(np.int64)


def make_field(scn: Scenario, rng: np.random.Generator) -> SensorField:
    """Sensors i.i.d. uniform on the area (kept `border_m` from its edges), drawn once per run, with
    lam_l ~ U[rate_min, rate_max] per sensor, or (regional rates) one such mean per terrain region."""
    sensors, area = scn.sensors, scn.area
    e = sensors.border_m
    x = rng.uniform(0.0 + e, area.width_m - e, sensors.count)
    y = rng.uniform(0.0 + e, area.height_m - e, sensors.count)
    unit = sensors.rate_per_slot(scn.slot_s)
    index, order = SpatialIndex.sorting(x, y, area.height_m)
    inert = _cap_is_inert(sensors.arrival_cap_bits, scn.peak_rate_bits)
    if sensors.rate_scope == "sensor":
        rate = rng.uniform(sensors.rate_min_bits, sensors.rate_max_bits, sensors.count)
        rate = rate if unit == 1.0 else rate * unit
        return SensorField(index.x, index.y, rate[order], index, inert)
    nx, ny = scn.terrain.regions_x, scn.terrain.regions_y
    means = rng.uniform(sensors.rate_min_bits, sensors.rate_max_bits, nx * ny) * unit
    ix = np.clip((index.x // (area.width_m / nx)).astype(np.int64), 0, nx - 1)
    iy = np.clip((index.y // (area.height_m / ny)).astype(np.int64), 0, ny - 1)
    region = iy * nx + ix  # the terrain's regions (core.terrain: env_index[iy, ix])
    return SensorField(index.x, index.y, means[region], index, inert, region, means)


def _cap_is_inert(cap_bits: int, peak_rate_bits: float) -> bool:
    """True when P(Poisson(lam_max) > A_max) < 1e-30: then a sum of n capped draws equals one
    Poisson(n lam) draw in distribution up to that probability (7e-222 at the paper's values)."""
    if peak_rate_bits == 0:
        return True
    # log P(X > A_max) by the survival function itself (what scipy.stats.poisson.logsf computes; importing
    # scipy.stats cost the twin's start about 2 s)
    with np.errstate(divide="ignore"):
        return float(np.log(pdtrc(cap_bits, peak_rate_bits))) < -30.0 * np.log(10.0)


def empty_state(field: SensorField) -> SensorState:
    """b = 0, phi = 0 for every sensor (start of an epoch)."""
    n = field.x_m.size
    rates = None
    if field.region_mean_bits is not None:
        m = field.region_mean_bits
        rates = RegionRates(m.copy(), np.zeros(m.size), np.zeros(n))
    return SensorState(np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.float64), np.zeros(n, dtype=np.int64),
                       rates)


def redraw_rates(field: SensorField, state: SensorState, lo: float, hi: float,
                 rng: np.random.Generator) -> SensorState:
    """Regional rates: this slot's rate of every region, U[lo, hi] x its mean (call before `collect`)."""
    if state.rates is None or field.region_mean_bits is None or (lo, hi) == (1.0, 1.0):
        return state
    m = field.region_mean_bits
    return state._replace(rates=state.rates._replace(now=rng.uniform(lo, hi, m.size) * m))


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
    return Coverage(sensor, owner[sensor], n)


class Candidates(NamedTuple):
    """The (sensor, UAV) pairs that may be in coverage while each UAV flies a straight segment (a gliding
    path step): found once per step (the pairs within reach of the segment), then tested at each of its
    slots (`plan_cover`); only sensors with pairs of two UAVs can be contested."""

    point: IntArray
    """sensor of each pair, ascending (pairs of one sensor adjacent, by UAV)."""
    uav: IntArray
    x_m: FloatArray
    """sensor x of each pair."""
    y_m: FloatArray
    multi: IntArray
    """the pairs of sensors that two or more UAVs may reach (ascending)."""
    multi_group: IntArray
    """the sensor (run) of each entry of `multi`, 0 .. G-1."""
    multi_rank: IntArray
    """the place of each entry of `multi` within its sensor's run (0 .. m-1, m the longest run)."""
    multi_table: IntArray
    """(m, G): entry [rank, group] of `multi`, as a pair index; `point.size` (no pair) where a sensor has
    fewer than m pairs. Lets `plan_cover` reduce each contested sensor's pairs over a short first axis."""


def candidates(field: SensorField, start: FloatArray, end: FloatArray, radius_m: float,
               active: NDArray[np.bool_] | None = None) -> Candidates:
    """Pairs for UAV k flying the segment start[k] -> end[k] (K, 2) with coverage radius `radius_m` (UAVs
    outside `active` have none)."""
    lo, hi = np.minimum(start, end), np.maximum(start, end)
    pad = radius_m + 1e-6
    hits = field.spatial.query(lo[:, 0] - pad, hi[:, 0] + pad, lo[:, 1] - pad, hi[:, 1] + pad, filter_y=False)
    point, uav = hits.point, hits.rect
    if active is not None:
        keep = np.asarray(active, dtype=bool)[uav]
        point, uav = point[keep], uav[keep]
    x, y = field.x_m.take(point), field.y_m.take(point)
    # squared distance from each sensor to its UAV's segment: project on the unit heading, clamp to the
    # segment, and what is left over (1-D takes: far cheaper than start[uav, 0]; in place on two temporaries)
    d = end - start
    length = np.hypot(d[:, 0], d[:, 1])
    cx = np.divide(d[:, 0], length, out=np.ones_like(length), where=length > 0).take(uav)
    cy = np.divide(d[:, 1], length, out=np.zeros_like(length), where=length > 0).take(uav)
    ex, ey = x - start[:, 0].take(uav), y - start[:, 1].take(uav)
    along = ex * cx
    along += ey * cy
    np.clip(along, 0.0, length.take(uav), out=along)
    ex -= along * cx
    ey -= along * cy
    ex *= ex
    ey *= ey
    ex += ey
    # within r of the segment somewhere, with a margin far above rounding
    reach = np.flatnonzero(ex <= radius_m * radius_m * (1.0 + 1e-6))
    order = reach[np.argsort(point.take(reach), kind="stable")]  # by sensor; a sensor's pairs by UAV (query order)
    point = point.take(order)
    same = point[1:] == point[:-1]
    twice = np.zeros(point.size, dtype=bool)
    twice[:-1] |= same
    twice[1:] |= same
    multi = np.flatnonzero(twice)
    new = np.ones(multi.size, dtype=bool)
    if multi.size:
        new[1:] = point[multi[1:]] != point[multi[:-1]]
    group = np.cumsum(new) - 1
    rank = np.arange(multi.size) - np.flatnonzero(new)[group]
    table = np.full((int(rank.max(initial=0)) + 1, int(group[-1]) + 1 if multi.size else 0), point.size, dtype=np.int64)
    table[rank, group] = multi
    return Candidates(point, uav.take(order), x.take(order), y.take(order), multi, group, rank, table)


def cover_among(field: SensorField, cand: Candidates, uav_xy: FloatArray, radius_m: float,
                rng: np.random.Generator) -> Coverage:
    """`cover` for UAVs on the segments `cand` was made for (and its `active` UAVs): the same coverage, and
    the same use of the stream, testing only the candidate pairs."""
    return cover_pairs(field, cand, uav_xy, radius_m, rng)[0]


class CoverPlan(NamedTuple):
    """`cover_pairs` at each slot of a gliding step, computed in one go when the step begins (`plan_cover`)."""

    holds: NDArray[np.bool_]
    """(S, pairs): which candidate pairs hold at the step's slot s + 1."""
    tied: NDArray[np.bool_]
    """(S,): a contested sensor is exactly as near two UAVs, so the slot's random priorities decide (its
    row of `holds` is recomputed then)."""


def plan_cover(field: SensorField, cand: Candidates, path_xy: FloatArray, radius_m: float,
               priority: IntArray | None = None) -> CoverPlan:
    """Which candidate pairs hold with the UAVs at each of the S positions `path_xy` (S, K, 2): inside the
    disc, and the nearest UAV of a contested sensor; exact ties go to the highest of `priority` (S, K), or
    are flagged in `tied` without them. The same floating-point operations as `cover`, element by element."""
    xy = np.asarray(path_xy, dtype=np.float64)
    ux, uy = np.ascontiguousarray(xy[:, :, 0]), np.ascontiguousarray(xy[:, :, 1])
    d2 = _dist2(cand.x_m, cand.y_m, ux, uy, cand.uav)
    inside = d2 <= radius_m * radius_m
    tied = np.zeros(xy.shape[0], dtype=bool)
    if cand.multi.size:  # a sensor inside two discs goes to the nearer UAV
        # Each contested sensor's pairs as one column of an (m, G) table per slot (`multi_table`; a missing
        # pair reads inf, like a pair outside its disc): minima over its m rows.
        pad = np.concatenate([d2, np.full((xy.shape[0], 1), np.inf)], axis=1)
        dm = np.take(pad, cand.multi_table, axis=1)
        dm[dm > radius_m * radius_m] = np.inf
        least = dm.min(axis=1)
        nearest = dm == least[:, None, :]
        nearest &= dm < np.inf
        if priority is None:  # a slot has a tie if its sensors have more nearest pairs than sensors in a disc
            tied = nearest.sum(axis=(1, 2)) > (least < np.inf).sum(axis=1)
        else:  # exact ties (UAVs at equal distance): the highest random priority of the slot wins
            uav = np.append(cand.uav, 0).take(cand.multi_table)
            rank = np.where(nearest, np.take(np.asarray(priority), uav, axis=1), -1)
            nearest &= rank == rank.max(axis=1)[:, None, :]
        inside[:, cand.multi] = nearest[:, cand.multi_rank, cand.multi_group]
    return CoverPlan(inside, tied)


def _dist2(x: FloatArray, y: FloatArray, ux: FloatArray, uy: FloatArray, uav: IntArray) -> FloatArray:
    """(S, n): (x - ux[s, uav])**2 + (y - uy[s, uav])**2 for n points and UAV positions ux, uy (S, K), the
    same float operations as `cover`'s (a - b and b - a square alike), in place on two temporaries."""
    dx = np.take(ux, uav, axis=1)
    dx -= x
    dx *= dx
    dy = np.take(uy, uav, axis=1)
    dy -= y
    dy *= dy
    dx += dy
    return dx


def cover_pairs(field: SensorField, cand: Candidates, uav_xy: FloatArray, radius_m: float,
                rng: np.random.Generator, plan: CoverPlan | None = None, slot: int = 0
                ) -> tuple[Coverage, NDArray[np.bool_]]:
    """`cover_among`, and which candidate pairs hold (the sensor uploads to the pair's UAV). With `plan`, the
    UAVs are at the plan's position `slot` (0-based), and its row is used unless that slot has a tie."""
    xy = np.asarray(uav_xy, dtype=np.float64)
    priority = rng.permutation(xy.shape[0])
    if plan is not None and slot < plan.tied.size and not plan.tied[slot]:
        holds = plan.holds[slot]
    else:
        holds = plan_cover(field, cand, xy[None], radius_m, priority[None]).holds[0]
    return Coverage(np.compress(holds, cand.point), np.compress(holds, cand.uav), field.x_m.size), holds


def changed_sensors(cand: Candidates, before: NDArray[np.bool_], after: NDArray[np.bool_]
                    ) -> tuple[IntArray, IntArray]:
    """(leaving, entering): the sensors that coverage by the pairs `before` and `after` (`cover_pairs` of two
    slots of one step) drops and takes in, ascending; a sensor handed from one UAV to another is neither."""
    on = cand.point[after & ~before]  # ascending, each sensor once (a sensor holds by one pair at most)
    off = cand.point[before & ~after]
    mark = np.zeros(cand.point[-1] + 1 if cand.point.size else 0, dtype=bool)
    mark[on] = True
    leaving = off[~mark[off]]
    mark[on] = False
    mark[off] = True
    return leaving, on[~mark[on]]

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
    if state.rates is not None:  # regional rates (the cap never binds, config.Scenario checks it)
        assert field.region is not None
        r = state.rates
        mean = r.cum[field.region[todo]] - r.drawn_cum[todo]
        bits = rng.poisson(mean).astype(np.int64)
        drawn = r.drawn_cum.copy()
        drawn[todo] = r.cum[field.region[todo]]
        state = state._replace(rates=r._replace(drawn_cum=drawn))
    elif field.cap_inert:
        bits = np.minimum(rng.poisson(field.rate_bits[todo] * n), cap_bits * n).astype(np.int64)
    else:
        draws = draw_arrivals(np.repeat(field.rate_bits[todo], n), cap_bits, rng)
        bits = np.add.reduceat(draws, np.cumsum(n) - n)
    b = state.buffer_bits.copy()
    b[todo] += bits
    until = state.drawn_until.copy()
    until[todo] = now
    return state._replace(buffer_bits=b, drawn_until=until), int(bits.sum())


def recover(field: SensorField, state: SensorState, old: Coverage, new: Coverage, now: int, cap_bits: int,
            rng: np.random.Generator, changes: tuple[IntArray, IntArray] | None = None) -> tuple[SensorState, int]:
    """`leave_coverage(old)` then `catch_up(new.sensor)`, touching only the sensors whose status changes (the
    same draws in the same order; sensors covered throughout keep their `drawn_until`, which nothing reads
    while they are covered). For coverage recomputed every slot (gliding UAVs); `changes`: the (leaving,
    entering) sensors when known (`changed_sensors`). Returns (state, bits)."""
    if changes is None:
        mark = np.zeros(field.x_m.size, dtype=np.int8)
        mark[old.sensor] = 1
        mark[new.sensor] += 2
        changes = old.sensor[mark[old.sensor] == 1], new.sensor[mark[new.sensor] == 2]
    leaving, entering = changes
    n = now - state.drawn_until[entering]
    todo, n = entering[n > 0], n[n > 0]
    until = state.drawn_until.copy()
    until[leaving] = now
    until[todo] = now
    rates = state.rates
    if rates is not None:  # regional rates (the cap never binds, config.Scenario checks it)
        assert field.region is not None
        drawn = rates.drawn_cum.copy()
        drawn[leaving] = rates.cum.take(field.region.take(leaving))
        now_cum = rates.cum.take(field.region.take(todo))
        bits = rng.poisson(now_cum - drawn.take(todo)).astype(np.int64)
        drawn[todo] = now_cum
        rates = rates._replace(drawn_cum=drawn)
    elif field.cap_inert:
        bits = np.minimum(rng.poisson(field.rate_bits[todo] * n), cap_bits * n).astype(np.int64)
    else:
        draws = draw_arrivals(np.repeat(field.rate_bits[todo], n), cap_bits, rng)
        bits = np.add.reduceat(draws, np.cumsum(n) - n) if todo.size else np.zeros(0, dtype=np.int64)
    b = state.buffer_bits
    if todo.size:
        b = b.copy()
        b[todo] += bits
    return state._replace(buffer_bits=b, drawn_until=until, rates=rates), int(bits.sum())


def leave_coverage(field: SensorField, state: SensorState, coverage: Coverage, now: int) -> SensorState:
    """Mark the sensors of `coverage` as drawn up to `now` (call before the UAVs move)."""
    until = state.drawn_until.copy()
    until[coverage.sensor] = now
    if state.rates is not None:
        assert field.region is not None
        drawn = state.rates.drawn_cum.copy()
        drawn[coverage.sensor] = state.rates.cum[field.region[coverage.sensor]]
        return state._replace(drawn_until=until, rates=state.rates._replace(drawn_cum=drawn))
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
    rates = state.rates
    if rates is None:
        arrivals = draw_arrivals(field.rate_bits[cov], cap_bits, rng)
    else:  # regional rates: this slot's rate (`redraw_rates`), and the running sums move on by it
        assert field.region is not None
        arrivals = draw_arrivals(rates.now[field.region[cov]], cap_bits, rng)
        rates = rates._replace(cum=rates.cum + rates.now)
    bc = state.buffer_bits[cov] + arrivals
    sent = np.minimum(bc, np.int64(upload_cap_bits))
    left = bc - sent
    ratio = np.divide(left, bc, out=np.zeros(bc.size), where=bc > 0)
    phi = state.staleness + 1.0
    phi[cov] = state.staleness[cov] * ratio
    b = state.buffer_bits.copy()
    b[cov] = left
    collected = np.bincount(coverage.uav, weights=sent, minlength=k)
    return Collection(state._replace(buffer_bits=b, staleness=phi, rates=rates),
                      np.rint(collected).astype(np.int64), int(arrivals.sum()))


def urgency(state: SensorState) -> float:
    """The paper's metric: (1/L) sum_l phi_l (staleness, not Phi)."""
    return float(state.staleness.mean())


def service_requirement_at(field: SensorField, state: SensorState, idx: IntArray) -> FloatArray:
    """Phi_l = lam_l phi_l for the sensors `idx` (MODEL.md §1.6): what UAVs observe (regional rates: lam_l
    is the region's rate in the slot last run, as the authors' map feature reads it)."""
    if state.rates is not None:
        assert field.region is not None
        return state.rates.now[field.region[idx]] * state.staleness[idx]
    return field.rate_bits[idx] * state.staleness[idx]
