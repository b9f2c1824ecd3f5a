"""MODEL.md §5's claims C1-C19, each decided `holds`, `fails` or `undecided` by the numeric test its
statement gives.

Every test reads only the numbers of results.json (`uavmec.paper.summary`); thresholds are fixed
here and never fitted to the outcome. Two kinds of test:

* Statistical (C1-C13): each part of a claim is a quantity d that the claim says is > 0, computed per
  run (seed); the part's *margin* is mean(d) / h, h the half-width of d's 95% t confidence interval
  over the runs. A part holds when its CI lies above 0 (margin > 1), fails when it lies below 0
  (margin < -1) and is undecided in between. A claim is the AND of its parts (three-valued): its
  margin is the smallest part's, so it holds when every part holds, fails when any part fails, and is
  undecided otherwise -- and always when it has fewer than `MIN_RUNS` runs, since then there is no
  spread to judge a difference by. Runs with the same seed share the sensor field, so differences
  are paired by seed. Fed i.i.d. noise, a part passes 2.5 % of the time (tests/test_paper_claims.py
  measures every claim).
* Exact (C14-C19): deterministic properties of the seed-mean curves of Fig. 7 (by construction, or by
  many ordered comparisons at once); holds or fails, with the smallest relative margin.

The tests are vectorized: every array may carry leading batch axes (the noise test runs thousands of
noise curves at once through the same functions).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import stdtrit

Arr = NDArray[np.float64]
Claim = dict[str, Any]

LEVEL = 0.95
"""Two-sided confidence level of every interval."""
MIN_RUNS = 5
"""Fewest runs (seeds) a statistical test accepts: below it a claim is undecided."""
MUCH = 0.5
"""'much lower / much smaller': at most half."""
CLEARLY = 1.2
"""'fluctuates clearly more': std at least 1.2 times."""
GROWTH = 0.01
"""'grows without bound': buffer slope over the last half >= 1% of the mean per-UAV arrivals per slot
(i.e. at least 1% of arriving bits pile up for good; a stable queue's slope is ~0)."""
LOW_DELAY_SLOTS = 2.0
"""'buffer stays low': mean buffer <= 2 slots of mean per-UAV arrivals (queueing delay <= 1 s, Little's law)."""
LARGE = 3.0
"""'becomes large': buffer at the largest V >= 3x the buffer at the smallest V (and above the low mark)."""
FLAT = 1e-9
"""'does not depend on V': relative spread (max - min) / mean across the V grid <= 1e-9."""
MONO_TOL = 0.01
"""'falls as V rises': no step up by more than 1% between neighbouring grid points, and last < first."""
MODERATE_V = 6e9
"""'small and moderate V': the grid up to the paper's operating point 6e9."""
SMALL_G = (0.1, 0.2, 0.3)
FALL_G = (0.1, 0.2, 0.3, 0.4, 0.5)
"""'falls as g rises from small values': the least-squares slope over these g."""
TURN_G = (0.5, 0.99)
"""'turning point at moderate-to-large g': the minimum over g in [0.5, 0.99)."""
NEAR_G = 0.8
DQN = ("dqn_k6_m168", "dqn_k9_m168", "dqn_k9_m252")
FOUR = ("random_k6", *DQN)


# ---------------------------------------------------------------------------------------------
# The statistics


def t_crit(n: int) -> float:
    """Two-sided `LEVEL` t quantile with n - 1 degrees of freedom."""
    return float(stdtrit(n - 1, 0.5 + LEVEL / 2))


def margin(d: Arr) -> Arr:
    """d (..., n): per-run values of a quantity the claim says is > 0. mean / CI half-width: > 1 the
    interval lies above 0, < -1 below it (NaN with fewer than 2 runs)."""
    d = np.asarray(d, dtype=np.float64)
    n = d.shape[-1]
    if n < 2:
        return np.full(d.shape[:-1], np.nan)
    mean = d.mean(-1)
    half = t_crit(n) * d.std(-1, ddof=1) / np.sqrt(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        m = mean / half
    out: Arr = np.where(np.isnan(m), 0.0, m)
    return out


def verdict_of(m: Arr) -> NDArray[np.int8]:
    """1 holds, -1 fails, 0 undecided, from a claim's (smallest) margin."""
    out: NDArray[np.int8] = np.where(m > 1, 1, np.where(m < -1, -1, 0)).astype(np.int8)
    return out


def smallest(parts: dict[str, Arr]) -> Arr:
    out: Arr = np.minimum.reduce([np.asarray(v, dtype=np.float64) for v in parts.values()])
    return out


def _at(g: Arr, x: float) -> int:
    return int(np.argmin(np.abs(g - x)))


def _take(y: Arr, idx: NDArray[np.intp]) -> Arr:
    """y (..., P, n), idx (...): y[..., idx, :]."""
    out: Arr = np.take_along_axis(y, idx[..., None, None], axis=-2)[..., 0, :]
    return out


# ---------------------------------------------------------------------------------------------
# Statistical tests: dicts of part -> margin


def parts_c1(m: dict[str, Arr], s: dict[str, Arr]) -> dict[str, Arr]:
    r = "random_k6"
    return ({f"mean random > {k}": margin(m[r] - m[k]) for k in DQN}
            | {f"std random > {k}": margin(s[r] - s[k]) for k in DQN})


def parts_c2(m: dict[str, Arr], s: dict[str, Arr]) -> dict[str, Arr]:
    d, r = "dqn_k6_m168", "random_k6"
    return {f"mean dqn_k6_m168 <= {MUCH} x random": margin(MUCH * m[r] - m[d]),
            "std dqn_k6_m168 < random": margin(s[r] - s[d])}


def parts_c3(m: dict[str, Arr]) -> dict[str, Arr]:
    return {"mean dqn_k9_m168 < dqn_k6_m168": margin(m["dqn_k6_m168"] - m["dqn_k9_m168"])}


def parts_c4(m: dict[str, Arr], s: dict[str, Arr]) -> dict[str, Arr]:
    b = "dqn_k9_m252"
    rest = [k for k in FOUR if k != b]
    return ({f"mean dqn_k9_m252 < {k}": margin(m[k] - m[b]) for k in rest}
            | {f"std dqn_k9_m252 < {k}": margin(s[k] - s[b]) for k in rest})


def parts_c5(bal: dict[str, Arr], nob: dict[str, Arr]) -> dict[str, Arr]:
    with np.errstate(divide="ignore", invalid="ignore"):
        early = nob["std_early"] / bal["std_early"]
        late = nob["std_late"] / bal["std_late"]
    return {f"std no-balance >= {CLEARLY} x balanced": margin(nob["std"] - CLEARLY * bal["std"]),
            "std ratio early >= late": margin(early - late)}


def _fall(y: Arr, g: Arr) -> Arr:
    """Margin of 'falls as g rises from small values': minus the per-run least-squares slope over FALL_G."""
    idx = [_at(g, x) for x in FALL_G]
    gg = g[idx] - g[idx].mean()
    c = gg / float(gg @ gg)
    slope = np.einsum("p,...pn->...n", c, y[..., idx, :])
    return margin(-slope)


def _turn(y: Arr, g: Arr) -> tuple[Arr, Arr]:
    """Margins of the rise from the minimum over TURN_G to each end of the grid (left: g = 0.1, right:
    g = 0.99); the minimum is taken on the run-mean curve."""
    inner = np.flatnonzero((g >= TURN_G[0]) & (g < TURN_G[1]))
    i = inner[np.argmin(y.mean(-1)[..., inner], axis=-1)]
    low = _take(y, np.asarray(i))
    return margin(y[..., 0, :] - low), margin(y[..., -1, :] - low)


def parts_c6(y: dict[str, Arr], g: Arr) -> dict[str, Arr]:
    return {f"{k} slope over g in [0.1, 0.5] < 0": _fall(v, g) for k, v in y.items()}


def parts_c7(y: dict[str, Arr], g: Arr) -> dict[str, Arr]:
    out: dict[str, Arr] = {}
    for k, v in y.items():
        left, right = _turn(v, g)
        out[f"{k} urgency(0.1) > min over [0.5, 0.99)"] = left
        out[f"{k} urgency(0.99) > min over [0.5, 0.99)"] = right
    return out


def parts_c8(y: dict[str, Arr], g: Arr) -> dict[str, Arr]:
    idx = [_at(g, x) for x in SMALL_G]
    d = y["M252"][..., idx, :].mean(-2) - y["M168"][..., idx, :].mean(-2)
    return {"M252 above M168 at g in {0.1, 0.2, 0.3}": margin(d)}


def parts_c9(y: dict[str, Arr], g: Arr) -> dict[str, Arr]:
    i8 = _at(g, NEAR_G)
    out: dict[str, Arr] = {}
    for k, v in y.items():
        j = np.argmin(v.mean(-1), axis=-1)
        above_min = v[..., i8, :] - _take(v, np.asarray(j))
        out[f"{k} urgency(0.8) < urgency(0.1)"] = margin(v[..., 0, :] - v[..., i8, :])
        out[f"{k} urgency(0.8) < urgency(0.99)"] = margin(v[..., -1, :] - v[..., i8, :])
        out[f"{k} urgency(0.8) near the minimum"] = 2.0 - margin(above_min)
    return out


def parts_c10(var: dict[str, Arr], g: Arr) -> dict[str, Arr]:
    return {f"variance: {k}": v for k, v in (parts_c6(var, g) | parts_c7(var, g)).items()}


def _growth(b: dict[str, Arr]) -> Arr:
    return margin(b["slope_last_half_bits_per_slot"] - GROWTH * b["arrivals_per_uav_bits_per_slot"])


def parts_c11(buf: dict[str, dict[str, Arr]]) -> dict[str, Arr]:
    return {"edge-only slope >= 1% of arrivals": _growth(buf["edge"])}


def parts_c12(buf: dict[str, dict[str, Arr]]) -> dict[str, Arr]:
    return {"offload-only slope >= 1% of arrivals": _growth(buf["offload"])}


def parts_c13(buf: dict[str, dict[str, Arr]]) -> dict[str, Arr]:
    return {f"lyapunov buffer <= {MUCH} x even": margin(MUCH * buf["even"]["mean_buffer_bits"]
                                                        - buf["lyapunov"]["mean_buffer_bits"])}


# ---------------------------------------------------------------------------------------------
# Exact tests on seed-mean curves over the V grid: dicts of part -> (ok, relative margin)

Exact = dict[str, tuple[NDArray[np.bool_], Arr]]


def _spread(x: Arr) -> Arr:
    mean = x.mean(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out: Arr = np.where(mean != 0, (x.max(-1) - x.min(-1)) / mean, 0.0)
    return out


def _flat(x: Arr) -> tuple[NDArray[np.bool_], Arr]:
    sp = _spread(x)
    return sp <= FLAT, (FLAT - sp) / FLAT


def _falls_in_v(p: Arr) -> tuple[NDArray[np.bool_], Arr]:
    steps = p[..., :-1] * (1 + MONO_TOL) - p[..., 1:]
    ok = np.all(steps >= 0, axis=-1) & (p[..., -1] < p[..., 0])
    m = np.minimum((steps / p[..., :-1]).min(-1), (p[..., 0] - p[..., -1]) / p[..., 0])
    return ok, m


def _below(x: Arr, bound: Arr, strict: bool = False) -> tuple[NDArray[np.bool_], Arr]:
    """x <= bound (x < bound if strict) everywhere on the last axis; margin relative to the bound."""
    ok = np.all(x < bound if strict else x <= bound, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        m = ((bound - x) / np.abs(bound)).min(-1)
    return ok, m


def parts_c14(p: dict[str, Arr]) -> Exact:
    top = np.maximum(p["proposed_high"], p["proposed_low"])
    return {"max-load power flat in V": _flat(p["maxload_high"]),
            "max-load power the highest": _below(top, p["maxload_high"])}


def parts_c15(p: dict[str, Arr]) -> Exact:
    return {"proposed power falls in V, high rate": _falls_in_v(p["proposed_high"]),
            "proposed power falls in V, low rate": _falls_in_v(p["proposed_low"])}


def parts_c16(b: dict[str, Arr]) -> Exact:
    return {"max-load buffer flat in V": _flat(b["maxload_high"])}


def parts_c17(b: dict[str, Arr], arr_lo: Arr) -> Exact:
    mark = np.asarray(LOW_DELAY_SLOTS * arr_lo)[..., None]
    return {"low-rate buffer <= low mark at every V": _below(b["proposed_low"], mark)}


def _mod(v: Arr) -> NDArray[np.bool_]:
    out: NDArray[np.bool_] = v <= MODERATE_V
    return out


def parts_c18(b: dict[str, Arr], arr_hi: Arr, v: Arr) -> Exact:
    bh = b["proposed_high"]
    mark = np.asarray(LOW_DELAY_SLOTS * arr_hi)[..., None]
    return {"high-rate buffer <= low mark at V <= 6e9": _below(bh[..., _mod(v)], mark),
            f"buffer(max V) >= {LARGE} x buffer(min V)": _below(LARGE * bh[..., :1], bh[..., -1:]),
            "buffer(max V) above the low mark": _below(mark, bh[..., -1:], strict=True)}


def parts_c19(p: dict[str, Arr], b: dict[str, Arr], v: Arr) -> Exact:
    mod = _mod(v)
    return {"proposed buffer < max-load at V <= 6e9": _below(b["proposed_high"][..., mod], b["maxload_high"][..., mod],
                                                             strict=True),
            "proposed power < max-load at V <= 6e9": _below(p["proposed_high"][..., mod], p["maxload_high"][..., mod],
                                                            strict=True)}


def exact_verdict(parts: Exact) -> tuple[NDArray[np.int8], Arr]:
    ok = np.logical_and.reduce([o for o, _ in parts.values()])
    m = np.minimum.reduce([np.asarray(x, dtype=np.float64) for _, x in parts.values()])
    return np.where(ok, 1, -1).astype(np.int8), m


# ---------------------------------------------------------------------------------------------
# From results.json to verdicts

VERDICT = {1: "holds", 0: "undecided", -1: "fails"}


def _fl(x: Any) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _stat_claim(cid: str, figure: str, statement: str, parts: dict[str, Arr], runs: int,
                evidence: dict[str, Any], **extra: Any) -> Claim:
    m = float(smallest(parts)) if runs >= MIN_RUNS else float("nan")
    v = int(verdict_of(np.asarray(m))) if runs >= MIN_RUNS else 0
    if runs < MIN_RUNS:
        reason = f"{runs} run(s) per curve, fewer than the {MIN_RUNS} its confidence intervals need"
    else:
        worst = min(parts, key=lambda k: float(parts[k]))
        reason = {1: f"every part's {LEVEL:.0%} CI lies on the claimed side (smallest: {worst})",
                  -1: f"{worst}: its {LEVEL:.0%} CI lies on the other side",
                  0: f"{worst}: its {LEVEL:.0%} CI contains the threshold"}[v]
    return {"id": cid, "figure": figure, "statement": statement, "verdict": VERDICT[v], "runs": runs,
            "runs_needed": MIN_RUNS, "margin": _fl(m), "margin_unit": "CI half-widths (> 1 holds, < -1 fails)",
            "reason": reason, "parts": {k: _fl(float(x)) if runs >= MIN_RUNS else None for k, x in parts.items()},
            "evidence": {k: float(x) for k, x in evidence.items()}, **extra}


def _exact_claim(cid: str, figure: str, statement: str, parts: Exact, runs: int, evidence: dict[str, Any]) -> Claim:
    v, m = exact_verdict(parts)
    worst = min(parts, key=lambda k: float(parts[k][1]))
    reason = "every part holds on the seed-mean curves" if int(v) == 1 else \
        f"fails on the seed-mean curves: {', '.join(k for k, (o, _) in parts.items() if not bool(o))}"
    return {"id": cid, "figure": figure, "statement": statement, "verdict": VERDICT[int(v)], "runs": runs,
            "runs_needed": 1, "margin": _fl(m), "margin_unit": f"relative (smallest: {worst})", "reason": reason,
            "parts": {k: _fl(x) for k, (_, x) in parts.items()},
            "evidence": {k: float(x) for k, x in evidence.items()}}


def _runs_of(d: dict[str, Any]) -> dict[str, Arr]:
    return {k: np.asarray(v, dtype=np.float64) for k, v in d["runs"].items()}


def coverage_claims(cov: dict[str, Any]) -> list[Claim]:
    r = {k: _runs_of(cov[k]) for k in FOUR}
    m = {k: r[k]["mean"] for k in FOUR}
    s = {k: r[k]["std"] for k in FOUR}
    n = min(len(m[k]) for k in FOUR)
    ev = {f"{k}_mean": m[k].mean() for k in FOUR} | {f"{k}_std": s[k].mean() for k in FOUR}
    fig = "4a"
    rule = f"(paired by seed; every difference's {LEVEL:.0%} CI over the seeds above 0)"
    return [
        _stat_claim("C1", fig, "Random K=6 has a higher mean urgency and a larger std of urgency over the run "
                    f"(MODEL.md §2.2 'stability') than each of the three DQN curves {rule}.", parts_c1(m, s), n, ev),
        _stat_claim("C2", fig, f"DQN K=6 M=168 mean urgency <= {MUCH} x random K=6's, and a smaller std {rule}.",
                    parts_c2(m, s), n, {k: ev[k] for k in ("random_k6_mean", "dqn_k6_m168_mean", "random_k6_std",
                                                          "dqn_k6_m168_std")}
                    | {"ratio": float((m["dqn_k6_m168"] / m["random_k6"]).mean())}),
        _stat_claim("C3", fig, f"DQN K=9 M=168 mean urgency < DQN K=6 M=168's {rule}.", parts_c3(m), n,
                    {"dqn_k9_m168_mean": ev["dqn_k9_m168_mean"], "dqn_k6_m168_mean": ev["dqn_k6_m168_mean"]}),
        _stat_claim("C4", fig, f"DQN K=9 M=252 has a lower mean urgency and a lower std than each of the other "
                    f"three curves {rule}.", parts_c4(m, s), n,
                    ev | {"greedy_reference_mean": float(np.mean(cov["greedy_k9_m252"]["runs"]["mean"]))}),
    ]


def alpha_claim(al: dict[str, Any]) -> Claim:
    b, nb = _runs_of(al["balanced"]), _runs_of(al["no_balance"])
    n = min(len(b["std"]), len(nb["std"]))
    ev = {"std_balanced": b["std"].mean(), "std_no_balance": nb["std"].mean(),
          "std_ratio": float((nb["std"] / b["std"]).mean()),
          "std_ratio_early": float((nb["std_early"] / b["std_early"]).mean()),
          "std_ratio_late": float((nb["std_late"] / b["std_late"]).mean()),
          "mean_balanced": b["mean"].mean(), "mean_no_balance": nb["mean"].mean(),
          "early_slots": float(al.get("early_slots", 0))}
    return _stat_claim("C5", "4b", f"Without alpha balance the std of urgency over the run is >= {CLEARLY} x the "
                       "balanced run's, and the no-balance/balanced std ratio over the first 20% of the run is >= the "
                       f"ratio over the rest (per seed; {LEVEL:.0%} CIs over the seeds).", parts_c5(b, nb), n, ev)


def _gamma_arrays(gam: dict[str, Any], what: str) -> tuple[Arr, dict[str, Arr], int]:
    key = {"mean": "run_means", "var": "run_vars"}[what]
    g = np.array([r["g_disc"] for r in next(iter(gam.values()))])
    y = {m: np.array([r[key] for r in rows], dtype=np.float64) for m, rows in gam.items()}
    return g, y, min(v.shape[1] for v in y.values())


def gamma_claims(gam: dict[str, Any]) -> list[Claim]:
    g, y, n = _gamma_arrays(gam, "mean")
    _, var, _ = _gamma_arrays(gam, "var")
    fig = "5a"
    i8 = _at(g, NEAR_G)
    small = [_at(g, x) for x in SMALL_G]
    ev: dict[str, float] = {}
    for m, v in y.items():
        ybar = v.mean(-1)
        inner = np.flatnonzero((g >= TURN_G[0]) & (g < TURN_G[1]))
        ev |= {f"{m}_at_0.1": ybar[0], f"{m}_at_0.5": ybar[_at(g, 0.5)], f"{m}_at_0.8": ybar[i8],
               f"{m}_at_0.99": ybar[-1], f"{m}_min": ybar.min(), f"{m}_argmin_g": g[int(np.argmin(ybar))],
               f"{m}_argmin_g_in_[0.5,0.99)": g[inner[int(np.argmin(ybar[inner]))]],
               f"{m}_small_g_mean": ybar[small].mean()}
    var_ev = {f"{m}_var_at_{x:g}": v.mean(-1)[_at(g, x)] for m, v in var.items() for x in (0.1, 0.5, 0.8, 0.99)}
    ci = f"{LEVEL:.0%} CIs over the Monte Carlo runs, paired by seed"
    return [
        _stat_claim("C6", fig, "For M=168 and M=252, mean urgency falls as g_disc rises from small values: the "
                    f"least-squares slope over g in [0.1, 0.5] is negative ({ci}).", parts_c6(y, g), n,
                    {k: v for k, v in ev.items() if "0.1" in k or "0.5" in k}),
        _stat_claim("C7", fig, "Both mean curves have a turning point at moderate-to-large g_disc and rise beyond "
                    "it: with the minimum taken over g in [0.5, 0.99), urgency at g = 0.1 and at g = 0.99 are both "
                    f"above it ({ci}).", parts_c7(y, g), n, ev),
        _stat_claim("C8", fig, "At small g_disc M=252 is no better than M=168: its mean urgency over g = 0.1, 0.2, "
                    f"0.3 is higher ({ci}; the absence of a difference cannot show 'no better', so it is undecided).",
                    parts_c8(y, g), n, {k: v for k, v in ev.items() if "small" in k}),
        _stat_claim("C9", "5a/5b", "g_disc = 0.8 is at or near the minimum for both M: urgency(0.8) lies below "
                    "urgency(0.1) and urgency(0.99), and not above the curve's minimum (near: its CI reaches the "
                    "minimum, margin 2 - m; not near: more than 3 CI half-widths above it) "
                    f"({ci}).", parts_c9(y, g), n, ev),
        _stat_claim("C10", "5b", "The variance of urgency follows the same pattern, for both M: it passes the C6 "
                    f"test and the C7 test ({ci}).", parts_c10(var, g), n, var_ev),
    ]


def _buffer_arrays(row: dict[str, Any]) -> dict[str, dict[str, Arr]]:
    return {a: _runs_of(s) for a, s in row.items()}


def buffer_claims(buf: dict[str, Any]) -> list[Claim]:
    tests = {"C11": parts_c11, "C12": parts_c12, "C13": parts_c13}
    arrays = {w: _buffer_arrays(row) for w, row in buf.items()}
    g = arrays["gateway"]
    n = min(len(s["mean_buffer_bits"]) for s in g.values())

    def sens(cid: str) -> dict[str, str]:
        out = {}
        for w, b in arrays.items():
            if w != "gateway":
                m = float(smallest(tests[cid](b)))
                out[w] = VERDICT[int(verdict_of(np.asarray(m)))] if n >= MIN_RUNS else "undecided"
        return out

    arr = float(g["edge"]["arrivals_per_uav_bits_per_slot"].mean())

    def growth_ev(scheme: str) -> dict[str, float]:
        s = g[scheme]
        ev = {"slope_last_half_bits_per_slot": s["slope_last_half_bits_per_slot"].mean(),
              "threshold_bits_per_slot": GROWTH * arr, "mean_buffer_bits": s["mean_buffer_bits"].mean(),
              "final_buffer_bits": s["final_buffer_bits"].mean(), "arrivals_per_uav_bits_per_slot": arr}
        return ev | {f"slope_at_{w}m": b[scheme]["slope_last_half_bits_per_slot"].mean()
                     for w, b in arrays.items() if w != "gateway"}

    rule = (f"slope of the mean edge buffer over the last half of the run >= {GROWTH:g} x the mean per-UAV "
            f"arrivals per slot ({LEVEL:.0%} CI over the seeds)")
    lb, eb = g["lyapunov"]["mean_buffer_bits"], g["even"]["mean_buffer_bits"]
    c13_ev = {"lyapunov_mean_buffer_bits": lb.mean(), "even_mean_buffer_bits": eb.mean(),
              "ratio": float((lb / eb).mean()), "lyapunov_power_w": g["lyapunov"]["mean_power_w"].mean(),
              "even_power_w": g["even"]["mean_power_w"].mean()}
    c13_ev |= {f"ratio_at_{w}m": float((b["lyapunov"]["mean_buffer_bits"] / b["even"]["mean_buffer_bits"]).mean())
               for w, b in arrays.items() if w != "gateway"}
    return [
        _stat_claim("C11", "6 (edge_length2)", f"Edge-only: the buffer grows without bound: {rule}.",
                    parts_c11(g), n, growth_ev("edge"), sensitivity=sens("C11")),
        _stat_claim("C12", "6 (edge_length2)", f"Offload-only: the buffer grows without bound: {rule}.",
                    parts_c12(g), n, growth_ev("offload"), sensitivity=sens("C12")),
        _stat_claim("C13", "6 (edge_length1)", f"Lyapunov mean buffer <= {MUCH} x the even split's (a_k = 1/K), "
                    f"paired by seed ({LEVEL:.0%} CI over the seeds).", parts_c13(g), n, c13_ev,
                    sensitivity=sens("C13")),
    ]


def power_arrays(pw: dict[str, Any]) -> tuple[Arr, dict[str, Arr], dict[str, Arr], float, float, int]:
    """V, seed-mean power and buffer per series (V,), mean per-UAV arrivals (high, low), runs."""
    names = ("maxload_high", "proposed_high", "proposed_low", "maxload_low")
    col = {k: [_runs_of(s) for s in pw[k]] for k in names}
    p = {k: np.array([c["mean_power_w"].mean() for c in col[k]]) for k in names}
    b = {k: np.array([c["mean_buffer_bits"].mean() for c in col[k]]) for k in names}
    arr_hi = float(col["proposed_high"][0]["arrivals_per_uav_bits_per_slot"].mean())
    arr_lo = float(col["proposed_low"][0]["arrivals_per_uav_bits_per_slot"].mean())
    n = min(len(c[0]["mean_power_w"]) for c in col.values())
    return np.array(pw["V"], dtype=np.float64), p, b, arr_hi, arr_lo, n


def power_claims(pw: dict[str, Any]) -> list[Claim]:
    v, p, b, arr_hi, arr_lo, n = power_arrays(pw)
    mod = _mod(v)
    bh = b["proposed_high"]

    def per_v(name: str, a: Arr, where: NDArray[np.bool_] | None = None) -> dict[str, float]:
        vs, ys = (v, a) if where is None else (v[where], a[where])
        return {f"{name}_V{x:g}": float(y) for x, y in zip(vs, ys, strict=True)}

    seeds = f"on the curves' means over {n} seed(s)"
    return [
        _exact_claim("C14", "7a", f"Max-load power is the highest curve at every V and its relative spread across "
                     f"the V grid is <= {FLAT:g} ({seeds}).", parts_c14(p), n,
                     per_v("maxload_power_w", p["maxload_high"])
                     | {"spread": float(_spread(p["maxload_high"])), "proposed_high_max_w": p["proposed_high"].max()}),
        _exact_claim("C15", "7a", f"Proposed power falls as V rises at high and low rate: no rise of more than "
                     f"{MONO_TOL:.0%} between neighbouring V and the last point below the first ({seeds}).",
                     parts_c15(p), n, per_v("high_w", p["proposed_high"]) | per_v("low_w", p["proposed_low"])),
        _exact_claim("C16", "7b", f"Max-load buffer does not depend on V: relative spread across the grid <= "
                     f"{FLAT:g} ({seeds}).", parts_c16(b), n,
                     per_v("maxload_buffer_bits", b["maxload_high"]) | {"spread": float(_spread(b["maxload_high"]))}),
        _exact_claim("C17", "7b", f"Low rate: the proposed buffer stays low: at every V <= {LOW_DELAY_SLOTS:g} "
                     f"slots of the mean per-UAV arrivals (queueing delay <= 1 s) ({seeds}).",
                     parts_c17(b, np.asarray(arr_lo)), n,
                     per_v("low_buffer_bits", b["proposed_low"]) | {"low_mark_bits": LOW_DELAY_SLOTS * arr_lo}),
        _exact_claim("C18", "7b", f"High rate: the buffer is low (<= {LOW_DELAY_SLOTS:g} slots of arrivals) at every "
                     f"V <= {MODERATE_V:g}, and large at the largest V: >= {LARGE:g} x the smallest-V buffer and above "
                     f"the low mark ({seeds}).", parts_c18(b, np.asarray(arr_hi), v), n,
                     per_v("high_buffer_bits", bh) | {"low_mark_bits": LOW_DELAY_SLOTS * arr_hi}),
        _exact_claim("C19", "7b", f"High rate: at every V <= {MODERATE_V:g} the proposed scheme has a smaller mean "
                     f"buffer and a smaller mean power than max-load ({seeds}).", parts_c19(p, b, v), n,
                     per_v("proposed_buffer_bits", bh, mod) | per_v("maxload_buffer_bits", b["maxload_high"], mod)
                     | per_v("proposed_power_w", p["proposed_high"], mod)),
    ]


def decide(summary: dict[str, Any]) -> list[Claim]:
    """Every claim the summary's figures decide, in id order."""
    out: list[Claim] = []
    if "coverage" in summary:
        out += coverage_claims(summary["coverage"])
    if "alpha" in summary:
        out.append(alpha_claim(summary["alpha"]))
    if "gamma" in summary:
        out += gamma_claims(summary["gamma"])
    if "buffer" in summary:
        out += buffer_claims(summary["buffer"])
    if "power" in summary:
        out += power_claims(summary["power"])
    return sorted(out, key=lambda c: int(c["id"][1:]))


def counts(claims: list[Claim]) -> dict[str, int]:
    return {v: sum(c["verdict"] == v for c in claims) for v in ("holds", "fails", "undecided")}
