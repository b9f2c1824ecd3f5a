"""`uavmec sim`: run the engine and write the run's files."""

from __future__ import annotations

import argparse
import dataclasses
import os
from typing import Any

from cloud.network import configure_torch
from core.config import Scenario, save_scenario
from twin.world import urgency_grid
from uavmec.engine import RunResult, run
from uavmec.options import RunOptions, options_from_args
from uavmec.preflight import check_sim
from uavmec.runlog import run_identity, summarize, write_outputs


def run_meta(scn: Scenario, opts: RunOptions, result: RunResult) -> dict[str, Any]:
    """The run's identity in summary.json."""
    return {**run_identity(scn, opts.policy, opts.alloc, opts.learn),
            "train_steps": result.train_steps, "mean_loss": result.mean_loss}


def simulate(scn: Scenario, args: argparse.Namespace) -> dict[str, Any]:
    opts = dataclasses.replace(options_from_args(args), pipeline=not args.serial and len(os.sched_getaffinity(0)) > 1)
    check_sim(policy=opts.policy, load_model=opts.load_model, save_model=opts.save_model, out=args.out,
              slots=opts.slots, uavs=scn.fleet.count)
    configure_torch(1)
    result = run(scn, opts)
    summary = summarize(result.log, result.books, run_meta(scn, opts, result), result.wall_s)
    write_outputs(args.out, result.log, summary, urgency_grid(result.static, result.final),
                  (scn.area.width_m, scn.area.height_m), pictures=not args.no_pictures)
    save_scenario(scn, args.out / "scenario.toml")
    return summary
