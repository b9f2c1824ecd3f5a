"""`uavmec paper`: run the chosen figures' jobs through the job store, then write figures, raw results,
claims and REPORT.md; `rerender` rebuilds all of that from the store alone."""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from uavmec.paper import claims as cl
from uavmec.paper import executors, figures, report, summary
from uavmec.paper import experiments as ex
from uavmec.paper import jobs as jb
from uavmec.paper.floatenv import cpu_model
from uavmec.paper.store import Store

SMOKE_LINE = ("paper --quick is a smoke test: reduced horizons, seeds and runs; it checks the code paths and its "
              "verdicts mean nothing about the paper")


class MissingJobs(RuntimeError):
    pass


class OtherProfile(RuntimeError):
    """The output directory holds another profile's run: one store, one profile (the manifest that
    `rerender` reads names one plan)."""


def _write_csv(path: Path, columns: dict[str, np.ndarray], stride: int) -> None:
    names = list(columns)
    data = np.column_stack([columns[n] for n in names])[::stride]
    slots = np.arange(data.shape[0]) * stride
    np.savetxt(path, np.column_stack([slots, data]), fmt=["%d"] + ["%.6g"] * len(names), delimiter=",",
               header=",".join(["slot", *names]), comments="")


def _seed_mean(series: dict[str, list[np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.mean(np.stack(v), axis=0) for k, v in series.items() if v}


def write_raw(out: Path, res: ex.Results, summ: dict[str, Any], stride: int) -> None:
    (out / "results.json").write_text(json.dumps(summ, indent=1) + "\n")
    cov: dict[str, list[np.ndarray]] = {}
    for k, p in res.paths.items():
        if not k.startswith("gamma_"):
            cov.setdefault(k.rsplit("_s", 1)[0], []).append(p.urgency)
    if cov:
        _write_csv(out / "coverage.csv", _seed_mean(cov), 1)
    bufs: dict[str, list[np.ndarray]] = {}
    for k, r in res.replays.items():
        trace, rest = k.split("/", 1)
        bufs.setdefault(f"{trace.rsplit('_s', 1)[0]}/{rest}", []).append(r.result.mean_queue_bits)
    if bufs:
        _write_csv(out / "buffer.csv", _seed_mean(bufs), stride)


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


def machine() -> str:
    return (f"{platform.node()}, {cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{platform.system()}")


RENDER_FILES = ("claims.py", "summary.py", "figures.py", "report.py", "run.py", "experiments.py")
OUTPUTS = ("results.json", "claims.json", "REPORT.md")


def render_hash() -> str:
    """Hash of the code that turns job results into claims, figures and the report."""
    here = Path(__file__).parent
    return jb.digest({f: (here / f).read_text() for f in RENDER_FILES})


def _stamp(store: Store, man: dict[str, Any], compare: Path | None = None) -> str:
    parts: dict[str, Any] = {"keys": store.keys, "render": render_hash(), "invocations": man.get("invocations", [])}
    if compare is not None:  # the other profile's claims are part of the report
        claims = compare / "claims.json"
        parts["compare"] = claims.read_text() if claims.exists() else None
    return jb.digest(parts)


def _write_all(out: Path, figs: tuple[str, ...], plan: ex.Plan, res: ex.Results, meta: dict[str, Any],
               store: Store, compare: Path | None = None) -> list[dict[str, Any]]:
    man = store.manifest()
    runs = man.get("invocations", [])
    summ = summary.summarize(res, figs, plan, runs)
    claims = cl.decide(summ)
    other = None if compare is None else report.other_run(compare, plan.profile)
    stride = 1 if plan.quick else 10
    write_raw(out, res, summ, stride)
    (out / "claims.json").write_text(json.dumps(claims, indent=1) + "\n")
    names = pictures(out, figs, res, summ)
    cpu_s = sum(p.cpu_s for p in res.paths.values()) + sum(r.cpu_s for r in res.replays.values())
    meta = meta | {"jobs": len(res.paths) + len(res.replays), "computed": res.computed, "cpu_s": cpu_s,
                   "stride": stride, "machine": "; ".join(dict.fromkeys(r["machine"] for r in runs)) or machine(),
                   "cpus": os.cpu_count(), "invocations": runs, "profile": plan.profile,
                   "float_envs": float_envs([*res.paths.values(), *res.replays.values()])}
    if other is not None:
        meta["compare"] = other
    (out / "REPORT.md").write_text(report.write(summ, claims, names, meta))
    (out / "render.json").write_text(json.dumps({"stamp": _stamp(store, man, compare)}) + "\n")
    return claims


def float_envs(outs: list[jb.Out]) -> list[tuple[dict[str, Any] | None, int]]:
    """The float environments of the results, each with its number of results, the most common first."""
    counts = Counter(json.dumps(o.float_env, sort_keys=True) for o in outs)
    return [(json.loads(e), n) for e, n in counts.most_common()]


def _up_to_date(out: Path, store: Store, compare: Path | None = None) -> bool:
    try:
        stamp = json.loads((out / "render.json").read_text())["stamp"]
    except (OSError, ValueError, KeyError):
        return False
    return stamp == _stamp(store, store.manifest(), compare) and all((out / f).exists() for f in OUTPUTS)


def _manifest(store: Store, figs: tuple[str, ...], plan: ex.Plan) -> dict[str, Any]:
    """This run's manifest: the earlier one while figures and plan are the same (its invocations kept)."""
    new = {"figures": list(figs), "plan": plan.as_dict()}
    try:
        old = store.manifest()
    except (OSError, ValueError):
        old = {}
    theirs = old.get("plan", {}).get("profile", jb.DEFAULT_PROFILE)
    if old.get("invocations") and theirs != plan.profile:
        raise OtherProfile(f"{store.dir.parent} holds a --profile {theirs} run; give --profile {plan.profile} "
                           f"its own --out DIR (e.g. {store.dir.parent}-{plan.profile})")
    return new | {"invocations": old.get("invocations", []) if {k: old.get(k) for k in new} == new else []}


def run_paper(which: str, out: Path, *, quick: bool = False, workers: int | None = None,
              gamma_runs: int | None = None, seeds: int | None = None, progress: bool = True,
              executor: str = "local", address: str | None = None, profile: str = jb.DEFAULT_PROFILE,
              compare: Path | None = None, say: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Run figure `which` (or 'all') with every job under scenario profile `profile` and write everything
    under `out`; returns the claims. `compare`: the output directory of the other profile's run, whose
    claims REPORT.md then shows beside these.

    Jobs the store in `out/jobs` already holds (same spec, scenario and code) are not run again; when
    nothing was left to run and the outputs are those of the same results and render code, they are
    kept as they are."""
    t0 = time.perf_counter()
    if compare is not None:
        report.other_run(compare, profile)  # a wrong directory fails now, not after the run
    if quick:
        say(SMOKE_LINE)
    figs = ex.FIGURES if which == "all" else (which,)
    plan = ex.Plan.make(quick, gamma_runs, seeds, profile)
    if profile != jb.DEFAULT_PROFILE:
        say(f"paper: every job under --profile {profile} (its world; the figures keep their K, V, sight and "
            "discount: docs/MODEL.md §2.4)")
    n = workers or os.cpu_count() or 1
    paths, replays = ex.path_jobs(figs, plan), ex.replay_jobs(figs, plan)
    out.mkdir(parents=True, exist_ok=True)
    store = Store(out, jb.code_hash(refresh=True), say)
    man = _manifest(store, figs, plan)
    store.write_manifest(man)
    made: list[executors.Executor] = []

    def make() -> executors.Executor:
        made.append(executors.make(executor, n, address))
        return made[0]

    try:
        res = ex.run_all(paths, replays, make, store, progress=progress, say=say)
    finally:
        for e in made:
            e.close()
    if res.computed:
        man["invocations"].append({"wall_s": time.perf_counter() - t0, "computed": res.computed,
                                   "executor": executor, "workers": made[0].workers, "machine": machine(),
                                   "code": store.code, "finished": time.strftime("%Y-%m-%d %H:%M:%S %Z")})
        store.write_manifest(man)
    elif _up_to_date(out, store, compare):
        say(f"outputs in {out} are up to date")
        claims: list[dict[str, Any]] = json.loads((out / "claims.json").read_text())
        return claims
    cmd = "uavmec " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["paper"] else f"paper {which}"
    meta = {"command": cmd, "wall_s": time.perf_counter() - t0, "workers": made[0].workers if made else 0,
            "executor": executor}
    return _write_all(out, figs, plan, res, meta, store, compare)


def rerender(out: Path, say: Callable[[str], None] = print, compare: Path | None = None) -> list[dict[str, Any]]:
    """Claims, figures, results.json and REPORT.md again from the job store in `out/jobs` alone (after a
    change to the claim tests, the figures or the report). Every job must be in the store, computed by
    the current code or, failing that, by the code of the run that last computed jobs there (said so)."""
    t0 = time.perf_counter()
    current = jb.code_hash(refresh=True)
    man = Store(out, current, say).manifest()
    figs = tuple(man["figures"])
    plan = ex.Plan(**man["plan"])
    if compare is not None:
        report.other_run(compare, plan.profile)
    if plan.quick:
        say(SMOKE_LINE)
    paths, replays = ex.path_jobs(figs, plan), ex.replay_jobs(figs, plan)
    last = next((r["code"] for r in reversed(man.get("invocations", [])) if len(r.get("code", "")) == 64), None)
    codes = [current] + ([last] if last and last != current else [])
    for i, code in enumerate(codes):
        quiet = i + 1 < len(codes)
        store = Store(out, code, (lambda _: None) if quiet else say)
        if i:
            say(f"store: the source changed since the last run; rendering that run's results (code {code[:12]}, "
                f"this code is {current[:12]})")

        def none() -> executors.Executor:
            raise MissingJobs(f"{out}/jobs lacks some of the {len(paths) + len(replays)} jobs of this run: run the "
                              f"same `uavmec paper ... --out {out}` again to compute them")

        try:
            res = ex.run_all(paths, replays, none, store, progress=False, say=(lambda _: None) if quiet else say)
        except MissingJobs:
            if quiet:
                continue
            raise
        cmd = f"uavmec paper rerender {out}" + ("" if compare is None else f" --compare {compare}")
        meta = {"command": cmd, "wall_s": time.perf_counter() - t0, "workers": 0, "executor": "none"}
        return _write_all(out, figs, plan, res, meta, store, compare)
    raise AssertionError("unreachable")


def rerender_results(out: Path) -> list[dict[str, Any]]:
    """Decide the claims again and rewrite claims.json and REPORT.md from `out/results.json` alone, for a
    run without a job store (its figures stay as they are; a results.json of format 1, one seed, is read
    as one run per curve)."""
    raw = json.loads((out / "results.json").read_text())
    summ = summary.upgrade(raw)
    claims = cl.decide(summ)
    (out / "claims.json").write_text(json.dumps(claims, indent=1) + "\n")
    order = ("fig4a_coverage", "fig4b_alpha", "fig5_gamma", "fig6_buffer", "fig6_sensitivity", "fig7_power")
    names = [f"{n}.png" for n in order if (out / f"{n}.png").exists()]
    jobs = summ.get("jobs", {})
    done = [*jobs.get("paths", {}).values(), *jobs.get("replays", {}).values()]
    cpu_s = sum(j.get("cpu_s", j.get("wall_s", 0.0)) for j in done)
    wall = float(jobs.get("pool_wall_s", 0.0))
    meta = {"command": f"uavmec paper rerender {out} (claims and report from results.json; figures as they were)",
            "wall_s": 0.0, "workers": 0, "executor": "none", "jobs": len(done), "computed": 0, "cpu_s": cpu_s,
            "cpus": os.cpu_count(), "stride": 10, "machine": "not recorded (a run before the job store)",
            "invocations": [{"computed": len(done), "wall_s": wall, "workers": "?", "executor": "local",
                             "finished": "(not recorded)"}] if wall else [],
            "notes": [f"Re-rendered from results.json (format {raw.get('format', 1)}, {summ['plan'].get('seeds', 1)} "
                      f"seed(s), {summ['plan']['gamma_runs']} run(s) per Fig. 5 point) by today's claim tests; the "
                      "figures are those of the run that wrote it (one seed, no bands)."]}
    (out / "REPORT.md").write_text(report.write(summ, claims, names, meta))
    return claims
