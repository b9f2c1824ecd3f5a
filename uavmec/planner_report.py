"""docs/planner.md from full engine runs: every path policy at K = 6 and 9 over 5 seeds (`uavmec planner-report`).

Each run is one `uavmec.engine.run` (the whole model: sensors, coverage, allocation, queues) and leaves
one JSON file in the results folder, so an interrupted report resumes where it stopped; `--render`
rewrites the markdown from whatever results are there.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from core.config import Scenario
from uavmec.engine import RunOptions, run
from uavmec.planner_model import DEFAULT_MODEL, load_planner
from uavmec.train import RULES, ci95, fly, versus_best_rule

POLICY_ORDER = ("random", "greedy", "coordinated", "prior", "dqn", "learned")
RUN_ORDER = ("greedy", "coordinated", "prior", "learned", "random", "dqn")
"""the order runs are made in: the comparison that matters first, the paper's slow DQN last."""
LABEL = {"random": "random", "greedy": "greedy", "coordinated": "coordinated (sequential greedy + look-ahead)",
         "prior": "prior rule (the learned planner's hand-written prior, zero correction)",
         "dqn": "paper DQN (online, as the paper)", "learned": "learned (shipped model, greedy)"}


DESIGN = """## The planners

- **greedy**: each UAV moves to the neighbouring position whose coverage disc holds the most Phi, over
  the cells of its 252 m square that no other UAV covers now.
- **coordinated** (the coordinated baseline): sequential greedy with look-ahead. UAVs decide
  in turn; UAV k scores each action by its disc's free Phi 8, 24 and 48 m along the heading (weights 1,
  0.5, 0.25), where cells inside the discs UAVs < k chose for the next step, and the other UAVs' current
  discs, count as covered.
- **learned**: `core.coverage.ScoringNet`. Per action nine features (the three look-ahead disc values, a
  pull towards the stale data of the UAV's own region on a coarse 20 m map of the whole area at scales
  60 and 150 m, the disc's share inside the area and inside others' claims, a hover flag, how stale the
  surroundings are against the area). Both maps are read through a border weighting set by the fleet's
  coverage capacity (`core.coverage.regime`): where capacity is slack (K = 9) cells near the border count
  up to 2x (4x at a corner: one over the share of their coverage disc inside the area), because a border
  sensor can be covered from only half a disc of positions and starves otherwise; where it binds (K = 6)
  they count less (share ** 0.75), because a disc over the border covers fewer sensors; the pull weighs
  0.5 and 0.25. Others' next positions are predicted from their last move (no
  message beyond the positions agents already have); the coarse map is what the twin's UrgencyMap
  carries. Score = a fixed prior (the look-ahead weights plus the pull) + 0.3 tanh(MLP 9-64-64-1), one
  network shared by all UAVs, trained centrally (`cloud.coverage_learner`: replay, Adam, Huber loss,
  target network, dueling value head, 20-step returns of a difference reward: the staleness a UAV
  removed from sensors only it covers). 4.9 k parameters, a 20 KB model file.
- **prior** (a hand-written rule too): the learned planner with its correction at zero
  (`ScoringNet.zeros()`), i.e. the fixed prior alone. The learned planner has to beat it to show that
  anything was learned.
- **dqn**: the paper's (84 x 84 Mnih CNN, reward = bits collected), learning online as in the paper.

Where the gain comes from (lab, docs in the notes below): the pull term (global information) and the
border weighting give it; no learned correction has beaten its own prior yet (the shipped model's
correction is zero: `uavmec train`'s validation kept the untrained net).
"""


def result_path(results: Path, policy: str, k: int, seed: int, slots: int) -> Path:
    """One run's result file; the learned planner's name carries the shipped model's digest, so a new model
    is run again instead of being reported with an old model's figures."""
    if policy == "learned":
        policy = f"learned-{hashlib.sha256(DEFAULT_MODEL.read_bytes()).hexdigest()[:12]}"
    return results / f"{policy}-K{k}-seed{seed}-{slots}.json"


def one_run(base: Scenario, policy: str, k: int, seed: int, slots: int, path_only: bool = False) -> dict[str, Any]:
    """One run's figures; path_only (not for dqn; always for the prior): the path layer alone
    (`uavmec.train.fly`), whose urgency equals a full run's (path planning never reads queues or
    allocations), without queue and power."""
    if policy == "prior" or (path_only and policy != "dqn"):  # the prior has no model file: path layer only
        net = load_planner(DEFAULT_MODEL)[0] if policy == "learned" else None
        t0 = time.perf_counter()
        u = fly(base, k, seed, slots, policy, net)
        wall = time.perf_counter() - t0
        return {**_figures(policy, k, seed, slots, u, wall), "mean_queue_bits": float("nan"),
                "mean_power_w": float("nan"), "train_steps": 0, "path_only": True}
    scn = base.with_(fleet={"count": k}, seed=seed)
    opts = RunOptions(slots=slots, policy=policy, learn=policy == "dqn", progress=False)  # type: ignore[arg-type]
    r = run(scn, opts)
    return {**_figures(policy, k, seed, slots, r.log.urgency, r.wall_s),
            "mean_queue_bits": float(r.log.queue_bits.mean()), "mean_power_w": float(r.log.weighted_power_w.mean()),
            "train_steps": r.train_steps}


def _figures(policy: str, k: int, seed: int, slots: int, urgency: NDArray[np.float64], wall_s: float
             ) -> dict[str, Any]:
    """A run's urgency figures (both kinds of run)."""
    u = np.asarray(urgency, dtype=np.float64)
    return {"policy": policy, "uavs": k, "seed": seed, "slots": slots, "mean_urgency": float(u.mean()),
            "std_urgency": float(u.std()), "deciles": [float(d.mean()) for d in np.array_split(u, 10)],
            "wall_s": wall_s, "slots_per_s": slots / wall_s}


def collect(base: Scenario, results: Path, policies: tuple[str, ...], uavs: tuple[int, ...], seeds: tuple[int, ...],
            slots: int, log: Any = print, path_only: bool = False) -> None:
    """Run whatever is missing (cheap policies first, so a partial report has them)."""
    results.mkdir(parents=True, exist_ok=True)
    for policy in policies:
        for k in uavs:
            for seed in seeds:
                p = result_path(results, policy, k, seed, slots)
                if p.exists():
                    continue
                t0 = time.perf_counter()
                res = one_run(base, policy, k, seed, slots, path_only)
                p.write_text(json.dumps(res, indent=1) + "\n")
                log(f"{policy} K={k} seed {seed}: mean urgency {res['mean_urgency']:.1f} "
                    f"({time.perf_counter() - t0:.0f} s)")


def _fmt(m: float, h: float, digits: int = 1) -> str:
    if not np.isfinite(m):
        return "(path layer only)"
    return f"{m:.{digits}f} ± {h:.{digits}f}"


def render(results: Path, out: Path, uavs: tuple[int, ...], seeds: tuple[int, ...], slots: int,
           notes: str = "") -> str:
    """The markdown report from the results folder (missing runs are listed, not invented)."""
    _, meta = load_planner(DEFAULT_MODEL)
    lines = ["# Path planners compared", "",
             f"Generated by `uavmec planner-report`: SPEC defaults, sight 3, {slots} slots, seeds "
             f"{', '.join(map(str, seeds))} (the learned model was trained on other seeds: "
             f"`{meta.get('trained_by', '?')}`). Figures: mean over the seeds ± the half-width of a 95 % "
             "t-interval. Runs marked path layer only (`--path-only`) flew the path layer alone, whose urgency "
             "equals the full engine's bit for bit (tested: path planning never reads queues or allocations); "
             "they have no queue or power figures. slots/s is wall-clock on a shared machine.", "", DESIGN]
    rows: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for policy in POLICY_ORDER:
        for k in uavs:
            for seed in seeds:
                p = result_path(results, policy, k, seed, slots)
                if p.exists():
                    rows.setdefault((policy, k), []).append(json.loads(p.read_text()))
    for k in uavs:
        lines += [f"## K = {k}", "", "| policy | runs | mean urgency | std of urgency | mean queue (Mbit) | "
                  "mean power (W) | slots/s |", "|---|---|---|---|---|---|---|"]
        urgency: dict[str, tuple[float, float]] = {}  # each run policy's mean urgency (mean, CI half-width)
        for policy in POLICY_ORDER:
            got = rows.get((policy, k), [])
            if not got:
                lines.append(f"| {LABEL[policy]} | 0 | (not run) | | | | |")
                continue
            u = urgency[policy] = ci95([g["mean_urgency"] for g in got])
            s = ci95([g["std_urgency"] for g in got])
            q = ci95([g["mean_queue_bits"] / 1e6 for g in got])
            pw = ci95([g["mean_power_w"] for g in got])
            sps = float(np.mean([g["slots_per_s"] for g in got]))
            lines.append(f"| {LABEL[policy]} | {len(got)} | {_fmt(*u)} | {_fmt(*s)} | {_fmt(*q, 2)} | "
                         f"{_fmt(*pw, 2)} | {sps:.0f} |")
        rules = [p for p in RULES if p in urgency]
        if rules and "learned" in urgency:
            best = min(rules, key=lambda p: urgency[p][0])
            lines += ["", versus_best_rule(urgency["learned"], urgency[best], best)]
        lines += ["", f"Per-decile mean urgency at K = {k} (mean over seeds; deciles of {slots // 10} slots):", "",
                  "| policy | " + " | ".join(f"d{i + 1}" for i in range(10)) + " |", "|---|" + "---|" * 10]
        for policy in POLICY_ORDER:
            got = rows.get((policy, k), [])
            if got:
                d = np.mean([g["deciles"] for g in got], axis=0)
                lines.append(f"| {policy} | " + " | ".join(f"{v:.0f}" for v in d) + " |")
        lines.append("")
    if notes:
        lines += [notes, ""]
    text = "\n".join(lines)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return text


DEFAULT_NOTES = Path("docs/planner-notes.md")
"""Appended after the tables unless --notes names another file (the lab's findings)."""


def cmd_planner_report(base: Scenario, args: Any) -> int:
    from uavmec.preflight import PreflightError, check_file, check_output_dir
    from uavmec.train import parse_ints

    uavs, seeds = parse_ints(args.uavs, "--uavs"), parse_ints(args.seeds, "--seeds")
    asked = [p.strip() for p in args.policies.split(",") if p.strip()]
    policies = tuple(p for p in RUN_ORDER if p in asked)
    unknown = sorted(set(asked) - set(RUN_ORDER))
    problems = [f"--policies {args.policies!r}: {'unknown ' + ', '.join(unknown) if unknown else 'names none'} "
                f"(choose from {','.join(RUN_ORDER)})"] if unknown or not asked else []
    if args.notes != DEFAULT_NOTES:  # the default may be absent (no notes)
        problems += check_file("--notes", args.notes)
    problems += check_output_dir("--out", args.out)  # before hours of runs, not after
    wanted = [result_path(args.results, p, k, s, args.slots) for p in policies for k in uavs for s in seeds]
    missing = [p for p in wanted if not p.exists()]
    if args.render and wanted and len(missing) == len(wanted):  # rendering nothing would blank a report
        problems.append(f"--results {args.results}: none of the {len(wanted)} runs asked for is there "
                        f"(run without --render to compute them, or name the folder that holds them)")
    PreflightError.raise_if(problems)
    if not args.render:
        if missing:
            print(f"planner-report: {len(missing)} of {len(wanted)} runs to compute into {args.results} "
                  f"(each is saved as it ends; a rerun resumes)")
        collect(base, args.results, policies, uavs, seeds, args.slots, path_only=args.path_only)
    notes = args.notes.read_text() if args.notes.is_file() else ""
    render(args.results, args.out, uavs, seeds, args.slots, notes)
    print(f"-> {args.out}")
    return 0
