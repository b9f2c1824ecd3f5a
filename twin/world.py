"""The twin's world: sensors, UAV ground positions, coverage and the UAV-cloud channel, slot by slot.

Pure functions over immutable state (`WorldState` in, `WorldState` out); the random streams are
passed in, one per component (ARCHITECTURE.md §2). Both the in-process engine and the twin service call
exactly these functions, which is what makes their runs agree.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from core.arrays import FloatArray, IntArray
from core.channel import channel_gain, cloud_distance_m, draw_fading
from core.config import Scenario
from core.kinematics import start_positions
from core.streams import Stream, rng
from core.terrain import TerrainMap, altitude_at, make_terrain
from twin import sensors as sn


class WorldStatic(NamedTuple):
    """What stays fixed during a run."""

    scenario: Scenario
    field: sn.SensorField
    terrain: TerrainMap


class Glide(NamedTuple):
    """A path step flown slot by slot (`Fleet.motion = "glide"`): from `start` straight towards `target` at
    step_m / slots_per_step per slot, arriving within slots_per_step slots."""

    start: FloatArray
    """shape (K, 2), where the step began."""
    target: FloatArray
    """shape (K, 2), the step's waypoints."""
    flown: int
    """slots of the step run so far."""
    active: NDArray[np.bool_] | None
    """UAVs that collect during the step (None: all)."""
    candidates: sn.Candidates | None = None
    """the sensors the step's flight may cover (found at its first slot)."""
    holds: NDArray[np.bool_] | None = None
    """which candidate pairs hold after the slot last run (`sn.cover_pairs`)."""
    path: FloatArray | None = None
    """(slots_per_step, K, 2): where the UAVs are after each of the step's slots (found at its first slot)."""
    plan: sn.CoverPlan | None = None
    """the candidate pairs that hold at each of those positions (`sn.plan_cover`)."""


class WorldState(NamedTuple):
    """The world after slot `slot - 1` (slot = number of slots run so far)."""

    slot: int
    sensors: sn.SensorState
    uav_xy: FloatArray
    """shape (K, 2), the ground positions the sensors see (jump: the path-step waypoints; glide: where each
    UAV is after the slot last run)."""
    coverage: sn.Coverage
    generated_bits: int
    """sum of all arrivals since the epoch began."""
    glide: Glide | None = None
    """the path step under way, when the UAVs glide."""


class WorldStreams(NamedTuple):
    """The twin's random streams."""

    arrivals: np.random.Generator
    fading: np.random.Generator
    ties: np.random.Generator
    rates: np.random.Generator | None = None
    """the per-slot redraw of regional rates (None when the scenario has none)."""


def make_world(scn: Scenario, uav_xy: FloatArray | None = None) -> tuple[WorldStatic, WorldState, WorldStreams]:
    """Place sensors, draw terrain and UAV starts from the scenario's seed; empty buffers, Q = 0."""
    seed = scn.seed
    field = sn.make_field(scn, rng(seed, Stream.PLACEMENT))
    terrain = make_terrain(scn.terrain, scn.area, scn.fleet.coverage_radius_m, rng(seed, Stream.TERRAIN))
    static = WorldStatic(scn, field, terrain)
    redraws = field.region is not None and (scn.sensors.rate_redraw_min, scn.sensors.rate_redraw_max) != (1.0, 1.0)
    streams = WorldStreams(rng(seed, Stream.ARRIVALS), rng(seed, Stream.FADING), rng(seed, Stream.TIES),
                           rng(seed, Stream.RATES) if redraws else None)
    xy = start_positions(scn.fleet.count, scn.area, rng(seed, Stream.STARTS)) if uav_xy is None else uav_xy
    state = WorldState(0, sn.empty_state(field), np.asarray(xy, dtype=np.float64),
                       sn.cover(field, np.asarray(xy, dtype=np.float64), scn.fleet.coverage_radius_m, streams.ties), 0)
    return static, state, streams


def move_uavs(static: WorldStatic, state: WorldState, uav_xy: FloatArray, streams: WorldStreams,
              active: NDArray[np.bool_] | None = None) -> WorldState:
    """Place the UAVs at new waypoints (the start of a path step), recompute coverage, and draw the
    pending arrivals of sensors that come into coverage. UAVs outside `active` collect nothing.

    With `Fleet.motion = "glide"` the UAVs stay where they are: each of the step's slots (`run_slot`) moves
    them on towards the waypoints and recomputes coverage there."""
    xy = np.asarray(uav_xy, dtype=np.float64)
    if static.scenario.fleet.motion == "glide":
        return state._replace(glide=Glide(state.uav_xy, xy, 0, active))
    return place_uavs(static, state, xy, streams, active)


def place_uavs(static: WorldStatic, state: WorldState, xy: FloatArray, streams: WorldStreams,
               active: NDArray[np.bool_] | None) -> WorldState:
    """The UAVs at `xy` from now on: coverage there, pending arrivals of the sensors it takes in (also each
    slot where the twin follows real vehicles, whatever `Fleet.motion` says: twin.fleet)."""
    sensors = sn.leave_coverage(static.field, state.sensors, state.coverage, state.slot)
    cov = sn.cover(static.field, xy, static.scenario.fleet.coverage_radius_m, streams.ties, active)
    sensors, bits = sn.catch_up(static.field, sensors, cov.sensor, state.slot,
                                static.scenario.sensors.arrival_cap_bits, streams.arrivals)
    return state._replace(uav_xy=xy, coverage=cov, sensors=sensors, generated_bits=state.generated_bits + bits)


def flush(static: WorldStatic, state: WorldState, streams: WorldStreams) -> WorldState:
    """Draw every pending arrival, so that sensor buffers hold all bits generated so far."""
    sensors = sn.leave_coverage(static.field, state.sensors, state.coverage, state.slot)
    sensors, bits = sn.catch_up(static.field, sensors, state.coverage.uncovered, state.slot,
                                static.scenario.sensors.arrival_cap_bits, streams.arrivals)
    return state._replace(sensors=sensors, generated_bits=state.generated_bits + bits)


class SlotOutcome(NamedTuple):
    """One slot of the twin."""

    state: WorldState
    collected_bits: IntArray
    """A_u,k(t), shape (K,)."""
    gain: FloatArray
    """Gamma_k(t), linear, shape (K,): known before the slot's decision (MODEL.md §2.2, CSI)."""
    urgency: float
    """(1/L) sum phi after the slot."""


def run_slot(static: WorldStatic, state: WorldState, streams: WorldStreams) -> SlotOutcome:
    """Arrivals, collection and freshness for every sensor; the fading block for every UAV (gliding: the
    UAVs first move on by one slot's flight, coverage and d_k from there)."""
    scn = static.scenario
    if state.glide is not None:
        state = _glide_one_slot(static, state, streams)
    if streams.rates is not None:
        state = state._replace(sensors=sn.redraw_rates(static.field, state.sensors, scn.sensors.rate_redraw_min,
                                                       scn.sensors.rate_redraw_max, streams.rates))
    col = sn.collect(static.field, state.sensors, state.coverage, scn.sensors.arrival_cap_bits,
                     scn.upload_cap_bits, scn.fleet.count, streams.arrivals)
    gain = channel_gain(draw_fading(streams.fading, scn.fleet.count), cloud_distance_m(state.uav_xy, scn.radio),
                        scn.radio)
    new = state._replace(slot=state.slot + 1, sensors=col.state,
                         generated_bits=state.generated_bits + col.generated_bits)
    return SlotOutcome(new, col.collected_bits, gain, sn.urgency(col.state))


def _glide_one_slot(static: WorldStatic, state: WorldState, streams: WorldStreams) -> WorldState:
    g = state.glide
    assert g is not None
    fleet = static.scenario.fleet
    per_slot_m, radius = fleet.step_m / fleet.slots_per_step, fleet.coverage_radius_m
    slot = g.flown  # 0-based within the step
    if g.candidates is None:  # the step's first slot: the sensors its whole flight may reach, and who covers them
        cand = sn.candidates(static.field, g.start, g.target, radius, g.active)
        path = np.stack([glide_position(g.start, g.target, s, per_slot_m) for s in range(1, fleet.slots_per_step + 1)])
        g = g._replace(candidates=cand, path=path, plan=sn.plan_cover(static.field, cand, path, radius))
    assert g.candidates is not None and g.path is not None
    xy = g.path[slot] if slot < len(g.path) else glide_position(g.start, g.target, slot + 1, per_slot_m)
    if slot and np.array_equal(xy, state.uav_xy):
        return state._replace(glide=g._replace(flown=slot + 1))  # every UAV there already: coverage unchanged
    cand = g.candidates
    cov, holds = sn.cover_pairs(static.field, cand, xy, radius, streams.ties, g.plan, slot)
    changes = None if g.holds is None else sn.changed_sensors(cand, g.holds, holds)
    sensors, bits = sn.recover(static.field, state.sensors, state.coverage, cov, state.slot,
                               static.scenario.sensors.arrival_cap_bits, streams.arrivals, changes)
    return state._replace(glide=g._replace(flown=slot + 1, holds=holds), uav_xy=xy, coverage=cov,
                          sensors=sensors, generated_bits=state.generated_bits + bits)


def glide_position(start: FloatArray, target: FloatArray, slots: int, per_slot_m: float) -> FloatArray:
    """Where UAVs flying straight from `start` to `target` at `per_slot_m` per slot are after `slots` slots
    (K, 2): exactly at `target` once they can reach it. A move the area's edge shortened ends early (the
    authors' per-slot clipping slides along the edge instead: the same end point, MODEL.md §2.4)."""
    d = target - start
    dist = np.hypot(d[:, 0], d[:, 1])
    reach = slots * per_slot_m
    arrived = reach >= dist * (1.0 - 1e-12)
    frac = np.divide(reach, dist, out=np.ones_like(dist), where=~arrived)
    out: FloatArray = np.where(arrived[:, None], target, start + frac[:, None] * d)
    return out


def sensor_buffer_bits(state: WorldState) -> int:
    """Bits waiting in sensor buffers, as drawn so far (one of the accounting terms; see `flush`)."""
    return int(state.sensors.buffer_bits.sum())


def altitudes_m(static: WorldStatic, uav_xy: FloatArray) -> FloatArray:
    """Flight altitude of each UAV: the optimal altitude of the terrain region under it, shape (K,)."""
    return altitude_at(static.terrain, uav_xy)


def square_sums(static: WorldStatic, state: WorldState, centres: FloatArray) -> FloatArray:
    """Sum of Phi_l per cell of each UAV's R x R observation grid (Alg. 3 before penalty), (B, R, R).

    The grid is centred on each centre (MODEL.md §3 item 1): cell (i, j) spans
    [c_x - M/2 + delta i, ... + delta) x [c_y - M/2 + delta j, ... + delta); i indexes x, j indexes y.
    A sensor falls in the cell that contains it (floor binning). Reads only the sensors inside each
    square, through the spatial index.
    """
    learn = static.scenario.learning
    r, delta = learn.grid, float(learn.sight_m)
    half = 0.5 * learn.side_m
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    x0, y0 = c[:, 0] - half, c[:, 1] - half
    hits = static.field.spatial.query(x0, x0 + learn.side_m, y0, y0 + learn.side_m, filter_y=False)
    i = np.floor((static.field.x_m[hits.point] - x0[hits.rect]) / delta).astype(np.int64)
    j = np.floor((static.field.y_m[hits.point] - y0[hits.rect]) / delta).astype(np.int64)
    ok = (i >= 0) & (i < r) & (j >= 0) & (j < r)
    flat = (hits.rect[ok] * r + i[ok]) * r + j[ok]
    phi = sn.service_requirement_at(static.field, state.sensors, hits.point[ok])
    sums: FloatArray = np.bincount(flat, weights=phi, minlength=c.shape[0] * r * r).astype(np.float64)
    return sums.reshape(c.shape[0], r, r)


def urgency_grid(static: WorldStatic, state: WorldState, cell_m: float = 10.0) -> FloatArray:
    """Mean staleness phi of the sensors in each cell of a cell_m grid over the area, (nx, ny) (0 if empty)."""
    area = static.scenario.area
    nx, ny = int(np.ceil(area.width_m / cell_m)), int(np.ceil(area.height_m / cell_m))
    ix = np.minimum((static.field.x_m // cell_m).astype(np.int64), nx - 1)
    iy = np.minimum((static.field.y_m // cell_m).astype(np.int64), ny - 1)
    flat = ix * ny + iy
    total = np.bincount(flat, weights=state.sensors.staleness, minlength=nx * ny)
    count = np.bincount(flat, minlength=nx * ny)
    grid: FloatArray = np.divide(total, count, out=np.zeros(nx * ny), where=count > 0)
    return grid.reshape(nx, ny)
