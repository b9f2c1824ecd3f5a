"""Does a fleet-wide patrol beat the learned planner's prior? (issue 12; docs/planner-notes.md)

The patrol: `--lanes` horizontal lanes, evenly spaced from `--lane-inset` m off the top to as far off the
bottom, joined in pairs into racetracks that turn `--turn-inset` m from the sides (`--layout serpentine`: one
loop through them all). The UAVs are shared out among the racetracks and spread evenly along each; every one's
progress along its loop is locked to a phase moving `--phase-step` m per path step, so their spacing never
collapses. Across the lane a UAV may stray up to `--lateral` m, choosing among the moves that keep it within
`--tolerance` m of its phase the one the prior scores best (0: it flies the lane itself). Path layer, no
exploration. Variants: `--leash M` replaces the box by a soft pull back towards the phase point, `--adapt M`
moves the lanes towards the staleness, `--shifts/--shift-every` move every lane up or down in turn, `--free N`
lets N UAVs fly the prior instead, `--alternate P,Q` patrols P slots and flies the prior Q slots in turn. It
flies the prior over the same seeds too (unless `--patrol-only`) and prints each run's mean urgency and
deciles; over the last two thirds of the run `--bands M` adds each y band's covered share and `--revisits`
how regularly sensors are revisited, against the fleet's sweep bound. No assertions.

Run: OMP_NUM_THREADS=1 python bench/bench_planner_patrol.py [--uavs 9] [--seeds 200-202] [--slots 10000]
     [--layout racetracks|serpentine] [--lateral 30] [--bands 20] [--revisits]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from core.config import Scenario
from core.coverage import ScoringNet
from core.kinematics import action_vectors
from uavmec.train import PathWorld, parse_ints

PRIOR = ScoringNet.zeros()


class Loop:
    """A closed polyline, walked by arc length."""

    def __init__(self, corners: NDArray[np.float64]) -> None:
        self.corners = corners
        self.cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(corners, axis=0), axis=1))])

    def at(self, s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The point at arc length s (mod the length) and the unit tangent there."""
        s %= self.cum[-1]
        i = min(int(np.searchsorted(self.cum, s, side="right")) - 1, len(self.corners) - 2)
        d = self.corners[i + 1] - self.corners[i]
        return self.corners[i] + (s - self.cum[i]) / (self.cum[i + 1] - self.cum[i]) * d, d / np.linalg.norm(d)


def lane_ys(scn: Scenario, lanes: int, lane_inset: float, shift: float = 0.0) -> list[float]:
    """`lanes` evenly spaced from `lane_inset` m off the bottom to as far off the top, all `shift` m up."""
    h = scn.area.height_m
    return [shift + lane_inset + i * (h - 2 * lane_inset) / (lanes - 1) for i in range(lanes)]


def patrol_loops(scn: Scenario, ys: list[float], turn_inset: float, layout: str) -> list[Loop]:
    """racetracks: the lanes at heights `ys` joined in pairs, one loop each; serpentine: one loop through every
    lane in turn, back along the side it ends on, so that every lane is passed equally often."""
    w = scn.area.width_m
    x0, x1 = turn_inset, w - turn_inset
    if layout == "serpentine":
        snake = [pt for i, y in enumerate(ys) for pt in (((x0, y), (x1, y)) if i % 2 == 0 else ((x1, y), (x0, y)))]
        return [Loop(np.array([*snake, snake[0]]))]
    pairs = zip(ys[::2], ys[1::2], strict=True)
    return [Loop(np.array([(x0, ya), (x1, ya), (x1, yb), (x0, yb), (x0, ya)])) for ya, yb in pairs]


class Duty:
    """Each sensor's share of slots under some UAV's disc, and how regularly it is revisited, counted over
    the last two thirds of a run (sampled once per path step)."""

    def __init__(self, world: PathWorld, slots: int) -> None:
        self.world, self.start = world, slots // 3
        n = world.static.field.x_m.size
        self.covered = np.zeros(n)
        self.slots = 0
        self.gap = np.zeros(n)  # slots since each sensor was last covered
        self.gap_sq = 0.0  # summed squares of the gaps that ended in the counted part
        self.episodes = 0  # coverage episodes begun in the counted part

    def count(self) -> None:
        n = self.world.scn.fleet.slots_per_step
        now = np.zeros(self.gap.size, dtype=bool)
        now[self.world.state.coverage.sensor] = True
        if len(self.world.urgency) > self.start:
            self.covered[now] += n
            self.slots += n
            ended = now & (self.gap > 0)
            self.gap_sq += float(np.sum(self.gap[ended] ** 2))
            self.episodes += int(np.sum(ended))
        self.gap = np.where(now, 0.0, self.gap + n)

    def revisits(self) -> str:
        """Visits per sensor and the uncovered part of its staleness: phi grows by 1 per uncovered slot, so
        a gap of g slots adds g^2 / 2 to the summed staleness."""
        sensors, slots = self.gap.size, max(self.slots, 1)
        rms_gap = np.sqrt(self.gap_sq / max(self.episodes, 1))
        return (f"covered share {self.covered.mean() / slots:.3f}, coverage episodes per sensor per 1000 slots "
                f"{1000 * self.episodes / (sensors * slots):.2f}, rms gap {rms_gap:.0f} slots, "
                f"uncovered staleness sum g^2 / (2 T L) {self.gap_sq / (2 * slots * sensors):.1f}")

    def by_band(self, band_m: float) -> str:
        f = self.world.static.field
        band = (f.y_m // band_m).astype(int)
        share = self.covered / max(self.slots, 1)
        return " ".join(f"{share[band == b].mean():.2f}" for b in range(int(band.max()) + 1))


def sweep_bound(scn: Scenario) -> str:
    """What the fleet's sweep rate allows at best: a disc moving at full speed meets new sensors at 2 r v per
    slot, so per sensor at most K 2 r v / A episodes per slot; with every sensor revisited at that rate and
    the mean covered share K pi r^2 / A, each gap is (1 - share) / rate slots."""
    fleet, area = scn.fleet, scn.area
    r, v, a = fleet.coverage_radius_m, fleet.step_m / fleet.slots_per_step, area.width_m * area.height_m
    rate, share = fleet.count * 2 * r * v / a, min(fleet.count * np.pi * r * r / a, 1.0)
    gap = (1 - share) / rate
    return (f"sweep bound: covered share <= {share:.3f}, episodes per sensor per 1000 slots <= {1000 * rate:.2f}, "
            f"so with even revisits a gap of {gap:.0f} slots and g^2 / (2 T L) = {gap * gap * rate / 2:.1f}")


def fly(scn: Scenario, slots: int, args: argparse.Namespace | None) -> tuple[NDArray[np.float64], Duty]:
    """Urgency per slot of the prior (args None) or of the patrol, and its sensors' covered shares."""
    world = PathWorld(scn)
    duty = Duty(world, slots)
    k = scn.fleet.count
    if args is None:
        while len(world.urgency) < slots:
            world.fly(world.scored(PRIOR).actions)
            duty.count()
        return np.array(world.urgency[:slots]), duty
    layouts = [patrol_loops(scn, lane_ys(scn, args.lanes, args.lane_inset, dy), args.turn_inset, args.layout)
               for dy in args.shifts]
    loops = layouts[0]
    ys = np.array(lane_ys(scn, args.lanes, args.lane_inset))
    patrollers = k - args.free
    per = np.full(len(loops), patrollers // len(loops))
    per[: patrollers % len(loops)] += 1
    posts = [(i, j * loop.cum[-1] / m) for i, (loop, m) in enumerate(zip(loops, per, strict=True)) for j in range(m)]
    lengths = [loop.cum[-1] for loop in loops]

    def assign(t: int) -> dict[int, int]:
        """The UAVs nearest the posts at phase t patrol them; the others (--free) fly the prior."""
        at = np.array([loops[i].at(offset + t * args.phase_step)[0] for i, offset in posts])
        rows, cols = linear_sum_assignment(np.linalg.norm(world.state.uav_xy[:, None] - at[None], axis=2))
        return dict(zip(rows.tolist(), cols.tolist(), strict=True))

    post_of = assign(0)
    moves = action_vectors(scn.fleet.step_m)
    t = 0
    patrol_s, prior_s = args.alternate or (slots, 0)
    was_patrolling = True
    while len(world.urgency) < slots:
        t += 1
        scores = world.scored(PRIOR).scores
        actions = np.zeros(k, dtype=np.int64)
        slot = len(world.urgency)
        loops = layouts[slot // args.shift_every % len(layouts)] if args.shift_every else layouts[0]
        if args.adapt > 0:  # every lane moves towards the staleness centroid of its band of y
            ys = adapted_lanes(ys, world.coarse(), scn, args.adapt)
            loops = patrol_loops(scn, ys.tolist(), args.turn_inset, args.layout)
            # keep each post's share of its loop as the loop's length changes
            posts = [(i, (offset + t * args.phase_step) * loops[i].cum[-1] / lengths[i] - t * args.phase_step)
                     for i, offset in posts]
            lengths = [loop.cum[-1] for loop in loops]
        patrolling = slot % (patrol_s + prior_s) < patrol_s
        if patrolling and not was_patrolling:
            post_of = assign(t)  # back from the prior: the nearest posts at the current phase
        was_patrolling = patrolling
        for u in range(k):
            if u not in post_of or not patrolling:
                actions[u] = int(np.argmax(scores[u]))
                continue
            i, offset = posts[post_of[u]]
            goal, tangent = loops[i].at(offset + t * args.phase_step)
            rel = world.state.uav_xy[u] + moves - goal
            if args.leash > 0:  # free within --leash m of the phase point, pulled back beyond
                off = np.maximum(0.0, np.linalg.norm(rel, axis=1) - args.leash) / scn.fleet.step_m
                actions[u] = int(np.argmax(scores[u] - off))
                continue
            along, across = rel @ tangent, rel @ np.array([-tangent[1], tangent[0]])
            ok = (np.abs(along) <= args.tolerance) & (np.abs(across) <= args.lateral)
            actions[u] = (int(np.argmax(np.where(ok, scores[u], -np.inf))) if ok.any()
                          else int(np.argmin(np.linalg.norm(rel, axis=1))))
        world.fly(actions)
        duty.count()
    return np.array(world.urgency[:slots]), duty


def adapted_lanes(ys: NDArray[np.float64], coarse_phi: NDArray[np.float64], scn: Scenario,
                  rate: float) -> NDArray[np.float64]:
    """Each lane moved up to `rate` m towards the staleness-weighted centroid of the heights nearer to it than to
    any other lane (one Lloyd step on the coarse map's rows), kept 10 m inside the area."""
    h = scn.area.height_m
    rows = coarse_phi.sum(axis=0)  # (ny,) staleness per row of coarse cells
    yc = (np.arange(rows.size) + 0.5) * h / rows.size
    nearest = np.argmin(np.abs(yc[:, None] - ys[None, :]), axis=1)
    out = ys.copy()
    for i in range(ys.size):
        mass = rows[nearest == i]
        if mass.sum() > 0:
            target = float(mass @ yc[nearest == i] / mass.sum())
            out[i] += np.clip(target - ys[i], -rate, rate)
    return np.clip(out, 10.0, h - 10.0)


def deciles(u: NDArray[np.float64]) -> str:
    return " ".join(f"{x:.0f}" for x in u[: u.size - u.size % 10].reshape(10, -1).mean(axis=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=9)
    ap.add_argument("--seeds", default="200-202", help="first-last or a list (default: the lab's dev seeds)")
    ap.add_argument("--slots", type=int, default=10000)
    ap.add_argument("--lanes", type=int, default=4,
                    help="an even number: the lanes pair into racetracks, and a serpentine ends where it began")
    ap.add_argument("--lane-inset", type=float, default=40.0)
    ap.add_argument("--turn-inset", type=float, default=15.0)
    ap.add_argument("--phase-step", type=float, default=7.0, help="m per path step (at most the UAVs' step_m)")
    ap.add_argument("--layout", choices=("racetracks", "serpentine"), default="racetracks")
    ap.add_argument("--lateral", type=float, default=30.0)
    ap.add_argument("--tolerance", type=float, default=4.0)
    ap.add_argument("--leash", type=float, default=0.0, metavar="M",
                    help="instead of --lateral/--tolerance: the prior's best move, less 1 per step_m beyond M m of "
                         "the phase point")
    ap.add_argument("--adapt", type=float, default=0.0, metavar="M",
                    help="each path step, move every lane up to M m towards the staleness centroid of its band")
    ap.add_argument("--shifts", type=lambda v: [float(x) for x in v.split(",")], default=[0.0], metavar="DY,...",
                    help="lane offsets in m (up) the layout cycles through, one per --shift-every slots")
    ap.add_argument("--shift-every", type=int, default=0, metavar="SLOTS", help="0: the first layout throughout")
    ap.add_argument("--free", type=int, default=0, metavar="N", help="UAVs that fly the prior instead of patrolling")
    ap.add_argument("--alternate", type=lambda v: tuple(int(x) for x in v.split(",")), default=None,
                    metavar="P,Q", help="patrol P slots, then fly the prior Q slots, and so on")
    ap.add_argument("--patrol-only", action="store_true", help="do not fly the prior too")
    ap.add_argument("--revisits", action="store_true",
                    help="also print how regularly sensors are revisited, and the fleet's sweep bound")
    ap.add_argument("--bands", type=float, default=0.0, metavar="M",
                    help="also print the covered share of the sensors in each band of y, M m deep (0: no)")
    args = ap.parse_args()
    if args.lanes < 2 or args.lanes % 2:
        ap.error(f"--lanes {args.lanes}: give an even number of at least 2 (lanes pair into racetracks, and a "
                 "serpentine must end on the side it began)")
    if args.revisits:
        print(sweep_bound(Scenario().with_(fleet={"count": args.uavs})))
    for seed in parse_ints(args.seeds, "--seeds"):
        scn = Scenario().with_(fleet={"count": args.uavs}, seed=seed)
        for name, how in ((("prior", None),) * (not args.patrol_only) + (("patrol", args),)):
            t0 = time.process_time()
            u, duty = fly(scn, args.slots, how)
            print(f"K={args.uavs} seed {seed} {name:6s}: mean urgency {u.mean():7.2f}  deciles {deciles(u)}"
                  f"  ({time.process_time() - t0:.0f} CPU-s)", flush=True)
            if args.revisits:
                print(f"  {duty.revisits()}")
            if args.bands > 0:
                print(f"  covered share by {args.bands:g} m band of y, from y = 0: {duty.by_band(args.bands)}")


if __name__ == "__main__":
    main()
