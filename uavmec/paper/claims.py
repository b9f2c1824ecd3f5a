"""MODEL.md §5's claims C1-C19, each decided by the numeric test its statement gives.

Every test reads only the numbers of results.json (`uavmec.paper.summary`). Thresholds are fixed
here, stated in each claim's text and never fitted to the outcome. A claim the defaults do not
support is reported as failing, with its evidence.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

MUCH = 0.5
"""'much lower / much smaller': at most half."""
CLEARLY = 1.2
"""'fluctuates clearly more': std at least 1.2 times."""
Z = 2.0
"""Gamma-grid differences count when larger than Z combined standard errors over the Monte Carlo runs."""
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

Claim = dict[str, Any]


def _claim(cid: str, figure: str, statement: str, holds: bool, evidence: dict[str, float],
           **extra: Any) -> Claim:
    clean = {k: float(v) for k, v in evidence.items()}
    return {"id": cid, "figure": figure, "statement": statement, "holds": bool(holds), "evidence": clean, **extra}


# ---------------------------------------------------------------------------------------------
# Fig. 4


def coverage_claims(cov: dict[str, Any]) -> list[Claim]:
    four = ["random_k6", "dqn_k6_m168", "dqn_k9_m168", "dqn_k9_m252"]
    m = {k: cov[k]["mean"] for k in four}
    s = {k: cov[k]["std"] for k in four}
    ev = {f"{k}_mean": m[k] for k in four} | {f"{k}_std": s[k] for k in four}
    others = four[1:]
    c1 = all(m["random_k6"] > m[k] and s["random_k6"] > s[k] for k in others)
    c2 = m["dqn_k6_m168"] <= MUCH * m["random_k6"] and s["dqn_k6_m168"] < s["random_k6"]
    c3 = m["dqn_k9_m168"] < m["dqn_k6_m168"]
    rest = four[:3]
    c4 = all(m["dqn_k9_m252"] < m[k] and s["dqn_k9_m252"] < s[k] for k in rest)
    fig = "4a"
    return [
        _claim("C1", fig, "Random K=6 has the highest mean urgency and the largest std of urgency over the run "
               "(MODEL.md §2.2 'stability') of the four curves.", c1, ev),
        _claim("C2", fig, f"DQN K=6 M=168 mean urgency <= {MUCH} x random K=6, and a smaller std.", c2,
               {k: ev[k] for k in ("random_k6_mean", "dqn_k6_m168_mean", "random_k6_std", "dqn_k6_m168_std")}
               | {"ratio": m["dqn_k6_m168"] / m["random_k6"]}),
        _claim("C3", fig, "DQN K=9 M=168 mean urgency < DQN K=6 M=168 mean urgency.", c3,
               {"dqn_k9_m168_mean": m["dqn_k9_m168"], "dqn_k6_m168_mean": m["dqn_k6_m168"]}),
        _claim("C4", fig, "DQN K=9 M=252 has the lowest mean urgency and the lowest std of the four curves.", c4,
               ev | {"greedy_reference_mean": cov["greedy_k9_m252"]["mean"]}),
    ]


def alpha_claim(al: dict[str, Any]) -> Claim:
    b, n = al["balanced"], al["no_balance"]
    ratio = n["std"] / b["std"]
    early = n["std_early"] / b["std_early"]
    late = n["std_late"] / b["std_late"]
    holds = ratio >= CLEARLY and early >= late
    return _claim("C5", "4b", f"Without alpha balance the std of urgency over the run is >= {CLEARLY} x the "
                  "balanced run's, and the ratio over the first 20% of the run is >= the ratio over the rest.",
                  holds, {"std_balanced": b["std"], "std_no_balance": n["std"], "std_ratio": ratio,
                          "std_ratio_early": early, "std_ratio_late": late, "mean_balanced": b["mean"],
                          "mean_no_balance": n["mean"], "early_slots": b["early_slots"]})


# ---------------------------------------------------------------------------------------------
# Fig. 5


def _curve(rows: list[dict[str, Any]], what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    g = np.array([r["g_disc"] for r in rows])
    return g, np.array([r[what] for r in rows]), np.array([r[f"{what}_sem"] for r in rows])


def _at(g: np.ndarray, x: float) -> int:
    return int(np.argmin(np.abs(g - x)))


def _falls_then_rises(rows: list[dict[str, Any]], what: str) -> dict[str, float]:
    """Numbers of the 'falls from small g, turning point, rises beyond' tests on one curve."""
    g, y, se = _curve(rows, what)
    i_min = int(np.argmin(y))
    first, last = 0, len(g) - 1
    fall = [_at(g, x) for x in FALL_G]
    slope = float(np.polyfit(g[fall], y[fall], 1)[0])
    drop = y[first] - y[i_min]
    rise = y[last] - y[i_min]
    return {"argmin_g": float(g[i_min]), "min": float(y[i_min]), "at_smallest_g": float(y[first]),
            "at_largest_g": float(y[last]), "slope_small_g": slope,
            "drop": float(drop), "drop_2se": Z * math.hypot(se[first], se[i_min]),
            "rise": float(rise), "rise_2se": Z * math.hypot(se[last], se[i_min]),
            "at_0.8": float(y[_at(g, 0.8)]), "near_0.8_2se": Z * math.hypot(se[_at(g, 0.8)], se[i_min])}


def _falls(t: dict[str, float]) -> bool:
    return t["slope_small_g"] < 0 and t["drop"] > t["drop_2se"]


def _turns(t: dict[str, float]) -> bool:
    return 0.5 <= t["argmin_g"] < 0.99 and t["rise"] > t["rise_2se"]


def _prefixed(tests: dict[str, dict[str, float]], keys: tuple[str, ...]) -> dict[str, float]:
    return {f"{m}_{k}": v[k] for m, v in tests.items() for k in keys}


def gamma_claims(gam: dict[str, Any]) -> list[Claim]:
    mean_t = {m: _falls_then_rises(rows, "mean") for m, rows in gam.items()}
    var_t = {m: _falls_then_rises(rows, "var") for m, rows in gam.items()}
    fig = "5a"
    c6 = all(_falls(t) for t in mean_t.values())
    c7 = all(_turns(t) for t in mean_t.values())
    c9 = all(t["at_0.8"] - t["min"] <= t["near_0.8_2se"] for t in mean_t.values())
    c10 = all(_falls(t) and _turns(t) for t in var_t.values())
    small = {}
    for m, rows in gam.items():
        g, y, se = _curve(rows, "mean")
        idx = [_at(g, x) for x in SMALL_G]
        small[m] = (float(y[idx].mean()), float(math.sqrt(float((se[idx] ** 2).sum())) / len(idx)))
    (m2, se2), (m3, se3) = small["M168"], small["M252"]
    c8 = m3 >= m2 - Z * math.hypot(se2, se3)
    fall_keys = ("slope_small_g", "at_smallest_g", "min", "argmin_g", "drop", "drop_2se")
    turn_keys = ("argmin_g", "min", "at_largest_g", "rise", "rise_2se")
    return [
        _claim("C6", fig, "For M=168 and M=252, mean urgency falls as g_disc rises from small values: the "
               "least-squares slope over g in [0.1, 0.5] is negative and urgency(0.1) exceeds the curve's minimum "
               f"by more than {Z:g} combined standard errors (over the Monte Carlo runs).", c6,
               _prefixed(mean_t, fall_keys)),
        _claim("C7", fig, "Both mean curves have a turning point at moderate-to-large g_disc and rise beyond it: "
               f"the minimum lies at g in [0.5, 0.99) and urgency(0.99) exceeds it by more than {Z:g} combined "
               "standard errors.", c7, _prefixed(mean_t, turn_keys)),
        _claim("C8", fig, "At small g_disc (mean over g = 0.1, 0.2, 0.3) M=252 is no better than M=168: its mean "
               f"urgency is not lower by more than {Z:g} combined standard errors.", c8,
               {"M168_small_g_mean": m2, "M252_small_g_mean": m3, "M168_se": se2, "M252_se": se3,
                "margin_2se": Z * math.hypot(se2, se3)}),
        _claim("C9", "5a/5b", "g_disc = 0.8 is at or near the minimum for both M: urgency(0.8) is within "
               f"{Z:g} combined standard errors of the curve's minimum.", c9,
               _prefixed(mean_t, ("at_0.8", "min", "argmin_g", "near_0.8_2se"))),
        _claim("C10", "5b", "The variance of urgency follows the same pattern, for both M: it passes the C6 test "
               "(falls from small g) and the C7 test (interior minimum at g in [0.5, 0.99), rises beyond).", c10,
               _prefixed(var_t, (*fall_keys, "at_largest_g", "rise", "rise_2se"))),
    ]


# ---------------------------------------------------------------------------------------------
# Fig. 6


def _grows(s: dict[str, float]) -> bool:
    return s["slope_last_half_bits_per_slot"] >= GROWTH * s["arrivals_per_uav_bits_per_slot"]


def _buffer_tests() -> dict[str, Callable[[dict[str, Any]], bool]]:
    return {"C11": lambda b: _grows(b["edge"]), "C12": lambda b: _grows(b["offload"]),
            "C13": lambda b: b["lyapunov"]["mean_buffer_bits"] <= MUCH * b["even"]["mean_buffer_bits"]}


def buffer_claims(buf: dict[str, Any]) -> list[Claim]:
    tests = _buffer_tests()
    g = buf["gateway"]
    arr = g["edge"]["arrivals_per_uav_bits_per_slot"]

    def sens(cid: str) -> dict[str, bool]:
        return {where: bool(tests[cid](b)) for where, b in buf.items() if where != "gateway"}

    def growth_ev(scheme: str) -> dict[str, float]:
        ev = {"slope_last_half_bits_per_slot": g[scheme]["slope_last_half_bits_per_slot"],
              "threshold_bits_per_slot": GROWTH * arr, "mean_buffer_bits": g[scheme]["mean_buffer_bits"],
              "final_buffer_bits": g[scheme]["final_buffer_bits"], "arrivals_per_uav_bits_per_slot": arr}
        ev |= {f"slope_at_{w}m": b[scheme]["slope_last_half_bits_per_slot"] for w, b in buf.items() if w != "gateway"}
        return ev

    rule = (f"slope of the mean edge buffer over the last half of the run >= {GROWTH:g} x the mean per-UAV "
            "arrivals per slot")
    ratio = g["lyapunov"]["mean_buffer_bits"] / g["even"]["mean_buffer_bits"]
    c13_ev = {"lyapunov_mean_buffer_bits": g["lyapunov"]["mean_buffer_bits"],
              "even_mean_buffer_bits": g["even"]["mean_buffer_bits"], "ratio": ratio,
              "lyapunov_power_w": g["lyapunov"]["mean_power_w"], "even_power_w": g["even"]["mean_power_w"]}
    c13_ev |= {f"ratio_at_{w}m": b["lyapunov"]["mean_buffer_bits"] / b["even"]["mean_buffer_bits"]
               for w, b in buf.items() if w != "gateway"}
    return [
        _claim("C11", "6 (edge_length2)", f"Edge-only: the buffer grows without bound: {rule}.",
               tests["C11"](g), growth_ev("edge"), sensitivity=sens("C11")),
        _claim("C12", "6 (edge_length2)", f"Offload-only: the buffer grows without bound: {rule}.",
               tests["C12"](g), growth_ev("offload"), sensitivity=sens("C12")),
        _claim("C13", "6 (edge_length1)", f"Lyapunov mean buffer <= {MUCH} x the even split's (a_k = 1/K).",
               tests["C13"](g), c13_ev, sensitivity=sens("C13")),
    ]


# ---------------------------------------------------------------------------------------------
# Fig. 7


def _col(series: list[dict[str, float]], key: str) -> np.ndarray:
    return np.array([s[key] for s in series])


def _spread(x: np.ndarray) -> float:
    return float((x.max() - x.min()) / x.mean()) if x.mean() != 0 else 0.0


def _falls_in_v(p: np.ndarray) -> bool:
    return bool(np.all(p[1:] <= p[:-1] * (1 + MONO_TOL)) and p[-1] < p[0])


def power_claims(pw: dict[str, Any]) -> list[Claim]:
    v = np.array(pw["V"])
    P = {k: _col(pw[k], "mean_power_w") for k in ("maxload_high", "proposed_high", "proposed_low", "maxload_low")}
    B = {k: _col(pw[k], "mean_buffer_bits") for k in P}
    arr_hi = pw["proposed_high"][0]["arrivals_per_uav_bits_per_slot"]
    arr_lo = pw["proposed_low"][0]["arrivals_per_uav_bits_per_slot"]
    c14 = _spread(P["maxload_high"]) <= FLAT and bool(np.all(P["maxload_high"] >= P["proposed_high"])
                                                       & np.all(P["maxload_high"] >= P["proposed_low"]))
    c15 = _falls_in_v(P["proposed_high"]) and _falls_in_v(P["proposed_low"])
    c16 = _spread(B["maxload_high"]) <= FLAT
    c17 = bool(B["proposed_low"].max() <= LOW_DELAY_SLOTS * arr_lo)
    mod = v <= MODERATE_V
    bh = B["proposed_high"]
    c18 = bool(np.all(bh[mod] <= LOW_DELAY_SLOTS * arr_hi) and bh[-1] >= LARGE * bh[0]
               and bh[-1] > LOW_DELAY_SLOTS * arr_hi)
    c19 = bool(np.all(bh[mod] < B["maxload_high"][mod]) and np.all(P["proposed_high"][mod] < P["maxload_high"][mod]))

    def per_v(name: str, arr: np.ndarray) -> dict[str, float]:
        vs = v if arr.shape[0] == v.shape[0] else v[mod]
        return {f"{name}_V{x:g}": float(y) for x, y in zip(vs, arr, strict=True)}

    return [
        _claim("C14", "7a", f"Max-load power is the highest curve at every V and its relative spread across the V "
               f"grid is <= {FLAT:g}.", c14, per_v("maxload_power_w", P["maxload_high"])
               | {"spread": _spread(P["maxload_high"]), "proposed_high_max_w": P["proposed_high"].max()}),
        _claim("C15", "7a", f"Proposed power falls as V rises at high and low rate: no rise of more than "
               f"{MONO_TOL:.0%} between neighbouring V and the last point below the first.", c15,
               per_v("high_w", P["proposed_high"]) | per_v("low_w", P["proposed_low"])),
        _claim("C16", "7b", f"Max-load buffer does not depend on V: relative spread across the grid <= {FLAT:g}.",
               c16, per_v("maxload_buffer_bits", B["maxload_high"]) | {"spread": _spread(B["maxload_high"])}),
        _claim("C17", "7b", f"Low rate: the proposed buffer stays low: at every V <= {LOW_DELAY_SLOTS:g} slots of "
               "the mean per-UAV arrivals (queueing delay <= 1 s).", c17,
               per_v("low_buffer_bits", B["proposed_low"]) | {"low_mark_bits": LOW_DELAY_SLOTS * arr_lo}),
        _claim("C18", "7b", f"High rate: the buffer is low (<= {LOW_DELAY_SLOTS:g} slots of arrivals) at every "
               f"V <= {MODERATE_V:g}, and large at the largest V: >= {LARGE:g} x the smallest-V buffer and above "
               "the low mark.", c18, per_v("high_buffer_bits", bh) | {"low_mark_bits": LOW_DELAY_SLOTS * arr_hi}),
        _claim("C19", "7b", f"High rate: at every V <= {MODERATE_V:g} the proposed scheme has a smaller mean buffer "
               "and a smaller mean power than max-load.", c19,
               per_v("proposed_buffer_bits", bh[mod]) | per_v("maxload_buffer_bits", B["maxload_high"][mod])
               | per_v("proposed_power_w", P["proposed_high"][mod])),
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
