"""REPORT.md: the figures, the claims table, failing claims with their evidence and sensitivity, and
every deviation from the paper."""

from __future__ import annotations

from typing import Any

from uavmec.paper import experiments as ex

DEVIATIONS = [
    "The paper's figures are empty placeholders (MODEL.md, header): there are no curve values to match, so each claim "
    "is checked ordinally by the numeric test written in its statement (thresholds fixed in "
    "`uavmec/paper/claims.py`, not fitted).",
    "Where the paper is silent the MODEL.md §2.2 defaults are the scenario, unchanged: UAV-cloud distance to a "
    "gateway at the area centre (max(50 m, ground distance)), Adam 2.5e-4, replay 1e5, batch 32, target sync 100, "
    "online protocol (one epoch = the recorded run, fresh network per run), lam in bits per slot, seed 0.",
    "Fig. 4a's 'DQN K=9' curve uses M=168 (MODEL.md C3 assumption); Fig. 5 uses K=9 (the paper does not give K there).",
    "Figs. 6/7: arrivals come from one recorded DQN run (K=9, M=252, g_disc=0.8, seed 0; the Fig. 4a run), replayed "
    "for every resource scheme with the same fading sequence (common random numbers, MODEL.md §1.12). The low-rate "
    "curves use their own DQN run with lam_l ~ U[125, 150].",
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
    "Runs are shared between figures: the DQN K=9 M=252 run is Fig. 4a's curve, Fig. 4b's balanced run and the "
    "Figs. 6/7 trace.",
]


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _key_numbers(c: dict[str, Any], n: int = 6) -> str:
    items = list(c["evidence"].items())[:n]
    return ", ".join(f"{k}={_fmt(v)}" for k, v in items)


def _claims_table(claims: list[dict[str, Any]]) -> list[str]:
    lines = ["| claim | figure | holds | key numbers | test |", "|---|---|---|---|---|"]
    for c in claims:
        mark = "**holds**" if c["holds"] else "**fails**"
        lines.append(f"| {c['id']} | {c['figure']} | {mark} | {_key_numbers(c)} | {c['statement']} |")
    return lines


def _sensitivity(c: dict[str, Any]) -> str:
    sens = c.get("sensitivity")
    if not sens:
        return ""
    held = [f"{d} m" for d, ok in sens.items() if ok]
    failed = [f"{d} m" for d, ok in sens.items() if not ok]
    return (f"Sensitivity panel (same trace and fading, fixed d_k): holds at {', '.join(held) or 'no distance'}; "
            f"fails at {', '.join(failed) or 'no distance'}.")


def _failing(claims: list[dict[str, Any]]) -> list[str]:
    bad = [c for c in claims if not c["holds"]]
    if not bad:
        return ["Every claim holds under the MODEL.md defaults."]
    out: list[str] = []
    for c in bad:
        ev = ", ".join(f"{k} = {_fmt(v)}" for k, v in c["evidence"].items())
        out += [f"### {c['id']} (Fig. {c['figure']}) fails", "", c["statement"], "", f"Evidence: {ev}.", ""]
        s = _sensitivity(c)
        if s:
            out += [s, ""]
    return out


def _sensitivity_table(summary: dict[str, Any]) -> list[str]:
    buf = summary["buffer"]
    lines = ["| d_k | " + " | ".join(ex.BUFFER_SCHEMES) + " |", "|---" * (len(ex.BUFFER_SCHEMES) + 1) + "|"]
    for where, row in buf.items():
        cells = [f"{_fmt(row[a]['mean_buffer_bits'])} bits, slope {_fmt(row[a]['slope_last_half_bits_per_slot'])}"
                 f"/slot, {_fmt(row[a]['mean_power_w'])} W" for a in ex.BUFFER_SCHEMES]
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
        cells = [f"{_fmt(pw[n][i]['mean_power_w'])} W, {_fmt(pw[n][i]['mean_buffer_bits'])} bits" for n in names]
        lines.append(f"| {v:g} | " + " | ".join(cells) + " |")
    return lines


def write(summary: dict[str, Any], claims: list[dict[str, Any]], pictures: list[str], meta: dict[str, Any]) -> str:
    plan = summary["plan"]
    held = sum(c["holds"] for c in claims)
    lines = [
        "# uavmec paper: reproduction report", "",
        f"Command: `{meta['command']}`  ",
        f"Mode: {'quick (reduced horizons and runs, same code paths)' if plan['quick'] else 'full'}; horizons "
        f"{plan['slots']} slots (Figs. 4, 6, 7), {plan['gamma_slots']} slots x {plan['gamma_runs']} runs per point "
        f"(Fig. 5).  ",
        f"Wall time: {meta['wall_s']:.0f} s on {meta['workers']} worker process(es), {meta['cpus']} CPU cores "
        f"({meta['jobs']} jobs; {meta['cpu_s']:.0f} s of job time summed over the workers).  ",
        f"Claims: {held} of {len(claims)} hold under the MODEL.md defaults.", "",
        "## Claims", "", *_claims_table(claims), "",
        "## Failing claims: evidence and sensitivity", "", *_failing(claims),
    ]
    for name in pictures:
        lines += [f"![{name}]({name})", ""]
    if "gamma" in summary:
        lines += ["## Fig. 5 numbers", "", *_gamma_table(summary), ""]
    if "buffer" in summary:
        lines += ["## Fig. 6 numbers and the distance sensitivity panel (V = 6e9)", "", *_sensitivity_table(summary),
                  ""]
    if "power" in summary:
        lines += ["## Fig. 7 numbers", "", *_power_table(summary), ""]
    devs = list(DEVIATIONS)
    if plan["gamma_runs"] != 12:
        devs.append(f"Fig. 5 uses {plan['gamma_runs']} Monte Carlo runs per point, not the paper's 12 "
                    "(see 'How this was computed').")
    if plan["quick"]:
        devs.append("Quick mode: horizons and run counts are far below the paper's; verdicts are a smoke test only.")
    lines += ["## Deviations from the paper", "", *[f"* {d}" for d in devs], "",
              "## How this was computed", "", *[f"* {m}" for m in METHOD + meta.get("notes", [])], "",
              "Raw results: `results.json` (every number above, per-run Fig. 5 values), `claims.json`, "
              "`coverage.csv` (urgency per slot), `buffer.csv` (mean edge buffer per slot, every "
              f"{meta['stride']} slots).", ""]
    return "\n".join(lines)
