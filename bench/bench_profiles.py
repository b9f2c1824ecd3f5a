"""Speed of `uavmec sim` under the two scenario profiles (issue 18): slots/s, random policy.

Run: OMP_NUM_THREADS=1 python bench/bench_profiles.py [--slots 1000] [--repeats 9] [--uavs 6,9]

Compares, on the same seed and back to back (the order alternating), the paper profile, the authors'
and the authors' with jumping UAVs (which isolates the gliding model: coverage recomputed every slot
instead of once per path step). This machine's speed drifts by 20-30 % within a minute (a shared VM),
so unpaired medians of a few runs swing by as much as the effect; the ratio of two runs made seconds
apart on the same seed is far steadier. Prints each ratio's median and quartiles over the repeats
(CPU time, process_time) and the load average. Target (issue 18): gliding/jumping >= 0.80.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from cloud.network import configure_torch
from core.profiles import profile_scenario
from uavmec.engine import RunOptions, run

VARIANTS = {
    "paper": ("paper", {}),
    "authors": ("authors", {}),
    "authors, jumping": ("authors", {"motion": "jump"}),  # the same but for the gliding model
}


def cpu_s(variant: str, uavs: int, slots: int, seed: int) -> float:
    """CPU seconds of one `sim` run (on a shared machine far steadier than wall time)."""
    profile, fleet = VARIANTS[variant]
    scn = profile_scenario(profile).with_(fleet={**fleet, "count": uavs}, seed=seed)
    t0 = time.process_time()
    run(scn, RunOptions(slots=slots, policy="random", progress=False))
    return time.process_time() - t0


def spread(x: list[float]) -> str:
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    return f"{med:.3f} [{q1:.3f}, {q3:.3f}]"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--slots", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--uavs", default="6,9")
    args = ap.parse_args()
    configure_torch(1)
    for k in (int(x) for x in args.uavs.split(",")):
        cpu_s("authors", k, 20, 0)  # warm caches and imports
        rate: dict[str, list[float]] = {v: [] for v in VARIANTS}
        glide: list[float] = []
        authors: list[float] = []
        for r in range(args.repeats):
            t = {v: cpu_s(v, k, args.slots, r) for v in (VARIANTS if r % 2 == 0 else reversed(VARIANTS))}
            for v, s in t.items():
                rate[v].append(args.slots / s)
            glide.append(t["authors, jumping"] / t["authors"])
            authors.append(t["paper"] / t["authors"])
        print(f"K={k}: " + ", ".join(f"{v} {np.median(x):.0f}" for v, x in rate.items()) + " slots per CPU second; "
              f"paired ratios, median [quartiles] of {args.repeats}: gliding/jumping {spread(glide)}, authors/paper "
              f"{spread(authors)} (load average {os.getloadavg()[0]:.1f}, {time.strftime('%H:%M:%S')})", flush=True)


if __name__ == "__main__":
    main()
