"""`uavmec paper {coverage,alpha,gamma,buffer,power,all} --out DIR`, `uavmec paper rerender DIR` and
`uavmec paper compare NEW OLD`."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any


def add_parser(sub: Any) -> None:
    pap = sub.add_parser("paper", help="the paper's figures (Figs. 4-7), claims C1-C19 and REPORT.md",
                         description="Run the paper's figures as jobs kept in a resumable store (DIR/jobs), decide "
                         "claims C1-C19 (holds / fails / undecided) and write figures and REPORT.md. Rerun the same "
                         "command to resume; `uavmec paper rerender DIR` rebuilds everything from the store; "
                         "`uavmec paper compare NEW OLD` says whether two runs' results are the same, job by job.")
    pap.add_argument("figure", choices=("coverage", "alpha", "gamma", "buffer", "power", "all", "rerender", "compare"))
    pap.add_argument("dir", type=Path, nargs="?", help="rerender: the output directory of an earlier run; compare: NEW")
    pap.add_argument("other", type=Path, nargs="?", help="compare: OLD, the run to compare NEW with")
    pap.add_argument("--out", type=Path, help="output directory (and its job store, DIR/jobs)")
    pap.add_argument("--quick", action="store_true",
                     help="smoke test: reduced horizons, seeds and runs (same code paths); its verdicts mean nothing")
    pap.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    pap.add_argument("--gamma-runs", type=int, help="Fig. 5 Monte Carlo runs per point (default 12; quick 2)")
    pap.add_argument("--seeds", type=int, help="seeds of every Fig. 4, 6, 7 curve (default 5; quick 2)")
    pap.add_argument("--executor", choices=("local", "ray"), default="local",
                     help="local: a process pool here; ray: Ray tasks (pip install -e '.[ray]')")
    pap.add_argument("--address", metavar="HOST:PORT",
                     help="--executor ray: the head of a running Ray cluster (default: start Ray here)")
    pap.add_argument("--profile", metavar="NAME",
                     help="scenario profile of every job: paper (the default) or authors (their simulator's world: "
                          "gliding UAVs, per-second regional rates; each figure keeps its own K, V, sight and "
                          "discount; docs/MODEL.md §2.4). Keep each profile's run in its own --out DIR")
    pap.add_argument("--compare", type=Path, metavar="DIR2",
                     help="the output directory of the other profile's run: REPORT.md shows both profiles' claims "
                          "side by side (e.g. `uavmec paper rerender docs/paper --compare docs/paper-authors`)")
    pap.add_argument("--quiet", action="store_true", help="no progress bar")
    pap.set_defaults(func=cmd_paper)


def _rerender(args: argparse.Namespace, out: Path) -> list[dict[str, Any]] | str:
    """The claims re-rendered from `out`, or the one line that says why not."""
    from uavmec.paper.run import rerender, rerender_results

    if args.profile is not None:
        return "the run's profile is in its store; --profile is for running jobs"
    if (out / "jobs" / "run.json").exists():
        return rerender(out, compare=args.compare)
    if args.compare is not None:
        return f"--compare needs a run with a job store ({out}/jobs/run.json)"
    if (out / "results.json").exists():
        return rerender_results(out)
    return f"{out} has neither a job store (jobs/run.json) nor results.json"


def _compare(args: argparse.Namespace) -> int:
    """Exit 0 when every job both runs hold is the same to the bit, 1 when one differs, 2 on bad input."""
    from uavmec.paper.compare import StoreError, compare, lines

    if args.dir is None or args.other is None:
        print("uavmec paper compare: give two output directories, NEW OLD", file=sys.stderr)
        return 2
    try:
        c = compare(args.dir, args.other)
    except StoreError as e:
        print(f"uavmec paper compare: {e}", file=sys.stderr)
        return 2
    print("\n".join(lines(c, args.dir, args.other)))
    return 1 if c.differ else 0


def cmd_paper(args: argparse.Namespace) -> int:
    from core.profiles import PROFILES
    from uavmec.paper import report
    from uavmec.paper.executors import ExecutorError
    from uavmec.paper.run import MissingJobs, OtherProfile, run_paper

    if args.figure == "compare":
        return _compare(args)
    t0 = time.perf_counter()
    if args.profile is not None and args.profile not in PROFILES:
        print(f"uavmec paper: --profile: unknown profile {args.profile!r} (known: {', '.join(PROFILES)})",
              file=sys.stderr)
        return 2
    try:
        if args.figure == "rerender":
            out = args.dir or args.out
            if out is None:
                print("uavmec paper rerender: give the run's directory", file=sys.stderr)
                return 2
            got = _rerender(args, out)
            if isinstance(got, str):
                print(f"uavmec paper rerender: {got}", file=sys.stderr)
                return 2
            claims = got
        else:
            if args.out is None:
                print("uavmec paper: --out DIR is required", file=sys.stderr)
                return 2
            for name in ("workers", "gamma_runs", "seeds"):
                v = getattr(args, name)
                if v is not None and v < 1:
                    print(f"uavmec paper: --{name.replace('_', '-')} must be >= 1, got {v}", file=sys.stderr)
                    return 2
            out = args.out
            claims = run_paper(args.figure, out, quick=args.quick, workers=args.workers, gamma_runs=args.gamma_runs,
                               seeds=args.seeds, progress=not args.quiet, executor=args.executor,
                               address=args.address, profile=args.profile or PROFILES[0], compare=args.compare)
    except (ExecutorError, MissingJobs, OtherProfile, report.BadCompare) as e:
        print(f"uavmec paper: {e}", file=sys.stderr)
        return 2
    undecided = [c["id"] for c in claims if c["verdict"] == "undecided"]
    fails = [c["id"] for c in claims if c["verdict"] == "fails"]
    print(f"{report.counts_line(claims)} (fail: {', '.join(fails) or 'none'}; undecided: "
          f"{', '.join(undecided) or 'none'}) in {time.perf_counter() - t0:.0f} s -> {out}/REPORT.md")
    if getattr(args, "quick", False) and args.figure != "rerender":
        print("(--quick: a smoke test; these verdicts mean nothing)")
    return 0
