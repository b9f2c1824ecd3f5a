"""What online learning does to the shipped learned planner (issue 12; docs/planner-notes.md).

For each fleet size and seed, on the path layer (whose urgency equals the whole engine's), the engine's own
`CoveragePlanner` flies the shipped model
  - as shipped: greedily, no learning (the default of `uavmec sim` and `up`);
  - learning online (`--learn`): one gradient step per path step from the first full minibatch, acting on
    the newest weights, exploring with probability eps_end (2 %);
and with `--split` the two parts of that: learning without exploring, and exploring without learning.
It prints each variant's mean urgency (per seed) and its paired difference from "as shipped" (mean and
95 % t-interval over the seeds). No assertions: it prints the figures.

Run: python bench/bench_planner_online.py [--uavs 6,9] [--seeds 0-4] [--slots 10000] [--split]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from numpy.typing import NDArray

from core.config import Scenario
from uavmec.engine import CoveragePlanner
from uavmec.options import RunOptions
from uavmec.train import PathWorld, ci95, parse_ints

VARIANTS = {"as shipped": (False, None), "learning online (--learn)": (True, None)}
SPLIT = {"learning, no exploring": (True, 0.0), "exploring 2 %, no learning": (True, "frozen")}


def flight(k: int, seed: int, slots: int, learn: bool, tweak: float | str | None) -> NDArray[np.float64]:
    """Urgency per slot; tweak 0.0: no exploration while learning; "frozen": explore but take no gradient step."""
    scn = Scenario().with_(fleet={"count": k}, seed=seed)
    planner = CoveragePlanner(scn, RunOptions(slots=slots, policy="learned", learn=learn, progress=False))
    if planner.learner is not None and tweak == 0.0:
        planner.learner.cfg = dataclasses.replace(planner.learner.cfg, eps_end=0.0)
    elif planner.learner is not None and tweak == "frozen":
        planner.learner.train_step = lambda: None  # type: ignore[method-assign]
    world = PathWorld(scn)
    while len(world.urgency) < slots:
        choice = planner.decide(world.static, world.state, world.square(), world.agents)
        phi_start = world.state.sensors.staleness
        world.fly(choice.actions)
        planner.flown(world.static, phi_start, world.state, scn.fleet.slots_per_step)
    return np.asarray(world.urgency[:slots])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uavs", default="6,9")
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--slots", type=int, default=10_000)
    ap.add_argument("--split", action="store_true", help="also learning without exploring, exploring without learning")
    args = ap.parse_args()
    seeds = parse_ints(args.seeds, "--seeds")
    variants = {**VARIANTS, **(SPLIT if args.split else {})}
    for k in parse_ints(args.uavs, "--uavs"):
        base: list[float] = []
        for name, (learn, tweak) in variants.items():
            t0 = time.perf_counter()
            u = [float(flight(k, s, args.slots, learn, tweak).mean()) for s in seeds]
            line = (f"K={k} {name}: mean urgency {np.mean(u):.2f} (per seed {', '.join(f'{x:.2f}' for x in u)}; "
                    f"{time.perf_counter() - t0:.0f} s)")
            if base:
                d, h = ci95([a - b for a, b in zip(u, base, strict=True)])
                line += f"; vs as shipped {d:+.2f} ± {h:.2f} ({100 * (np.mean(u) / np.mean(base) - 1):+.1f} %)"
            else:
                base = u
            print(line, flush=True)


if __name__ == "__main__":
    main()
