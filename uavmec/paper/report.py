"""REPORT.md: the figures, the claims table, failing claims with their evidence and sensitivity, and
every deviation from the paper."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from uavmec.paper import experiments as ex
from uavmec.paper.floatenv import describe
from uavmec.paper.jobs import DEFAULT_PROFILE

DEVIATIONS = [
    "The paper's figures are empty placeholders (MODEL.md, header): there are no curve values to match, so each claim "
    "is checked ordinally by the numeric test written in its statement (thresholds fixed in "
    "`uavmec/paper/claims.py`, not fitted).",
    "Where the paper is silent the MODEL.md §2.2 defaults are the scenario, unchanged: UAV-cloud distance to a "
    "gateway at the area centre (max(50 m, ground distance)), Adam 2.5e-4, replay 1e5, batch 32, target sync 100, "
    "online protocol (one epoch = the recorded run, fresh network per run), lam in bits per slot, seeds 0..n-1.",
    "Fig. 4a's 'DQN K=9' curve uses M=168 (MODEL.md C3 assumption); Fig. 5 uses K=9 (the paper does not give K there).",
    "Figs. 6/7: arrivals come from recorded DQN runs (K=9, M=252, g_disc=0.8, one per seed; the Fig. 4a runs), each "
    "replayed for every resource scheme with its own fading sequence (common random numbers, MODEL.md §1.12). The "
    "low-rate curves use their own DQN runs with lam_l ~ U[125, 150].",
    "Fig. 6 panels follow the text, not the subcaptions (MODEL.md §3 item 11): (a) edge-only / offload-only, "
    "(b) proposed vs even split. Fig. 7 max-load uses f_max, P_max and a = 1/K (MODEL.md §3 item 12).",
    "Added, not in the paper: a greedy reference curve in Fig. 4a, a max-load low-rate curve in Fig. 7, and the "
    "fixed-distance sensitivity panel of Fig. 6 (d = 200..400 m, MODEL.md §2.2).",
    "Engine path runs use the max-load allocator internally: no path-layer quantity reads the queues or the "
    "allocation (MODEL.md §1.12), so urgency and the recorded trace are bitwise the same under any scheme "
    "(tests/test_paper_replay.py); the resource schemes are then replayed over the trace.",
    "'Fluctuation'/'stability' is the std of urgency(t) over the window (MODEL.md §2.2); Fig. 5's variance is each "
    "run's variance over its slots, averaged over the Monte Carlo runs.",
]

METHOD = [
    "Jobs run on a pool of spawned worker processes, one torch and one BLAS thread each (`OPENBLAS_NUM_THREADS=1`: "
    "numpy's default of one BLAS thread per core oversubscribed two cores and made the numpy acting pass ~4x "
    "slower).",
    "The learner's Adam step uses torch's fused kernel (`fused=True`): same algorithm, ~10x faster step on one "
    "thread (35 -> 3.5 ms); runs stay bitwise deterministic per seed (engine and cloud service share "
    "`cloud.learner.Learner`).",
    "Runs are shared between figures: the DQN K=9 M=252 runs are Fig. 4a's curve, Fig. 4b's balanced runs and the "
    "Figs. 6/7 traces (one per seed); their first 3000 slots are Fig. 5's runs at g_disc = 0.8 of the same seeds.",
    "Seeds: every Fig. 4, 6 and 7 curve is run for seeds 0..n-1 and drawn as the mean with a 95% t band; run r of "
    "a Fig. 5 point has seed r. Runs of one seed share the sensor field, so claim differences are paired by seed.",
    "Every job's result is kept in the job store under a key of its spec, its scenario and a hash of the source "
    "files that compute it, so an interrupted run resumes and a rerun recomputes only what changed.",
]


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def _key_numbers(c: dict[str, Any], n: int = 6) -> str:
    items = list(c["evidence"].items())[:n]
    return ", ".join(f"{k}={_fmt(v)}" for k, v in items)


def _claims_table(claims: list[dict[str, Any]]) -> list[str]:
    lines = ["| claim | figure | verdict | runs | margin | key numbers (means over the runs) | test |",
             "|---|---|---|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c['id']} | {c['figure']} | **{c['verdict']}** | {c['runs']} (needs {c['runs_needed']}) | "
                     f"{_fmt(c['margin'])} | {_key_numbers(c)} | {c['statement']} |")
    return lines


def _sensitivity(c: dict[str, Any]) -> str:
    sens = c.get("sensitivity")
    if not sens:
        return ""
    by: dict[str, list[str]] = {}
    for d, v in sens.items():
        by.setdefault(v, []).append(f"{d} m")
    return "Sensitivity panel (same traces and fading, fixed d_k): " + "; ".join(
        f"{v} at {', '.join(ds)}" for v, ds in by.items()) + "."


def _not_holding(claims: list[dict[str, Any]]) -> list[str]:
    bad = [c for c in claims if c["verdict"] != "holds"]
    if not bad:
        return ["Every claim holds under the MODEL.md defaults."]
    out: list[str] = []
    for c in bad:
        ev = ", ".join(f"{k} = {_fmt(v)}" for k, v in c["evidence"].items())
        parts = ", ".join(f"{k}: {_fmt(v)}" for k, v in c.get("parts", {}).items())
        out += [f"### {c['id']} (Fig. {c['figure']}) {c['verdict']}", "", c["statement"], "",
                f"Why: {c['reason']}.", "", f"Margins of its parts ({c['margin_unit']}): {parts}.", "",
                f"Evidence: {ev}.", ""]
        s = _sensitivity(c)
        if s:
            out += [s, ""]
    return out


def _m(stat: dict[str, Any], key: str) -> float:
    """Mean over the runs of one statistic (a format-2 'runs' entry)."""
    return float(sum(stat["runs"][key]) / len(stat["runs"][key]))


def _sensitivity_table(summary: dict[str, Any]) -> list[str]:
    buf = summary["buffer"]
    lines = ["| d_k | " + " | ".join(ex.BUFFER_SCHEMES) + " |", "|---" * (len(ex.BUFFER_SCHEMES) + 1) + "|"]
    for where, row in buf.items():
        cells = [f"{_fmt(_m(row[a], 'mean_buffer_bits'))} bits, slope "
                 f"{_fmt(_m(row[a], 'slope_last_half_bits_per_slot'))}/slot, {_fmt(_m(row[a], 'mean_power_w'))} W"
                 for a in ex.BUFFER_SCHEMES]
        lines.append(f"| {where if where == 'gateway' else where + ' m'} | " + " | ".join(cells) + " |")
    return lines


def _gamma_table(summary: dict[str, Any]) -> list[str]:
    gam = summary["gamma"]
    lines = ["| g_disc | " + " | ".join(f"{m} mean ± se | {m} var ± se" for m in gam) + " |",
             "|---" * (1 + 2 * len(gam)) + "|"]
    for i, g in enumerate(ex.GAMMAS):
        cells = [f"{_fmt(rows[i]['mean'])} ± {_fmt(rows[i]['mean_sem'])} | {_fmt(rows[i]['var'])} ± "
                 f"{_fmt(rows[i]['var_sem'])}" for rows in gam.values()]
        lines.append(f"| {g:g} | " + " | ".join(cells) + " |")
    return lines


def _power_table(summary: dict[str, Any]) -> list[str]:
    pw = summary["power"]
    names = ("maxload_high", "proposed_high", "proposed_low", "maxload_low")
    lines = ["| V | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for i, v in enumerate(pw["V"]):
        cells = [f"{_fmt(_m(pw[n][i], 'mean_power_w'))} W, {_fmt(_m(pw[n][i], 'mean_buffer_bits'))} bits"
                 for n in names]
        lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    return lines


SMOKE = ("**Smoke test (`--quick`): horizons, seeds and Monte Carlo runs are far below the paper's. It checks "
         "that every code path runs; its verdicts and figures mean nothing about the paper's claims.**")


def _this_invocation(meta: dict[str, Any]) -> str:
    if meta.get("executor") == "none":
        return "This invocation re-rendered the outputs and computed no job.  "
    return (f"This invocation: {meta['wall_s']:.0f} s wall, {meta.get('computed', meta['jobs'])} jobs computed "
            f"({meta.get('executor', 'local')} executor, {meta['workers']} worker(s), {meta['cpus']} CPU cores here), "
            "the rest read from the job store.  ")


def _invocations(meta: dict[str, Any]) -> str:
    runs = meta.get("invocations") or []
    if not runs:
        return "no invocation recorded (rendered from results.json)"
    wall = sum(r["wall_s"] for r in runs)
    each = "; ".join(f"{r['computed']} jobs in {r['wall_s']:.0f} s on {r['workers']} {r['executor']} worker(s), "
                     f"finished {r['finished']}" for r in runs)
    # an interrupted invocation records nothing, but its finished jobs are in the store
    lost = meta["jobs"] - sum(r["computed"] for r in runs)
    unrecorded = (f"; the other {lost} jobs were computed by invocations that were interrupted, whose wall time "
                  "is not recorded") if lost > 0 else ""
    return f"{wall:.0f} s wall over {len(runs)} invocation(s) that computed them ({each}){unrecorded}"


class BadCompare(ValueError):
    """`--compare DIR` names no run of the other profile."""


def other_run(other: Path, profile: str) -> dict[str, Any]:
    """The claims and plan of the run in `other` (its claims.json and results.json), to show beside a run of
    `profile`; it must be a run of another profile."""
    try:
        claims = json.loads((other / "claims.json").read_text())
        plan = json.loads((other / "results.json").read_text())["plan"]
    except (OSError, ValueError, KeyError) as e:
        raise BadCompare(f"--compare {other}: not the output directory of a `uavmec paper` run (needs its "
                         f"claims.json and results.json: {type(e).__name__}: {e})") from None
    theirs = plan.get("profile", DEFAULT_PROFILE)
    if theirs == profile:
        raise BadCompare(f"--compare {other}: that run is also under --profile {profile}; compare a run of the other "
                         "profile")
    return {"dir": str(other), "profile": theirs, "claims": claims, "plan": plan}


def _verdicts_runs_margins(c: dict[str, Any] | None) -> tuple[str, str, str]:
    if c is None:
        return "not run", "-", "-"
    return c["verdict"], str(c["runs"]), _fmt(c["margin"])


def profiles_section(profile: str, claims: list[dict[str, Any]], plan: dict[str, Any],
                     other: dict[str, Any]) -> list[str]:
    """Both profiles' claims side by side (the paper profile's first), and a sentence per claim whose verdict
    differs between them."""
    mine: dict[str, Any] = {"profile": profile, "claims": claims, "plan": plan}
    a, b = (mine, other) if profile == DEFAULT_PROFILE else (other, mine)
    by_a = {c["id"]: c for c in a["claims"]}
    by_b = {c["id"]: c for c in b["claims"]}
    ids = list(dict.fromkeys([*by_a, *by_b]))
    pa, pb = a["profile"], b["profile"]
    lines = [f"## The claims under both profiles (`--profile {pa}` | `--profile {pb}`)", "",
             f"The `--profile {other['profile']}` run is `{other['dir']}` (its own REPORT.md has its figures and "
             "evidence). Runs and margin: this profile / that profile, as in the claims table above.", ""]
    if {k: v for k, v in a["plan"].items() if k != "profile"} != {k: v for k, v in b["plan"].items() if k != "profile"}:
        lines += [f"**The two runs have different plans** ({pa}: {_plan_words(a['plan'])}; {pb}: "
                  f"{_plan_words(b['plan'])}): a verdict may differ for that reason alone.", ""]
    lines += [f"| claim | verdict, {pa} | verdict, {pb} | runs ({pa} / {pb}) | margin ({pa} / {pb}) |",
              "|---|---|---|---|---|"]
    changed: list[str] = []
    for cid in ids:
        va, ra, ma = _verdicts_runs_margins(by_a.get(cid))
        vb, rb, mb = _verdicts_runs_margins(by_b.get(cid))
        lines.append(f"| {cid} | **{va}** | **{vb}** | {ra} / {rb} | {ma} / {mb} |")
        if va != vb:
            statement = (by_a.get(cid) or by_b.get(cid) or {}).get("statement", "")
            changed.append(f"* **{cid}** {va} under the {pa} profile and {vb} under the {pb} profile (margin {ma} -> "
                           f"{mb}, runs {ra} / {rb}): {statement}")
    lines += ["", f"{len(changed)} of {len(ids)} claims change verdict between the profiles"
              + (":" if changed else "."), ""]
    return lines + ([*changed, ""] if changed else [])


def _plan_words(plan: dict[str, Any]) -> str:
    return (f"{'quick' if plan.get('quick') else 'full'}, {plan.get('slots')} slots x {plan.get('seeds', 1)} seeds, "
            f"Fig. 5 {plan.get('gamma_slots')} slots x {plan.get('gamma_runs')} runs")


def _float_env_lines(meta: dict[str, Any]) -> list[str]:
    envs = meta.get("float_envs") or []
    if len(envs) == 1:
        return [f"Float environment of every job: {describe(envs[0][0])}.  "]
    return [f"**Float environments: the jobs ran in {len(envs)} of them** (results may differ in the last bits "
            "from a run in one): " + "; ".join(f"{n} jobs in [{describe(e)}]" for e, n in envs) + ".  "]


def counts_line(claims: list[dict[str, Any]]) -> str:
    n = {v: sum(c["verdict"] == v for c in claims) for v in ("holds", "fails", "undecided")}
    return (f"{n['holds']} of {len(claims)} claims hold, {n['fails']} fail, {n['undecided']} undecided")


def write(summary: dict[str, Any], claims: list[dict[str, Any]], pictures: list[str], meta: dict[str, Any]) -> str:
    plan = summary["plan"]
    lines = ["# uavmec paper: reproduction report", ""]
    if plan["quick"]:
        lines += [SMOKE, ""]
    lines += [
        f"Command: `{meta['command']}`  ",
        f"Mode: {'quick (reduced horizons and runs, same code paths)' if plan['quick'] else 'full'}; horizons "
        f"{plan['slots']} slots x {plan.get('seeds', 1)} seed(s) (Figs. 4, 6, 7), {plan['gamma_slots']} slots x "
        f"{plan['gamma_runs']} runs per point (Fig. 5).  ",
        f"Scenario profile: `--profile {meta.get('profile', DEFAULT_PROFILE)}`"
        + ("" if meta.get("profile", DEFAULT_PROFILE) == DEFAULT_PROFILE else
           " (its world: gliding UAVs, per-second regional rates, border, N0; the figures keep their own K, V, sight "
           "and discount, MODEL.md §2.4)") + ".  ",
        f"Machine: {meta.get('machine', 'not recorded')}.  ",
        *(_float_env_lines(meta) if "float_envs" in meta else []),
        f"Compute: {meta['jobs']} jobs, {meta['cpu_s']:.0f} s of job CPU time in all; {_invocations(meta)}.  ",
        _this_invocation(meta),
        f"Claims: {counts_line(claims)} under the `{meta.get('profile', DEFAULT_PROFILE)}` profile (undecided: "
        "fewer runs than the test needs, or "
        "a confidence interval that contains the threshold).", "",
        "## Claims", "",
        "Margin: for C1-C13 the smallest part's mean / 95% CI half-width over the runs (> 1 holds, < -1 fails, "
        "undecided between; n/a: too few runs); for C14-C19 the smallest relative margin on the seed-mean curves "
        "(>= 0 holds).", "", *_claims_table(claims), "",
        *(profiles_section(meta.get("profile", DEFAULT_PROFILE), claims, plan, meta["compare"])
          if "compare" in meta else []),
        "## Claims that do not hold: why, and their evidence", "", *_not_holding(claims),
    ]
    for name in pictures:
        lines += [f"![{name}]({name})", ""]
    if "gamma" in summary:
        lines += ["## Fig. 5 numbers", "", *_gamma_table(summary), ""]
    if "buffer" in summary:
        lines += ["## Fig. 6 numbers and the distance sensitivity panel (V = 6e9, means over the seeds)", "",
                  *_sensitivity_table(summary), ""]
    if "power" in summary:
        lines += ["## Fig. 7 numbers (means over the seeds)", "", *_power_table(summary), ""]
    devs = list(DEVIATIONS)
    if plan["gamma_runs"] != ex.GAMMA_RUNS:
        devs.append(f"Fig. 5 uses {plan['gamma_runs']} Monte Carlo runs per point, not the paper's {ex.GAMMA_RUNS}.")
    if plan.get("seeds", 1) != ex.SEEDS:
        devs.append(f"Figs. 4, 6 and 7 use {plan.get('seeds', 1)} seed(s) per curve, not the full protocol's "
                    f"{ex.SEEDS}: claims C1-C13 need at least 5 runs per curve and are undecided below that.")
    if plan["quick"]:
        devs.append("Quick mode: horizons and run counts are far below the paper's; verdicts are a smoke test only.")
    lines += ["## Deviations from the paper", "", *[f"* {d}" for d in devs], "",
              "## How this was computed", "", *[f"* {m}" for m in METHOD + meta.get("notes", [])], "",
              "Raw results: `results.json` (every number above, per run), `claims.json` (verdict, runs, margin and "
              "the margin of every part), `coverage.csv` (seed-mean urgency per slot), `buffer.csv` (seed-mean edge "
              f"buffer per slot, every {meta['stride']} slots); the job store `jobs/` (when present) holds every "
              "job's result: `uavmec paper rerender DIR` rebuilds all of this from it.", ""]
    return "\n".join(lines)
