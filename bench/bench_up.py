"""Lock-step `uavmec up` throughput and start-up (issue 16): K agents, DQN learning, on this machine.

Prints the seconds from `up` starting to its first slot (the launcher's own console line: imports,
spawning, every service's imports and joining), the lock-step slots/s of the run (summary.json) and
the CPU seconds all processes spent (up and every service: user + sys of the reaped children), per
slot. No assertions (targets: first slot <= 5 s, >= 50 slots/s at K = 9). On a shared machine the
wall figures swing with the load; the CPU figures do not, so the load average is printed too.

Run: python bench/bench_up.py [--uavs 9] [--slots 300] [--policy dqn] [--repeats 1]
     UAVMEC_PROFILE=DIR python bench/bench_up.py ...  (a cProfile of every process in DIR)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from uavmec.launcher import uavmec_command


def cpu_of_children() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def one_run(uavs: int, slots: int, policy: str, out: Path, extra: list[str]) -> dict[str, float]:
    cpu0, t0 = cpu_of_children(), time.monotonic()
    res = subprocess.run([*uavmec_command(), "up", "--uavs", str(uavs), "--slots", str(slots), "--policy", policy,
                          "--out", str(out), "--quiet", "--no-pictures", *extra], capture_output=True, text=True)
    wall, cpu = time.monotonic() - t0, cpu_of_children() - cpu0
    if res.returncode != 0:
        sys.exit(f"up failed ({res.returncode}): {res.stderr[-2000:]}")
    first = re.search(r"first slot ([0-9.]+) s after up started", res.stdout)
    summary = json.loads((out / "summary.json").read_text())
    return {"first_slot_s": float(first.group(1)) if first else float("nan"), "slots_per_s": summary["slots_per_s"],
            "run_wall_s": summary["wall_s"], "total_wall_s": wall, "cpu_s": cpu, "cpu_ms_per_slot": 1e3 * cpu / slots}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uavs", type=int, default=9)
    ap.add_argument("--slots", type=int, default=300)
    ap.add_argument("--policy", default="dqn")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("up_args", nargs="*", help="more `up` arguments (after --)")
    args = ap.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for i in range(args.repeats):
        fig = one_run(args.uavs, args.slots, args.policy, Path(tempfile.mkdtemp(prefix="bench-up-")), args.up_args)
        print(f"run {i}: K={args.uavs} {args.policy} {args.slots} slots lock-step: first slot "
              f"{fig['first_slot_s']:.1f} s after start; {fig['slots_per_s']:.1f} slots/s "
              f"({fig['run_wall_s']:.1f} s run, "
              f"{fig['total_wall_s']:.1f} s in all); CPU of all processes {fig['cpu_s']:.1f} s = "
              f"{fig['cpu_ms_per_slot']:.1f} ms per slot")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
