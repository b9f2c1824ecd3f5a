"""The claim tests of `uavmec paper` (uavmec/paper/claims.py): noise cannot pass them, and each one
decides clear synthetic inputs the right way (holds / fails / undecided).

The noise test feeds i.i.d. noise curves, with the real number of runs of the full protocol, through
the same vectorized functions `decide` uses, thousands at a time, and asserts every claim passes noise
at most 5 % of the time. Claims with a threshold (C2, C5, C11-C13) are also fed noise centred on it
(the hardest null: a part then passes 2.5 % of the time by construction).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from uavmec.paper import claims as cl
from uavmec.paper import summary
from uavmec.paper.experiments import GAMMA_RUNS, GAMMAS, SEEDS, V_GRID

TRIALS = 4000
"""Noise trials per claim: the pass rate's standard error at 5 % is 0.34 %."""
MAX_RATE = 0.05
SLOTS = 100
G = np.array(GAMMAS)
V = np.array(V_GRID)
ALL_CURVES = (*cl.FOUR, "greedy_k9_m252")

Arr = np.ndarray


def passes(parts: dict[str, Arr]) -> float:
    return float(np.mean(cl.verdict_of(cl.smallest(parts)) == 1))


def passes_exact(parts: cl.Exact) -> float:
    return float(np.mean(cl.exact_verdict(parts)[0] == 1))


def noise_curves(rng: np.random.Generator, n: int, amp: float = 1.0, level: float = 500.0) -> Arr:
    """(TRIALS, n, SLOTS) urgency-like curves: a random level per run, i.i.d. noise of random size per slot."""
    lv = level * (1 + 0.2 * rng.standard_normal((TRIALS, n, 1)))
    a = amp * 100.0 * rng.uniform(0.5, 1.5, (TRIALS, n, 1))
    out: Arr = lv + a * rng.standard_normal((TRIALS, n, SLOTS))
    return out


def coverage_stats(rng: np.random.Generator, n: int, amp: dict[str, float] | None = None,
                   level: dict[str, float] | None = None) -> dict[str, dict[str, Arr]]:
    amp, level = amp or {}, level or {}
    return {k: summary.curve_stats(noise_curves(rng, n, amp.get(k, 1.0), level.get(k, 500.0))) for k in cl.FOUR}


def gamma_noise(rng: np.random.Generator, n: int) -> dict[str, Arr]:
    """(TRIALS, P, n) per-run values of each M: i.i.d. over g, runs and M (a seed offset shared by a run)."""
    seed_offset = 20.0 * rng.standard_normal((TRIALS, 1, n))
    return {m: 300.0 + seed_offset + 30.0 * rng.standard_normal((TRIALS, len(G), n)) for m in ("M168", "M252")}


def buffer_noise(rng: np.random.Generator, n: int, slope: dict[str, float] | None = None,
                 level: dict[str, float] | None = None) -> dict[str, dict[str, Arr]]:
    """Per scheme: statistics of (TRIALS, n, SLOTS) stationary noise buffers, plus a drift `slope` per slot."""
    slope, level = slope or {}, level or {}
    arr = 5e5
    out = {}
    t = np.arange(SLOTS)
    for a in ("lyapunov", "even", "edge", "offload"):
        q = level.get(a, 1e6) * (1 + 0.2 * rng.standard_normal((TRIALS, n, 1))) \
            + 1e5 * rng.standard_normal((TRIALS, n, SLOTS)) + slope.get(a, 0.0) * t
        half = SLOTS // 2
        out[a] = {"mean_buffer_bits": q.mean(-1),
                  "slope_last_half_bits_per_slot": summary.slope_per_slot(q[..., half:]),
                  "arrivals_per_uav_bits_per_slot": np.full((TRIALS, n), arr)}
    return out


# ---------------------------------------------------------------------------------------------
# Noise


@pytest.fixture(scope="module")
def rates() -> dict[str, float]:
    """Pass rate of every claim on i.i.d. noise with the full protocol's runs (and at the fewest runs a test
    takes, MIN_RUNS), and on noise centred on each threshold."""
    rng = np.random.default_rng(20260101)
    out: dict[str, float] = {}
    for n in sorted({SEEDS, cl.MIN_RUNS}):
        st = coverage_stats(rng, n)
        m = {k: v["mean"] for k, v in st.items()}
        s = {k: v["std"] for k, v in st.items()}
        for cid, parts in (("C1", cl.parts_c1(m, s)), ("C2", cl.parts_c2(m, s)), ("C3", cl.parts_c3(m)),
                           ("C4", cl.parts_c4(m, s))):
            out[f"{cid} noise n={n}"] = passes(parts)
        b, nb = summary.curve_stats(noise_curves(rng, n)), summary.curve_stats(noise_curves(rng, n))
        out[f"C5 noise n={n}"] = passes(cl.parts_c5(b, nb))
        # centred on the thresholds: DQN K=6 at half of random's level with a clearly smaller std; no-balance
        # std 1.2 x balanced
        st = coverage_stats(rng, n, amp={"dqn_k6_m168": 0.3}, level={"dqn_k6_m168": 250.0})
        out[f"C2 at threshold n={n}"] = passes(cl.parts_c2({k: v["mean"] for k, v in st.items()},
                                                           {k: v["std"] for k, v in st.items()}))
        b, nb = summary.curve_stats(noise_curves(rng, n)), summary.curve_stats(noise_curves(rng, n, amp=1.2))
        out[f"C5 at threshold n={n}"] = passes(cl.parts_c5(b, nb))
        buf = buffer_noise(rng, n)
        for cid, f in (("C11", cl.parts_c11), ("C12", cl.parts_c12), ("C13", cl.parts_c13)):
            out[f"{cid} noise n={n}"] = passes(f(buf))
        thr = cl.GROWTH * 5e5
        buf = buffer_noise(rng, n, slope={"edge": thr, "offload": thr}, level={"lyapunov": 5e5})
        for cid, f in (("C11", cl.parts_c11), ("C12", cl.parts_c12), ("C13", cl.parts_c13)):
            out[f"{cid} at threshold n={n}"] = passes(f(buf))
    for n in sorted({GAMMA_RUNS, cl.MIN_RUNS}):
        y, var = gamma_noise(rng, n), gamma_noise(rng, n)
        for cid, f in (("C6", cl.parts_c6), ("C7", cl.parts_c7), ("C8", cl.parts_c8), ("C9", cl.parts_c9),
                       ("C10", cl.parts_c10)):
            out[f"{cid} noise n={n}"] = passes(f(var if cid == "C10" else y, G))
    # Fig. 7: every series i.i.d. around one level per quantity (buffers around the low marks)
    arr = 5e5
    mark = cl.LOW_DELAY_SLOTS * arr
    names = ("maxload_high", "proposed_high", "proposed_low", "maxload_low")
    p = {k: 50.0 * (1 + 0.1 * rng.standard_normal((TRIALS, len(V)))) for k in names}
    b = {k: mark * (1 + 0.3 * rng.standard_normal((TRIALS, len(V)))) for k in names}
    a = np.full(TRIALS, arr)
    for cid, parts in (("C14", cl.parts_c14(p)), ("C15", cl.parts_c15(p)), ("C16", cl.parts_c16(b)),
                       ("C17", cl.parts_c17(b, a)), ("C18", cl.parts_c18(b, a, V)), ("C19", cl.parts_c19(p, b, V))):
        out[f"{cid} noise n={SEEDS}"] = passes_exact(parts)
    return out


def test_noise_passes_no_claim_more_than_5_percent(rates: dict[str, float]) -> None:
    ids = {k.split()[0] for k in rates}
    assert ids == {f"C{i}" for i in range(1, 20)}
    bad = {k: v for k, v in rates.items() if v > MAX_RATE}
    assert not bad, bad
    # a single part at its threshold passes LEVEL's one tail (2.5 %), not much less: the tests are not
    # made safe by being blind
    for k in ("C3 noise n=5", "C8 noise n=12", "C11 at threshold n=5", "C13 at threshold n=5"):
        assert 0.01 < rates[k] <= MAX_RATE, (k, rates[k])


def test_noise_test_is_fast_enough_to_stay_in_the_default_suite(rates: dict[str, float]) -> None:
    # (the fixture's run time shows in --durations; this only prints the table for the record)
    for k, v in sorted(rates.items(), key=lambda kv: (int(kv[0].split()[0][1:]), kv[0])):
        print(f"{k:28s} {v:.4f}")


# ---------------------------------------------------------------------------------------------
# Synthetic inputs: holds, fails, undecided


def _cov_summary(means: dict[str, float], stds: dict[str, float], n: int, rng: np.random.Generator
                 ) -> dict[str, Any]:
    out = {}
    for k in ALL_CURVES:
        mu, sd = means.get(k, 300.0), stds.get(k, 50.0)
        jitter = 1 + 0.02 * rng.standard_normal(n)
        out[k] = {"label": k, "runs": {"mean": (mu * jitter).tolist(), "std": (sd * jitter).tolist()}}
    return out


def verdicts(claims: list[dict[str, Any]]) -> dict[str, str]:
    return {c["id"]: c["verdict"] for c in claims}


GOOD_MEANS = {"random_k6": 2000.0, "dqn_k6_m168": 800.0, "dqn_k9_m168": 600.0, "dqn_k9_m252": 500.0}
GOOD_STDS = {"random_k6": 1000.0, "dqn_k6_m168": 400.0, "dqn_k9_m168": 200.0, "dqn_k9_m252": 100.0}


def test_coverage_claims_hold_fail_and_undecided() -> None:
    rng = np.random.default_rng(1)
    good = verdicts(cl.coverage_claims(_cov_summary(GOOD_MEANS, GOOD_STDS, 5, rng)))
    assert good == {"C1": "holds", "C2": "holds", "C3": "holds", "C4": "holds"}
    rev_m = dict(zip(GOOD_MEANS, reversed(GOOD_MEANS.values()), strict=True))
    rev_s = dict(zip(GOOD_STDS, reversed(GOOD_STDS.values()), strict=True))
    bad = verdicts(cl.coverage_claims(_cov_summary(rev_m, rev_s, 5, rng)))
    assert bad == {"C1": "fails", "C2": "fails", "C3": "fails", "C4": "fails"}
    few = cl.coverage_claims(_cov_summary(GOOD_MEANS, GOOD_STDS, cl.MIN_RUNS - 1, rng))
    assert verdicts(few) == dict.fromkeys(("C1", "C2", "C3", "C4"), "undecided")
    assert all(c["margin"] is None and "fewer than" in c["reason"] for c in few)
    c2 = next(c for c in cl.coverage_claims(_cov_summary(GOOD_MEANS, GOOD_STDS, 5, rng)) if c["id"] == "C2")
    assert c2["runs"] == 5 and c2["runs_needed"] == cl.MIN_RUNS and c2["margin"] > 1


def _alpha(std_b: float, std_nb: float, early: float, late: float, n: int, rng: np.random.Generator
           ) -> dict[str, Any]:
    def runs(std: float, e: float, la: float) -> dict[str, Any]:
        j = 1 + 0.02 * rng.standard_normal(n)
        return {"runs": {"mean": (500 * j).tolist(), "std": (std * j).tolist(), "std_early": (e * j).tolist(),
                         "std_late": (la * j).tolist()}}

    return {"early_slots": 2000, "balanced": runs(std_b, 100.0, 100.0), "no_balance": runs(std_nb, early, late)}


def test_alpha_claim_holds_fails_and_undecided() -> None:
    rng = np.random.default_rng(2)
    assert cl.alpha_claim(_alpha(100, 200, 300, 150, 5, rng))["verdict"] == "holds"
    assert cl.alpha_claim(_alpha(100, 90, 80, 150, 5, rng))["verdict"] == "fails"
    assert cl.alpha_claim(_alpha(100, 200, 300, 150, 2, rng))["verdict"] == "undecided"


def _gamma(curves: dict[str, list[float]], n: int, rng: np.random.Generator, noise: float = 2.0) -> dict[str, Any]:
    out = {}
    for m, ys in curves.items():
        rows = []
        for g, y in zip(GAMMAS, ys, strict=True):
            runs = y + noise * rng.standard_normal(n)
            rows.append({"g_disc": g, "mean": float(runs.mean()), "mean_sem": 0.0, "var": float(10 * runs.mean()),
                         "var_sem": 0.0, "run_means": runs.tolist(), "run_vars": (10 * runs).tolist()})
        out[m] = rows
    return out


U = [200, 170, 150, 130, 120, 110, 100, 95, 100, 120, 160]  # minimum at 0.8, rising after


def test_gamma_claims_hold_fail_and_undecided() -> None:
    rng = np.random.default_rng(3)
    worse_at_small_g = [v + (30 if g <= 0.3 else 0) for v, g in zip(U, GAMMAS, strict=True)]
    good = verdicts(cl.gamma_claims(_gamma({"M168": U, "M252": worse_at_small_g}, 12, rng)))
    assert good == dict.fromkeys(("C6", "C7", "C8", "C9", "C10"), "holds")
    rising = [100 + 10 * i for i in range(11)]  # rises from the start: no fall, no turn, 0.8 far from the minimum
    better_at_small_g = [v - 40 for v in rising]
    bad = verdicts(cl.gamma_claims(_gamma({"M168": rising, "M252": better_at_small_g}, 12, rng)))
    assert bad == dict.fromkeys(("C6", "C7", "C8", "C9", "C10"), "fails")
    few = verdicts(cl.gamma_claims(_gamma({"M168": U, "M252": worse_at_small_g}, 3, rng)))
    assert few == dict.fromkeys(("C6", "C7", "C8", "C9", "C10"), "undecided")
    # a real minimum elsewhere (0.5), 0.8 well above it: C9 fails though 0.8 is below both ends
    dip = [200, 170, 150, 130, 60, 110, 100, 95, 100, 120, 160]
    assert verdicts(cl.gamma_claims(_gamma({"M168": dip, "M252": dip}, 12, rng)))["C9"] == "fails"
    # equal curves at small g: 'no better' is not shown by the absence of a difference
    assert verdicts(cl.gamma_claims(_gamma({"M168": U, "M252": U}, 12, rng)))["C8"] == "undecided"


def _stats(slope: float, mean: float, n: int, rng: np.random.Generator, arrivals: float = 6e5) -> dict[str, Any]:
    j = 1 + 0.05 * rng.standard_normal(n)
    return {"runs": {"slope_last_half_bits_per_slot": (slope * j).tolist(), "arrivals_per_uav_bits_per_slot":
                     [arrivals] * n, "mean_buffer_bits": (mean * j).tolist(), "final_buffer_bits": (mean * j).tolist(),
                     "mean_power_w": [50.0] * n}}


def _buffer(edge: float, offload: float, lyap: float, n: int, rng: np.random.Generator) -> dict[str, Any]:
    return {"edge": _stats(edge, 1e8, n, rng), "offload": _stats(offload, 1e8, n, rng),
            "lyapunov": _stats(0.0, lyap, n, rng), "even": _stats(0.0, 1e6, n, rng)}


def test_buffer_claims_hold_fail_undecided_and_sensitivity() -> None:
    rng = np.random.default_rng(4)
    grow = 0.05 * 6e5
    good = _buffer(grow, grow, 3e5, 5, rng)
    bad = _buffer(0.0, -1e3, 1e6, 5, rng)
    got = {c["id"]: c for c in cl.buffer_claims({"gateway": good, "200": good, "400": bad})}
    assert {k: c["verdict"] for k, c in got.items()} == dict.fromkeys(("C11", "C12", "C13"), "holds")
    assert got["C12"]["sensitivity"] == {"200": "holds", "400": "fails"}
    assert got["C13"]["evidence"]["ratio"] == pytest.approx(0.3, rel=0.1)
    assert verdicts(cl.buffer_claims({"gateway": bad})) == dict.fromkeys(("C11", "C12", "C13"), "fails")
    few = cl.buffer_claims({"gateway": _buffer(grow, grow, 3e5, 1, rng), "300": _buffer(grow, grow, 3e5, 1, rng)})
    assert verdicts(few) == dict.fromkeys(("C11", "C12", "C13"), "undecided")
    assert few[0]["sensitivity"] == {"300": "undecided"}


def _power(p: dict[str, list[float]], b: dict[str, list[float]], arr: float = 5e5, n: int = 5) -> dict[str, Any]:
    def series(name: str) -> list[dict[str, Any]]:
        return [{"runs": {"mean_power_w": [pw] * n, "mean_buffer_bits": [bb] * n,
                          "arrivals_per_uav_bits_per_slot": [arr] * n}}
                for pw, bb in zip(p[name], b[name], strict=True)]

    return {"V": list(V_GRID)} | {k: series(k) for k in p}


GOOD_P = {"maxload_high": [85.0] * 7, "proposed_high": [70, 66, 61, 57, 48, 21, 5],
          "proposed_low": [60, 55, 50, 45, 30, 10, 3], "maxload_low": [85.0] * 7}
GOOD_B = {"maxload_high": [7.7e5] * 7, "proposed_high": [5e5, 5e5, 5.2e5, 5.5e5, 6e5, 2e6, 1e7],
          "proposed_low": [1e5, 1e5, 1.2e5, 1.5e5, 2e5, 3e5, 6e5], "maxload_low": [3e5] * 7}


def test_power_claims_hold_and_fail() -> None:
    # exact tests on seed means: they need one run, so they are never undecided
    good = cl.power_claims(_power(GOOD_P, GOOD_B))
    assert verdicts(good) == {f"C{i}": "holds" for i in range(14, 20)}
    assert all(c["runs_needed"] == 1 and c["margin"] >= 0 for c in good)
    bad_p = {"maxload_high": [85, 86, 85, 85, 85, 85, 85.0], "proposed_high": [57, 60, 65, 70, 80, 88, 90],
             "proposed_low": [45, 50, 55, 60, 70, 80, 90], "maxload_low": [85.0] * 7}
    bad_b = {"maxload_high": [7e5, 8e5, 7.7e5, 7.7e5, 7.7e5, 7.7e5, 7.7e5],
             "proposed_high": [3e6, 3e6, 3e6, 3e6, 3e6, 3e6, 3e6], "proposed_low": [2e6] * 7,
             "maxload_low": [3e5] * 7}
    assert verdicts(cl.power_claims(_power(bad_p, bad_b))) == {f"C{i}": "fails" for i in range(14, 20)}


def test_results_json_of_one_run_per_point_is_undecided_where_spread_is_needed() -> None:
    # a format-1 results.json (one seed, one run per Fig. 5 point: docs/paper's before the job store), upgraded
    import json
    from pathlib import Path

    old = json.loads((Path(__file__).parent / "data" / "paper_results_format1_one_seed.json").read_text())
    claims = cl.decide(summary.upgrade(old))
    assert [c["id"] for c in claims] == [f"C{i}" for i in range(1, 20)]
    for c in claims[:13]:
        assert c["verdict"] == "undecided" and c["runs"] == 1, c["id"]
