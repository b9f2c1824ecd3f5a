"""Coverage planning from per-action features: the coordinated rule and the learned planner's scoring net.

Both planners score each of a UAV's 9 actions from a few numbers about where that action leads
(docs/planner.md has the design and the measurements):

* ``s8, s24, s48``: the Phi its coverage disc would hold 8, 24 and 48 m further along the action's
  heading (hover: here), counting only cells of its square in the area and outside the discs the other
  UAVs claim for the next step; each divided by the largest of these 27 values (so in [0, 1]);
* ``pull60, pull150``: how much the move brings the UAV closer to the stale data of its own region on the
  coarse map (mean staleness phi per ``COARSE_CELL_M`` cell over the whole area, published by the twin):
  the relative change of sum_c phi_c exp(-d(x, c) / L) over the cells nearer to this UAV than to any other
  claimed position and outside the others' discs, times L / step (about the cosine of the heading to that
  stale mass);
* ``inside``, ``overlap``: the share of the 8 m disc's cells inside the area, and inside others' claims;
* ``hover``: 1 for the hover action;
* ``level``: log(1 + largest disc value / (mean coarse phi x 1.1e4)), the same for all actions (how stale
  the UAV's surroundings are against the whole area).

The learned planner reads the square and the coarse map through a border weighting (`regime`): a point
near the border can be covered from only part of a disc of UAV positions (half at an edge, a quarter at a
corner), so under an even spread of UAVs its sensors are covered less often. Where the fleet's coverage
capacity is slack (K = 9) that starves them (within 5 m of the border a duty of 0.24-0.26 against 0.39-0.42
inside; docs/planner.md), and weighing them up by 1 / (their disc's share inside the area) feeds them;
where capacity binds (K = 6) a disc over the border covers fewer sensors, and weighing them down
collects more. The pull features are scaled by the regime's pull weight.

Claims: the coordinated rule decides UAV by UAV (sequential conflict resolution: UAV k claims the next
positions UAVs < k chose, the current positions of the others); the learned planner decides all UAVs at
once and claims each other UAV's momentum prediction p + (p - p_prev), which needs no message beyond the
positions every agent already receives.

Pure numpy; batched over B observers, and each observer's numbers do not depend on the batch.
"""

from __future__ import annotations

import json
import math
from itertools import pairwise
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from core.arrays import FloatArray, IntArray
from core.config import Area, Learning, Scenario
from core.kinematics import HOVER, N_ACTIONS, action_vectors, clip_to_area

COARSE_CELL_M = 20.0
"""Cell side of the coarse urgency map the learned planner reads (30 x 20 cells on the 600 x 400 m area)."""
LOOK_AHEAD_M = (8.0, 24.0, 48.0)
PULL_SCALES_M = (60.0, 150.0)
FEATURES = ("s8", "s24", "s48", "pull60", "pull150", "inside", "overlap", "hover", "level")
N_FEATURES = len(FEATURES)
LOOK_AHEAD_WEIGHTS = np.array([1.0, 0.5, 0.25])
"""The coordinated rule's weights of s8, s24, s48."""
PRIOR_WEIGHTS = np.array([1.0, 0.5, 0.25, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
"""The learned planner's fixed prior: its score is PRIOR_WEIGHTS . f + CORRECTION_BOUND tanh(MLP(f))."""
BORDER_EXPONENT = (-0.75, 1.0)
"""beta of the border weighting (share inside ** -beta) where the fleet's capacity binds, and where it is slack."""
PULL_WEIGHT = (0.25, 0.5)
"""the pull features' weight where capacity binds, and where it is slack."""
CAPACITY_BOUND, CAPACITY_SLACK = 1.03, 1.54
"""`capacity_ratio` of the two regimes (K = 6 and K = 9 at the defaults); linear in between (lab-chosen on
development seeds 200-202, docs/planner.md)."""
CORRECTION_BOUND = 0.3
"""The learned correction moves an action's score by less than this (a trust region around the prior:
unbounded corrections learned in 5 minutes flew worse than the prior, docs/planner.md)."""


# ---------------------------------------------------------------------------------------------
# Geometry


def grid_origin(centre: FloatArray, learn: Learning) -> FloatArray:
    """(B, 2) corner of each observer's square (cell (0, 0) starts there)."""
    return np.asarray(centre, dtype=np.float64).reshape(-1, 2) - 0.5 * learn.side_m


def cell_axes(centre: FloatArray, learn: Learning) -> tuple[FloatArray, FloatArray]:
    """Cell-centre coordinates along x and y, each (B, R)."""
    o = grid_origin(centre, learn)
    offs = learn.sight_m * (np.arange(learn.grid) + 0.5)
    return o[:, 0:1] + offs, o[:, 1:2] + offs


def disc_sums(value: FloatArray, centre: FloatArray, points: FloatArray, learn: Learning,
              radius_m: float) -> FloatArray:
    """(B, P): sum of `value` (B, R, R) over the cells whose centre is within radius_m of each point (B, P, 2).

    Row by row: a disc meets row i of cells in one run of columns, found from the circle equation, and
    the run's sum comes from the row's prefix sums.
    """
    b_n, r, _ = value.shape
    d = float(learn.sight_m)
    o = grid_origin(centre, learn)
    cx = o[:, 0:1] + d * (np.arange(r) + 0.5)  # (B, R)
    pref = np.concatenate([np.zeros((b_n, r, 1)), np.cumsum(value, axis=2)], axis=2)  # (B, R, R+1)
    dx2 = (cx[:, None, :] - points[:, :, 0:1]) ** 2  # (B, P, R)
    half = np.sqrt(np.maximum(radius_m * radius_m - dx2, 0.0))
    py = points[:, :, 1:2] - o[:, None, 1:2]
    lo = np.clip(np.ceil((py - half) / d - 0.5), 0, r).astype(np.int64)
    hi = np.clip(np.floor((py + half) / d - 0.5) + 1, 0, r).astype(np.int64)
    hi = np.maximum(hi, lo)
    bi = np.arange(b_n)[:, None, None]
    ri = np.arange(r)[None, None, :]
    s = (pref[bi, ri, hi] - pref[bi, ri, lo]) * (dx2 <= radius_m * radius_m)
    out: FloatArray = s.sum(axis=2)
    return out


def claimed_mask(centre: FloatArray, claimed: FloatArray, self_id: IntArray, learn: Learning,
                 radius_m: float) -> NDArray[np.bool_]:
    """(B, R, R): cells of each observer's square whose centre lies in another UAV's claimed disc."""
    cx, cy = cell_axes(centre, learn)
    c = np.asarray(claimed, dtype=np.float64)
    others = np.arange(c.shape[0])[None, :] != np.asarray(self_id).reshape(-1, 1)  # (B, K)
    dx2 = (cx[:, None, :] - c[None, :, 0, None]) ** 2  # (B, K, R)
    dy2 = (cy[:, None, :] - c[None, :, 1, None]) ** 2
    r2 = radius_m * radius_m
    taken = np.zeros((cx.shape[0], learn.grid, learn.grid), dtype=bool)
    near = others & (dx2.min(axis=2) <= r2) & (dy2.min(axis=2) <= r2)
    for b, k in zip(*np.nonzero(near), strict=True):
        taken[b] |= (dx2[b, k][:, None] + dy2[b, k][None, :]) <= r2
    return taken


def inside_mask(centre: FloatArray, learn: Learning, area: Area) -> NDArray[np.bool_]:
    """(B, R, R): cells whose centre lies in the area."""
    cx, cy = cell_axes(centre, learn)
    in_x = (cx >= 0.0) & (cx <= area.width_m)
    in_y = (cy >= 0.0) & (cy <= area.height_m)
    return in_x[:, :, None] & in_y[:, None, :]


def coarse_axes(area: Area, cell_m: float = COARSE_CELL_M) -> tuple[FloatArray, FloatArray]:
    """The coarse map's cell-centre coordinates along x (nx,) and y (ny,)."""
    nx, ny = int(np.ceil(area.width_m / cell_m)), int(np.ceil(area.height_m / cell_m))
    return (np.arange(nx) + 0.5) * cell_m, (np.arange(ny) + 0.5) * cell_m


def coarse_centres(area: Area, cell_m: float = COARSE_CELL_M) -> FloatArray:
    """(nx * ny, 2) centres of the coarse map's cells, x-major (the order of `urgency_grid(...).ravel()`)."""
    gx, gy = np.meshgrid(*coarse_axes(area, cell_m), indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def momentum_claims(uav_xy: FloatArray, prev_xy: FloatArray | None, area: Area) -> FloatArray:
    """(K, 2): each UAV's predicted next position p + (p - p_prev), clipped (p itself without a previous step)."""
    xy = np.asarray(uav_xy, dtype=np.float64)
    if prev_xy is None:
        return xy.copy()
    return clip_to_area(2.0 * xy - np.asarray(prev_xy, dtype=np.float64), area)


# ---------------------------------------------------------------------------------------------
# The border weighting


def capacity_ratio(scn: Scenario) -> float:
    """The share of the area K discs cover at once over the share of slots a sensor of mean rate must be
    covered to keep up (lam / B): below 1 no planner keeps up (docs/planner.md, "capacity")."""
    s, area, r = scn.sensors, scn.area, scn.fleet.coverage_radius_m
    rate = 0.25 * (s.rate_min_bits + s.rate_max_bits) * (s.rate_redraw_min + s.rate_redraw_max)
    need = rate * s.rate_per_slot(scn.slot_s) / max(scn.upload_cap_bits, 1e-9)
    covered = scn.fleet.count * math.pi * r * r / (area.width_m * area.height_m)
    return covered / max(need, 1e-12)


def regime(scn: Scenario) -> tuple[float, float]:
    """(beta, pull weight) of the learned planner's inputs for this fleet: BORDER_EXPONENT and PULL_WEIGHT
    interpolated linearly in `capacity_ratio` between CAPACITY_BOUND and CAPACITY_SLACK (constant outside)."""
    t = min(1.0, max(0.0, (capacity_ratio(scn) - CAPACITY_BOUND) / (CAPACITY_SLACK - CAPACITY_BOUND)))
    return (BORDER_EXPONENT[0] + t * (BORDER_EXPONENT[1] - BORDER_EXPONENT[0]),
            PULL_WEIGHT[0] + t * (PULL_WEIGHT[1] - PULL_WEIGHT[0]))


def _share_inside_1d(v: FloatArray, length: float, r: float) -> FloatArray:
    """Share of a disc of radius r centred at coordinate v that lies within [0, length] along one axis
    (1 minus the circular segments beyond each end; length >= 2r, so at most one end cuts)."""
    def beyond(e: FloatArray) -> FloatArray:
        t = np.clip(e / r, -1.0, 1.0)
        out: FloatArray = (np.arccos(t) - t * np.sqrt(1.0 - t * t)) / math.pi
        return out
    return 1.0 - beyond(v) - beyond(length - v)


def border_weights(x: FloatArray, y: FloatArray, scn: Scenario, beta: float) -> tuple[FloatArray, FloatArray]:
    """Per-axis factors whose product at (x, y) is (share inside the area of the coverage disc there) ** -beta;
    the share is taken as the product of the two axes' shares (exact at edges and corners), at least 1/4."""
    r, area = scn.fleet.coverage_radius_m, scn.area
    sx = np.maximum(_share_inside_1d(np.asarray(x, dtype=np.float64), area.width_m, r), 0.5)
    sy = np.maximum(_share_inside_1d(np.asarray(y, dtype=np.float64), area.height_m, r), 0.5)
    return sx ** -beta, sy ** -beta


# ---------------------------------------------------------------------------------------------
# Features


def look_ahead_points(centre: FloatArray, scn: Scenario) -> FloatArray:
    """(B, 27, 2): for each look-ahead distance (outer) and action (inner), the point it leads to."""
    c = np.asarray(centre, dtype=np.float64).reshape(-1, 2)
    unit = action_vectors(1.0)
    return np.concatenate([clip_to_area(c[:, None, :] + unit[None] * d, scn.area) for d in LOOK_AHEAD_M], axis=1)


def disc_values(square: FloatArray, centre: FloatArray, claimed: FloatArray, self_id: IntArray,
                scn: Scenario) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(B, 3, 9) free Phi per look-ahead and action, and (B, 9) the 8 m discs' shares in the area and in
    others' claims."""
    learn, r = scn.learning, scn.fleet.coverage_radius_m
    c = np.asarray(centre, dtype=np.float64).reshape(-1, 2)
    inside = inside_mask(c, learn, scn.area)
    taken = claimed_mask(c, claimed, self_id, learn, r) & inside
    free = np.asarray(square, dtype=np.float64) * (inside & ~taken)
    pts = look_ahead_points(c, scn)
    s = disc_sums(free, c, pts, learn, r).reshape(c.shape[0], len(LOOK_AHEAD_M), N_ACTIONS)
    p8 = pts[:, :N_ACTIONS]
    n_all = np.maximum(disc_sums(np.ones(free.shape), c, p8, learn, r), 1.0)
    n_in = disc_sums(inside.astype(np.float64), c, p8, learn, r)
    n_taken = disc_sums(taken.astype(np.float64), c, p8, learn, r)
    return s, n_in / n_all, n_taken / n_all


def pull(coarse_phi: FloatArray, centre: FloatArray, claimed: FloatArray, self_id: IntArray,
         scn: Scenario) -> FloatArray:
    """(B, len(PULL_SCALES_M), 9): the pull features (module docstring) from the coarse map (nx, ny)."""
    area, r, step = scn.area, scn.fleet.coverage_radius_m, scn.fleet.step_m
    cell = area.width_m / np.asarray(coarse_phi).shape[0]
    g = coarse_centres(area, cell)
    phi = np.asarray(coarse_phi, dtype=np.float64).ravel()
    c = np.asarray(centre, dtype=np.float64).reshape(-1, 2)
    q = np.asarray(claimed, dtype=np.float64)
    others = np.arange(q.shape[0])[None, :] != np.asarray(self_id).reshape(-1, 1)  # (B, K)
    d2_claim = (g[:, 0, None] - q[None, :, 0]) ** 2 + (g[:, 1, None] - q[None, :, 1]) ** 2  # (N, K)
    d2_other = np.where(others[:, None, :], d2_claim[None], np.inf).min(axis=2)  # (B, N)
    d2_me = (g[None, :, 0] - c[:, 0:1]) ** 2 + (g[None, :, 1] - c[:, 1:2]) ** 2
    mass = phi[None] * ((d2_me <= d2_other) & (d2_other > r * r))  # (B, N)
    cand = clip_to_area(c[:, None, :] + action_vectors(step)[None], area)  # (B, 9, 2)
    dist = np.sqrt((cand[:, :, 0, None] - g[:, 0]) ** 2 + (cand[:, :, 1, None] - g[:, 1]) ** 2)  # (B, 9, N)
    out = np.empty((c.shape[0], len(PULL_SCALES_M), N_ACTIONS))
    for i, scale in enumerate(PULL_SCALES_M):
        p = np.einsum("ban,bn->ba", np.exp(-dist / scale), mass)
        out[:, i] = (p / (p[:, HOVER:HOVER + 1] + 1e-9) - 1.0) * (scale / max(step, 1e-9))
    return out


def features(square: FloatArray, centre: FloatArray, claimed: FloatArray, self_id: IntArray,
             coarse_phi: FloatArray, scn: Scenario) -> FloatArray:
    """(B, 9, N_FEATURES) float64: the features of FEATURES for each observer's 9 actions.

    square: (B, R, R) Phi sums of the observers' squares; centre: (B, 2) their positions; claimed: (K, 2)
    every UAV's claimed next position (an observer's own entry is not read); self_id: (B,) the observers'
    indices; coarse_phi: (nx, ny) mean staleness per coarse cell over the area.
    """
    c = np.asarray(centre, dtype=np.float64).reshape(-1, 2)
    b_n = c.shape[0]
    beta, pull_weight = regime(scn)
    square = np.asarray(square, dtype=np.float64)
    coarse_phi = np.asarray(coarse_phi, dtype=np.float64)
    if beta != 0.0:
        wx, wy = border_weights(*cell_axes(c, scn.learning), scn, beta)
        square = square * wx[:, :, None] * wy[:, None, :]
        cx, cy = border_weights(*coarse_axes(scn.area, scn.area.width_m / coarse_phi.shape[0]), scn, beta)
        coarse_phi = coarse_phi * (cx[:, None] * cy[None, :])
    s, share_in, share_taken = disc_values(square, c, claimed, self_id, scn)
    best = s.reshape(b_n, -1).max(axis=1) + 1e-9  # (B,)
    g = pull(coarse_phi, c, claimed, self_id, scn) * pull_weight
    level = np.log1p(best / (float(np.mean(coarse_phi)) * 1.1e4 + 1e-9))
    hover = (np.arange(N_ACTIONS) == HOVER).astype(np.float64)
    cols = [s[:, 0] / best[:, None], s[:, 1] / best[:, None], s[:, 2] / best[:, None], g[:, 0], g[:, 1],
            share_in, share_taken, np.broadcast_to(hover, (b_n, N_ACTIONS)),
            np.broadcast_to(level[:, None], (b_n, N_ACTIONS))]
    return np.stack(cols, axis=2)


# ---------------------------------------------------------------------------------------------
# The coordinated rule


def pick_best(scores: FloatArray, u: FloatArray) -> IntArray:
    """Argmax per row, ties broken by a uniform u (B,) (as greedy does)."""
    best = scores >= scores.max(axis=1, keepdims=True)
    n_best = best.sum(axis=1)
    pick = np.minimum((u * n_best).astype(np.int64), n_best - 1)
    order = np.cumsum(best, axis=1) - 1
    return np.argmax(best & (order == pick[:, None]), axis=1).astype(np.int64)


def coordinated_actions(square: FloatArray, uav_xy: FloatArray, scn: Scenario,
                        rngs: list[np.random.Generator]) -> IntArray:
    """Sequential greedy with look-ahead for all K UAVs: UAV k maximises LOOK_AHEAD_WEIGHTS . (s8, s24, s48)
    over the cells no other UAV claims, where UAVs < k claim the next position they chose and the others
    their current one. One uniform per UAV from its stream (ties), whatever the outcome."""
    xy = np.asarray(uav_xy, dtype=np.float64)
    claimed = xy.copy()
    moves = action_vectors(scn.fleet.step_m)
    out = np.zeros(xy.shape[0], dtype=np.int64)
    for k in range(xy.shape[0]):
        me = np.array([k])
        s, _, _ = disc_values(square[k:k + 1], xy[me], claimed, me, scn)
        score = np.einsum("d,bda->ba", LOOK_AHEAD_WEIGHTS, s)
        out[k] = pick_best(score, np.array([rngs[k].random()]))[0]
        claimed[k] = clip_to_area(xy[k] + moves[out[k]], scn.area)
    return out


# ---------------------------------------------------------------------------------------------
# The learned planner's scoring network and its model file

MODEL_FORMAT = "uavmec.planner/2"
"""/2: the features read the square and coarse map through the border weighting (`regime`)."""
MODEL_KIND = "coverage-q"
MODEL_MAGIC = b"UAVMEC-PLANNER\n"


class ModelError(ValueError):
    """A planner model (file contents) is not a coverage-q model this code can fly."""


def layer_shapes(hidden: tuple[int, ...]) -> dict[str, tuple[int, ...]]:
    """Parameter names and shapes of the per-action MLP N_FEATURES -> hidden... -> 1 (torch Linear layout)."""
    sizes = (N_FEATURES, *hidden, 1)
    shapes: dict[str, tuple[int, ...]] = {}
    for i, (a, b) in enumerate(pairwise(sizes)):
        shapes[f"l{i}.weight"] = (b, a)
        shapes[f"l{i}.bias"] = (b,)
    return shapes


class ScoringNet:
    """score(f) = PRIOR_WEIGHTS . f + CORRECTION_BOUND tanh(MLP(f)) for each action's features (ReLU hidden
    layers), in numpy.

    Each action's score is computed on its own row, so a UAV's scores do not depend on the batch.
    """

    def __init__(self, params: dict[str, NDArray[np.float32]], hidden: tuple[int, ...]) -> None:
        shapes = layer_shapes(hidden)
        if list(params) != list(shapes) or any(params[k].shape != v for k, v in shapes.items()):
            raise ModelError(f"parameters do not match the {MODEL_KIND} layout {shapes}")
        self.params = params
        self.hidden = tuple(hidden)

    @classmethod
    def zeros(cls, hidden: tuple[int, ...] = (64, 64)) -> ScoringNet:
        """A net whose correction is 0 (it flies the prior)."""
        return cls({k: np.zeros(v, dtype=np.float32) for k, v in layer_shapes(hidden).items()}, hidden)

    def __call__(self, feats: FloatArray) -> FloatArray:
        """(B, 9, N_FEATURES) -> (B, 9) float64 scores."""
        h = np.asarray(feats, dtype=np.float32)
        n = len(self.hidden) + 1
        for i in range(n):
            h = h @ self.params[f"l{i}.weight"].T + self.params[f"l{i}.bias"]
            if i < n - 1:
                h = np.maximum(h, np.float32(0))
        prior = np.asarray(feats, dtype=np.float64) @ PRIOR_WEIGHTS
        out: FloatArray = prior + CORRECTION_BOUND * np.tanh(h[..., 0].astype(np.float64))
        return out

    def to_bytes(self, meta: dict[str, Any] | None = None) -> bytes:
        """The model file: magic line, one JSON header line, then every parameter as float32 little-endian."""
        header = {"format": MODEL_FORMAT, "kind": MODEL_KIND, "features": list(FEATURES),
                  "prior": PRIOR_WEIGHTS.tolist(), "correction_bound": CORRECTION_BOUND, "hidden": list(self.hidden),
                  "meta": meta or {}}
        blob = b"".join(p.astype("<f4").tobytes() for p in self.params.values())
        return MODEL_MAGIC + json.dumps(header, sort_keys=True).encode() + b"\n" + blob

    @classmethod
    def from_bytes(cls, data: bytes) -> tuple[ScoringNet, dict[str, Any]]:
        """Parse a model file's bytes; ModelError saying what is wrong (kind, version, shape, truncation)."""
        if not data.startswith(MODEL_MAGIC):
            raise ModelError("not a uavmec planner model (no UAVMEC-PLANNER header; a dqn checkpoint goes with "
                             "--policy dqn)")
        rest = data[len(MODEL_MAGIC):]
        end = rest.find(b"\n")
        if end < 0:
            raise ModelError("truncated (the header line is incomplete)")
        try:
            header = json.loads(rest[:end])
        except ValueError as err:
            raise ModelError(f"its header is not JSON ({err})") from err
        hidden = _check_header(header)
        shapes = layer_shapes(tuple(hidden))
        need = sum(math.prod(s) for s in shapes.values()) * 4
        blob = rest[end + 1:]
        if len(blob) != need:
            what = "truncated" if len(blob) < need else "too long"
            raise ModelError(f"{what}: {len(blob)} bytes of weights, hidden {hidden} needs {need}")
        flat = np.frombuffer(blob, dtype="<f4")
        if not math.isfinite(float(flat.sum(dtype=np.float64))):
            raise ModelError("a weight is not finite")
        params: dict[str, NDArray[np.float32]] = {}
        i = 0
        for name, shape in shapes.items():
            n = math.prod(shape)
            params[name] = flat[i:i + n].reshape(shape).astype(np.float32)
            i += n
        meta = header.get("meta") if isinstance(header.get("meta"), dict) else {}
        return cls(params, tuple(hidden)), meta


def _check_header(header: object) -> list[int]:
    """The hidden sizes of a model header that this version reads; ModelError otherwise."""
    if not isinstance(header, dict):
        raise ModelError("its header is not a JSON object")
    if header.get("format") != MODEL_FORMAT:
        raise ModelError(f"format {header.get('format')!r}, this version reads {MODEL_FORMAT!r}")
    if header.get("kind") != MODEL_KIND:
        raise ModelError(f"planner kind {header.get('kind')!r}, expected {MODEL_KIND!r}")
    if header.get("features") != list(FEATURES):
        raise ModelError(f"features {header.get('features')} differ from this version's {list(FEATURES)}")
    if header.get("prior") != PRIOR_WEIGHTS.tolist() or header.get("correction_bound") != CORRECTION_BOUND:
        raise ModelError("its prior weights or correction bound differ from this version's")
    hidden = header.get("hidden")
    if (not isinstance(hidden, list) or not 1 <= len(hidden) <= 4
            or not all(isinstance(h, int) and 1 <= h <= 1024 for h in hidden)):
        raise ModelError(f"hidden layer sizes {hidden!r} are not 1-4 sizes in 1..1024")
    return hidden


class Scored(NamedTuple):
    actions: IntArray
    scores: FloatArray
    features: FloatArray


def learned_actions(net: ScoringNet, square: FloatArray, uav_xy: FloatArray, prev_xy: FloatArray | None,
                    self_id: IntArray, coarse_phi: FloatArray, scn: Scenario, eps: float,
                    rngs: list[np.random.Generator]) -> Scored:
    """The learned planner's choice for observers `self_id`: argmax of the scores, epsilon-greedy with each
    observer's stream (two draws per observer per call, whatever the outcome: u, then a random action)."""
    xy = np.asarray(uav_xy, dtype=np.float64)
    ids = np.asarray(self_id, dtype=np.int64).reshape(-1)
    claims = momentum_claims(xy, prev_xy, scn.area)
    f = features(square, xy[ids], claims, ids, coarse_phi, scn)
    scores = net(f)
    greedy = np.argmax(scores, axis=1).astype(np.int64)
    u = np.array([r.random() for r in rngs])
    rand = np.array([r.integers(0, N_ACTIONS) for r in rngs], dtype=np.int64)
    return Scored(np.where(u < eps, rand, greedy).astype(np.int64), scores, f)


# ---------------------------------------------------------------------------------------------
# The learned planner's reward

REWARD_SCALE = 100.0
"""rewards are in units of urgency (1/L sum phi) x this."""


def sole_removal(x_m: FloatArray, y_m: FloatArray, covered: IntArray, owner: IntArray, phi_start: FloatArray,
                 phi_end: FloatArray, slots: int, uav_xy: FloatArray, radius_m: float, k: int) -> FloatArray:
    """(K,) difference reward of a path step: the staleness each UAV removed from sensors no other UAV's
    disc holds, REWARD_SCALE / L x sum (phi_start + slots - phi_end) over those sensors.

    Coverage is fixed for the step's slots (UAVs move only at its start), so `covered`/`owner` (the
    step's coverage), the staleness at the step's start and end describe the whole step. Summed over
    UAVs with the shared sensors added back, this is the team's urgency drop, L (U_start + slots - U_end).
    """
    xy = np.asarray(uav_xy, dtype=np.float64)
    cov = np.asarray(covered, dtype=np.int64)
    d2 = (x_m[cov, None] - xy[None, :, 0]) ** 2 + (y_m[cov, None] - xy[None, :, 1]) ** 2
    sole = (d2 <= radius_m * radius_m).sum(axis=1) == 1
    start, end = np.asarray(phi_start, dtype=np.float64), np.asarray(phi_end, dtype=np.float64)
    removed = (start[cov] + slots - end[cov]) * sole
    out = np.bincount(owner, weights=removed, minlength=k).astype(np.float64) * (REWARD_SCALE / x_m.size)
    return out
