"""Real-time load benchmark (issue 8): `uavmec up --realtime` with K agents on this machine
(uavmec.loadtest). Prints deadline misses, collection -> allocation-applied latency percentiles and
every process's memory; no assertions (the bounds are the opt-in soak test's).

Run: python bench/bench_realtime.py --uavs 32 --slots 600 [--speed 1] [--policy dqn]
     (a 30-minute soak: --slots 3600 --speed 1, at tau = 0.5 s).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from uavmec.loadtest import measure


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uavs", type=int, default=32)
    ap.add_argument("--slots", type=int, default=600)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--policy", default="dqn")
    ap.add_argument("--sample-s", type=float, default=5.0, help="memory sampling period")
    ap.add_argument("--weights-every", type=int, default=1, help="path steps between weight broadcasts")
    args = ap.parse_args()
    fig = measure(args.uavs, args.slots, Path(tempfile.mkdtemp(prefix="bench-rt-")), speed=args.speed,
                  policy=args.policy, sample_s=args.sample_s, up_args=("--weights-every", str(args.weights_every)))
    if fig.returncode != 0:
        print(fig.stderr[-3000:], file=sys.stderr)
        return 1
    print("\n".join(fig.lines()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
