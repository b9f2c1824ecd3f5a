"""Is there room in where the UAVs go, over hundreds of slots? A region-level oracle against the prior (issue 12)

`bench_planner_oracle.py` chooses among 8 m moves; this one chooses where to go. Every `--every` path steps,
UAV by UAV (those before it on their new plans, those after it on their old ones), it tries `--candidates` + 1
plans on exact copies of the world (same random streams): fly the prior, or fly to one of the stalest hotspots
(coarse-map cells ranked by the staleness within 60 m, at least `--apart` m apart). On the way a UAV takes, of
the moves that close at least 70 % of a step on its target, the one the prior scores best; within 20 m the plan
ends and the prior takes over. Each trial flies `--horizon` path steps; the plan with the lowest summed urgency
is kept. `--control` keeps the rollouts and drops the regions: its candidates are random 8 m moves of one UAV for
one path step, then the prior: what the rollouts gain with no plan at all. `--fresh` gives every trial its own
noise (arrivals, fading, ties), so that the trials are a model's predictions, not the future itself. With a long
enough horizon this is the rollout algorithm (one step of policy improvement over the prior); with a short one it
harvests now at the later slots' cost. Path layer, no exploration. It flies the prior
on the same seed too and prints both running means. No assertions. Costs about (candidates + 1) x K x horizon path
steps per re-plan: at K = 9, 2 candidates, horizon 100, every 20: about 1300 CPU-s for 3000 slots.

With several `--seeds` it prints the mean change against the prior with its 95 % t-interval; `--workers` flies
that many seeds at once (one core each), and `--out` keeps one JSON per seed, so that a sweep longer than a
session resumes where it stopped.

Run: OMP_NUM_THREADS=1 python bench/bench_planner_region_oracle.py [--uavs 9] [--seeds 200] [--slots 3000]
     [--every 20] [--horizon 100] [--candidates 2] [--control] [--fresh] [--workers 1] [--out DIR]
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from bench_planner_oracle import PRIOR, clone
from numpy.typing import NDArray

from core.config import Scenario
from core.kinematics import action_vectors
from uavmec.train import PathWorld, ci95, parse_ints

Plan = NDArray[np.float64] | None
"""A UAV's target (x, y) in m, or None: fly the prior."""


@functools.cache
def _cells(shape: tuple[int, ...], width_m: float, height_m: float) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The coarse cells' centres (n, 2) and which lie within 60 m of which (n, n): fixed for an area."""
    xs = (np.arange(shape[0]) + 0.5) * width_m / shape[0]
    ys = (np.arange(shape[1]) + 0.5) * height_m / shape[1]
    pts = np.stack([g.ravel() for g in np.meshgrid(xs, ys, indexing="ij")], axis=1)
    return pts, np.linalg.norm(pts[:, None] - pts[None], axis=2) <= 60.0


def hotspots(world: PathWorld, n: int, apart_m: float) -> list[NDArray[np.float64]]:
    """The n coarse cells with the most staleness within 60 m, at least `apart_m` apart (greedy suppression)."""
    c = world.coarse()
    pts, near = _cells(c.shape, world.scn.area.width_m, world.scn.area.height_m)
    value = near @ c.ravel()
    out: list[NDArray[np.float64]] = []
    for i in np.argsort(-value):
        if all(np.linalg.norm(pts[i] - p) >= apart_m for p in out):
            out.append(pts[i])
            if len(out) == n:
                break
    return out


def planned_actions(world: PathWorld, plans: list[Plan]) -> NDArray[np.int64]:
    """The prior's choices, except for UAVs on the way to a target; plans reached are set to None."""
    scored = world.scored(PRIOR)
    acts = scored.actions.copy()
    moves = action_vectors(world.scn.fleet.step_m)
    for u, target in enumerate(plans):
        if target is None:
            continue
        here = world.state.uav_xy[u]
        if np.linalg.norm(target - here) <= 20.0:
            plans[u] = None
            continue
        gain = np.linalg.norm(target - here) - np.linalg.norm(target - (here + moves), axis=1)
        ok = gain >= 0.7 * world.scn.fleet.step_m
        acts[u] = int(np.argmax(np.where(ok, scored.scores[u], -np.inf))) if ok.any() else int(np.argmax(gain))
    return acts


def summed_urgency(world: PathWorld, plans: list[Plan], steps: int, first: NDArray[np.int64] | None = None,
                   fresh: Iterator[int] | None = None) -> float:
    """Summed urgency of `steps` path steps on `plans`, the first step flying `first` instead where given. With
    `fresh` (a counter) the trial draws its own arrivals, fading and ties: a model that does not know the noise
    to come, not even the same noise for the plans it compares."""
    trial, plans = clone(world), list(plans)
    if fresh is not None:
        g = np.random.default_rng([world.scn.seed, 7919, next(fresh)])
        trial.streams = trial.streams._replace(
            **{name: np.random.default_rng(g.integers(2**63)) for name in ("arrivals", "fading", "ties")})
    n0 = len(trial.urgency)
    for i in range(steps):
        trial.fly(first if i == 0 and first is not None else planned_actions(trial, plans))
    return float(np.sum(trial.urgency[n0:]))


def perturbed(world: PathWorld, args: argparse.Namespace, rng: np.random.Generator,
              fresh: Iterator[int] | None) -> NDArray[np.int64]:
    """The control: UAV by UAV, the prior's move or one of `candidates` random other 8 m moves, whichever the
    same rollouts find best (then all on the prior)."""
    acts = planned_actions(world, [None] * world.scn.fleet.count)
    for u in range(acts.size):
        options = [acts[u], *((acts[u] + rng.choice(np.arange(1, 9), args.candidates, replace=False)) % 9)]
        values = []
        for o in options:
            trial = acts.copy()
            trial[u] = o
            values.append(summed_urgency(world, [None] * acts.size, args.horizon, trial, fresh))
        acts[u] = options[int(np.argmin(values))]
    return acts


def flight(scn: Scenario, slots: int, args: argparse.Namespace | None) -> NDArray[np.float64]:
    """Urgency per slot of the prior (args None), of the oracle or of the control."""
    world = PathWorld(scn)
    plans: list[Plan] = [None] * scn.fleet.count
    rng = np.random.default_rng(scn.seed)
    fresh = itertools.count(1) if args is not None and args.fresh else None
    step = 0
    while len(world.urgency) < slots:
        if args is None or step % args.every:
            acts = planned_actions(world, plans)
        elif args.control:
            acts = perturbed(world, args, rng, fresh)
        else:
            spots = hotspots(world, args.candidates, args.apart)
            for u in range(scn.fleet.count):
                values = [summed_urgency(world, [*plans[:u], c, *plans[u + 1:]], args.horizon, fresh=fresh)
                          for c in [None, *spots]]
                plans[u] = [None, *spots][int(np.argmin(values))]
            acts = planned_actions(world, plans)
        world.fly(acts)
        step += 1
    return np.array(world.urgency[:slots])


def running(u: NDArray[np.float64], every: int) -> str:
    mean = np.cumsum(u) / np.arange(1, u.size + 1)
    return " ".join(f"{s}:{mean[s - 1]:.1f}" for s in range(every, u.size + 1, every))


def name(args: argparse.Namespace) -> str:
    return "control" if args.control else "oracle"


def tag(args: argparse.Namespace) -> str:
    """What a result file's name says about the run (all but the seed)."""
    apart = "" if args.control else f"-a{args.apart:g}"
    return (f"k{args.uavs}-{args.slots}slots-{name(args)}{apart}-e{args.every}-h{args.horizon}-c{args.candidates}"
            f"{'-fresh' if args.fresh else ''}")


@dataclass
class SeedResult:
    seed: int
    prior: float
    """mean urgency"""
    oracle: float
    """mean urgency of the oracle, or of the control"""
    change_pct: float
    cpu_s: tuple[float, float]
    running: tuple[str, str]


def one_seed(args: argparse.Namespace, seed: int) -> SeedResult:
    """Fly the prior and the oracle (or control) on one seed."""
    scn = Scenario().with_(fleet={"count": args.uavs}, seed=seed)
    t0 = time.process_time()
    prior = flight(scn, args.slots, None)
    t1 = time.process_time()
    oracle = flight(scn, args.slots, args)
    t2 = time.process_time()
    every = max(100, args.slots // 600 * 100)
    return SeedResult(seed, float(prior.mean()), float(oracle.mean()), float(100 * (oracle.mean() / prior.mean() - 1)),
                      (round(t1 - t0, 1), round(t2 - t1, 1)), (running(prior, every), running(oracle, every)))


def report(args: argparse.Namespace, r: SeedResult) -> None:
    cpu, run = r.cpu_s, r.running
    print(f"K={args.uavs} seed {r.seed}, {args.slots} slots, path layer; re-plan every {args.every} path steps, "
          f"{args.candidates} {'random moves' if args.control else 'hotspots'}, horizon {args.horizon} path steps"
          f"{', fresh noise' if args.fresh else ''}", flush=True)
    print(f"prior  {r.prior:.2f} ({cpu[0]:.0f} CPU-s), running mean {run[0]}")
    print(f"{name(args)} {r.oracle:.2f} ({cpu[1]:.0f} CPU-s), running mean {run[1]}: {r.change_pct:+.1f} %",
          flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=9)
    ap.add_argument("--seeds", default="200", help="e.g. 200-204; default: a development seed, not an evaluation one")
    ap.add_argument("--slots", type=int, default=3000)
    ap.add_argument("--every", type=int, default=20, help="path steps between re-plans")
    ap.add_argument("--horizon", type=int, default=100, help="path steps each trial flies")
    ap.add_argument("--candidates", type=int, default=2, help="hotspots (or random moves) tried besides the prior")
    ap.add_argument("--apart", type=float, default=100.0, help="m between hotspots")
    ap.add_argument("--control", action="store_true",
                    help="candidates are random one-step moves, not hotspots: the rollouts with no plan")
    ap.add_argument("--fresh", action="store_true",
                    help="each trial draws its own noise (arrivals, fading, ties): what a model of the world gains")
    ap.add_argument("--workers", type=int, default=1, help="seeds flown at once, one process (and core) each")
    ap.add_argument("--out", type=Path, help="a folder for one JSON per seed; seeds found there are not flown again")
    args = ap.parse_args()
    seeds = parse_ints(args.seeds, "--seeds")
    done: dict[int, SeedResult] = {}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        for s in seeds:
            f = args.out / f"{tag(args)}-s{s}.json"
            if f.exists():
                d = json.loads(f.read_text())
                done[s] = SeedResult(**{**d, "cpu_s": tuple(d["cpu_s"]), "running": tuple(d["running"])})
                report(args, done[s])
    todo = [s for s in seeds if s not in done]
    with ProcessPoolExecutor(max_workers=max(1, min(args.workers, len(todo) or 1))) as pool:
        futures = [pool.submit(one_seed, args, s) for s in todo]
        for fut in as_completed(futures):
            r = fut.result()
            done[r.seed] = r
            report(args, r)
            if args.out is not None:
                (args.out / f"{tag(args)}-s{r.seed}.json").write_text(json.dumps(asdict(r), indent=1) + "\n")
    if len(seeds) > 1:
        m, h = ci95([done[s].change_pct for s in seeds])
        print(f"{len(seeds)} seeds: change against the prior {m:+.1f} +- {h:.1f} % (mean +- 95 % t-interval); "
              f"prior {np.mean([done[s].prior for s in seeds]):.2f}, "
              f"{name(args)} {np.mean([done[s].oracle for s in seeds]):.2f}")


if __name__ == "__main__":
    main()
