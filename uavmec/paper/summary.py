"""The numbers each figure and claim uses, as plain JSON-able data (what results.json holds).

Claims are decided from these numbers alone (`uavmec.paper.claims`), so results.json is enough to
re-check every verdict.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavmec.paper import experiments as ex

EARLY_FRACTION = 0.2
"""Early window for "fluctuates early" (C5): the first 20% of the run (2000 of 10000 slots, MODEL.md §2.2)."""


def slope_per_slot(y: NDArray[np.float64]) -> float:
    """Least-squares slope of y over its slot index, per slot."""
    t = np.arange(y.shape[0], dtype=np.float64)
    return float(np.polyfit(t, y, 1)[0]) if y.shape[0] > 1 else 0.0


def curve_stats(u: NDArray[np.float64]) -> dict[str, float]:
    """Mean and fluctuation (std over the window, MODEL.md §2.2 'stability') of an urgency curve."""
    n_early = max(2, round(EARLY_FRACTION * u.shape[0]))
    half = u.shape[0] // 2
    return {"mean": float(u.mean()), "std": float(u.std()),
            "std_early": float(u[:n_early].std()), "std_late": float(u[n_early:].std()),
            "mean_second_half": float(u[half:].mean()), "slope_second_half_per_slot": slope_per_slot(u[half:]),
            "final": float(u[-1]), "slots": int(u.shape[0]), "early_slots": n_early}


def coverage(res: ex.Results) -> dict[str, Any]:
    return {key: {"label": label, **curve_stats(res.paths[key].urgency)}
            for key, label, *_ in ex.COVERAGE_RUNS if key in res.paths}


def alpha(res: ex.Results) -> dict[str, Any]:
    return {"balanced": curve_stats(res.paths[ex.TRACE_HIGH].urgency),
            "no_balance": curve_stats(res.paths[ex.NO_BALANCE].urgency)}


def _sem(x: NDArray[np.float64]) -> float:
    return float(x.std(ddof=1) / np.sqrt(x.shape[0])) if x.shape[0] > 1 else 0.0


def gamma(res: ex.Results, plan: ex.Plan) -> dict[str, Any]:
    """Per M and g_disc: the mean over runs of each run's mean urgency and of its variance over the
    run (MODEL.md §2.2 'Fig. 5 variance'), with standard errors over the runs."""
    out: dict[str, Any] = {}
    for sight in (2, 3):
        rows = []
        for g in ex.GAMMAS:
            us = [ex.gamma_urgency(res.paths, sight, g, s, plan.gamma_slots) for s in range(plan.gamma_runs)]
            means = np.array([u.mean() for u in us])
            variances = np.array([u.var() for u in us])
            rows.append({"g_disc": g, "mean": float(means.mean()), "mean_sem": _sem(means),
                         "var": float(variances.mean()), "var_sem": _sem(variances),
                         "run_means": means.tolist(), "run_vars": variances.tolist()})
        out[f"M{84 * sight}"] = rows
    return out


def replay_stats(r: ex.ReplayOut, arrivals_per_uav: float) -> dict[str, float]:
    q = r.result.mean_queue_bits
    half = q.shape[0] // 2
    return {"mean_buffer_bits": float(q.mean()), "final_buffer_bits": float(q[-1]),
            "slope_last_half_bits_per_slot": slope_per_slot(q[half:]),
            "mean_power_w": float(r.result.weighted_power_w.mean()),
            "arrivals_per_uav_bits_per_slot": arrivals_per_uav}


def arrivals_per_uav(res: ex.Results, trace_key: str) -> float:
    tr = res.paths[trace_key].trace
    assert tr is not None
    return float(tr.collected_bits.mean())


def buffer(res: ex.Results) -> dict[str, Any]:
    arr = arrivals_per_uav(res, ex.TRACE_HIGH)
    out: dict[str, Any] = {}
    for d in (None, *ex.DISTANCES_M):
        where = "gateway" if d is None else f"{d:g}"
        out[where] = {a: replay_stats(res.replays[ex.replay_key(ex.TRACE_HIGH, a, ex.FIG6_V, d)], arr)
                      for a in ex.BUFFER_SCHEMES}
    return out


def power(res: ex.Results) -> dict[str, Any]:
    series = {"maxload_high": (ex.TRACE_HIGH, "maxload"), "proposed_high": (ex.TRACE_HIGH, "lyapunov"),
              "proposed_low": (ex.TRACE_LOW, "lyapunov"), "maxload_low": (ex.TRACE_LOW, "maxload")}
    out: dict[str, Any] = {"V": list(ex.V_GRID)}
    for name, (trace, alloc) in series.items():
        arr = arrivals_per_uav(res, trace)
        out[name] = [replay_stats(res.replays[ex.replay_key(trace, alloc, v, None)], arr) for v in ex.V_GRID]
    return out


def summarize(res: ex.Results, figures: tuple[str, ...], plan: ex.Plan) -> dict[str, Any]:
    out: dict[str, Any] = {"plan": {"quick": plan.quick, "slots": plan.slots, "gamma_slots": plan.gamma_slots,
                                    "gamma_runs": plan.gamma_runs}, "figures": list(figures)}
    if "coverage" in figures:
        out["coverage"] = coverage(res)
    if "alpha" in figures:
        out["alpha"] = alpha(res)
    if "gamma" in figures:
        out["gamma"] = gamma(res, plan)
    if "buffer" in figures:
        out["buffer"] = buffer(res)
    if "power" in figures:
        out["power"] = power(res)
    out["jobs"] = {"paths": {k: {"wall_s": p.wall_s, "train_steps": p.train_steps} for k, p in res.paths.items()},
                   "replays": {k: {"wall_s": r.wall_s} for k, r in res.replays.items()},
                   "pool_wall_s": res.wall_s}
    return out
