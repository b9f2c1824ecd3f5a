"""Does the learned planner's correction matter? (issue 12; docs/planner-notes.md)

For K UAVs, dev seeds and a run length, on the path layer, greedily:
  - how often the shipped model's correction changes the prior's choice, and the prior's top-2 score gaps;
  - the mean urgency of the prior alone, of the shipped model, and of the prior with uniform random noise
    of the correction's amplitude on every score (random tie-breaking).
No assertions: it prints the figures.

Run: python bench/bench_planner_ties.py [--uavs 9] [--seeds 200,201,202] [--slots 3000]
"""

from __future__ import annotations

import argparse

import numpy as np

from core.config import Scenario
from core.coverage import CORRECTION_BOUND, PRIOR_WEIGHTS, ScoringNet
from uavmec.planner_model import DEFAULT_MODEL, load_planner
from uavmec.train import PathWorld, parse_ints


def flight(k: int, seed: int, slots: int, net: ScoringNet, noise: float) -> dict[str, float]:
    """One run flying `net` (plus uniform noise of amplitude `noise` on every score)."""
    world = PathWorld(Scenario().with_(fleet={"count": k}, seed=seed))
    rng = np.random.default_rng(1234 + seed)
    changed = decisions = 0
    gaps: list[float] = []
    while len(world.urgency) < slots:
        sc = world.scored(net)
        prior = np.asarray(sc.features, dtype=np.float64) @ PRIOR_WEIGHTS
        acts = np.argmax(sc.scores + noise * rng.uniform(-1.0, 1.0, sc.scores.shape), axis=1)
        changed += int((acts != np.argmax(prior, axis=1)).sum())
        decisions += k
        top2 = np.sort(prior, axis=1)[:, -2:]
        gaps.extend(top2[:, 1] - top2[:, 0])
        world.fly(acts)
    return {"urgency": float(np.mean(world.urgency[:slots])), "changed": changed / decisions,
            "gap_median": float(np.median(gaps))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uavs", type=int, default=9)
    ap.add_argument("--seeds", default="200,201,202")
    ap.add_argument("--slots", type=int, default=3000)
    args = ap.parse_args()
    shipped = load_planner(DEFAULT_MODEL)[0]
    variants = {"prior alone": (ScoringNet.zeros(), 0.0), "shipped correction": (shipped, 0.0),
                f"prior + noise +-{CORRECTION_BOUND}": (ScoringNet.zeros(), CORRECTION_BOUND)}
    for name, (net, noise) in variants.items():
        runs = [flight(args.uavs, s, args.slots, net, noise) for s in parse_ints(args.seeds)]
        u = [r["urgency"] for r in runs]
        print(f"K={args.uavs} {name}: mean urgency {np.mean(u):.1f} (per seed {', '.join(f'{x:.1f}' for x in u)}); "
              f"changes the prior's choice in {100 * np.mean([r['changed'] for r in runs]):.1f} % of decisions; "
              f"prior's top-2 gap median {np.median([r['gap_median'] for r in runs]):.3f}")


if __name__ == "__main__":
    main()
