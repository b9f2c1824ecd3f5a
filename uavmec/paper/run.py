"""`uavmec paper`: run the chosen figures' jobs, then write figures, raw results, claims and REPORT.md."""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from uavmec.paper import claims as cl
from uavmec.paper import experiments as ex
from uavmec.paper import figures, report, summary


def _write_csv(path: Path, columns: dict[str, np.ndarray], stride: int) -> None:
    names = list(columns)
    data = np.column_stack([columns[n] for n in names])[::stride]
    slots = np.arange(data.shape[0]) * stride
    np.savetxt(path, np.column_stack([slots, data]), fmt=["%d"] + ["%.6g"] * len(names), delimiter=",",
               header=",".join(["slot", *names]), comments="")


def write_raw(out: Path, res: ex.Results, summ: dict[str, Any], stride: int) -> None:
    (out / "results.json").write_text(json.dumps(summ, indent=1) + "\n")
    cov = {k: p.urgency for k, p in res.paths.items() if not k.startswith("gamma_")}
    if cov:
        _write_csv(out / "coverage.csv", cov, 1)
    bufs = {k: r.result.mean_queue_bits for k, r in res.replays.items()}
    if bufs:
        _write_csv(out / "buffer.csv", bufs, stride)


def pictures(out: Path, figs: tuple[str, ...], res: ex.Results, summ: dict[str, Any]) -> list[str]:
    names: list[str] = []
    if "coverage" in figs:
        names.append(figures.coverage(out, res))
    if "alpha" in figs:
        names.append(figures.alpha(out, res))
    if "gamma" in figs:
        names.append(figures.gamma(out, summ))
    if "buffer" in figs:
        names += figures.buffer(out, res)
    if "power" in figs:
        names.append(figures.power(out, summ))
    return names


def run_paper(which: str, out: Path, *, quick: bool = False, workers: int | None = None,
              gamma_runs: int | None = None, progress: bool = True) -> list[dict[str, Any]]:
    """Run figure `which` (or 'all') and write everything under `out`; returns the claims."""
    t0 = time.perf_counter()
    figs = ex.FIGURES if which == "all" else (which,)
    plan = ex.Plan.make(quick, gamma_runs)
    n = workers or os.cpu_count() or 1
    paths, replays = ex.path_jobs(figs, plan), ex.replay_jobs(figs)
    res = ex.run_all(paths, replays, n, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    summ = summary.summarize(res, figs, plan)
    claims = cl.decide(summ)
    stride = 1 if quick else 10
    write_raw(out, res, summ, stride)
    (out / "claims.json").write_text(json.dumps(claims, indent=1) + "\n")
    names = pictures(out, figs, res, summ)
    cpu_s = sum(p.wall_s for p in res.paths.values()) + sum(r.wall_s for r in res.replays.values())
    meta = {"command": "uavmec " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["paper"] else f"paper {which}",
            "wall_s": time.perf_counter() - t0, "workers": n, "cpus": os.cpu_count(),
            "jobs": len(paths) + len(replays), "cpu_s": cpu_s, "stride": stride}
    (out / "REPORT.md").write_text(report.write(summ, claims, names, meta))
    return claims


def rerender(out: Path, meta: dict[str, Any]) -> list[dict[str, Any]]:
    """Decide the claims again and rewrite claims.json and REPORT.md from `out/results.json` alone
    (after a change to the claim tests or the report text; the runs and figures stay as they are)."""
    summ = json.loads((out / "results.json").read_text())
    claims = cl.decide(summ)
    (out / "claims.json").write_text(json.dumps(claims, indent=1) + "\n")
    order = ("fig4a_coverage", "fig4b_alpha", "fig5_gamma", "fig6_buffer", "fig6_sensitivity", "fig7_power")
    names = [f"{n}.png" for n in order if (out / f"{n}.png").exists()]
    (out / "REPORT.md").write_text(report.write(summ, claims, names, meta))
    return claims
