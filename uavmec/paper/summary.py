"""The numbers each figure and claim uses, as plain JSON-able data (what results.json holds).

Claims are decided from these numbers alone (`uavmec.paper.claims`), so results.json is enough to
re-check every verdict. Every curve statistic is kept per run (seed), under "runs": the claims'
confidence intervals are over those runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavmec.paper import experiments as ex

EARLY_FRACTION = 0.2
"""Early window for "fluctuates early" (C5): the first 20% of the run (2000 of 10000 slots, MODEL.md §2.2)."""


def slope_per_slot(y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares slope of y (..., T) over its slot index, per slot (0 for T < 2)."""
    n = y.shape[-1]
    if n < 2:
        return np.zeros(y.shape[:-1])
    t = np.arange(n, dtype=np.float64) - (n - 1) / 2
    out: NDArray[np.float64] = (y @ t) / float(t @ t)
    return out


def curve_stats(u: NDArray[np.float64]) -> dict[str, Any]:
    """Mean and fluctuation (std over the window, MODEL.md §2.2 'stability') of urgency curves u (..., T)."""
    n_early = max(2, round(EARLY_FRACTION * u.shape[-1]))
    half = u.shape[-1] // 2
    return {"mean": u.mean(-1), "std": u.std(-1), "std_early": u[..., :n_early].std(-1),
            "std_late": u[..., n_early:].std(-1), "mean_second_half": u[..., half:].mean(-1),
            "slope_second_half_per_slot": slope_per_slot(u[..., half:]), "final": u[..., -1]}


def _runs(stats: dict[str, Any]) -> dict[str, list[float]]:
    return {k: np.asarray(v, dtype=np.float64).tolist() for k, v in stats.items()}


def _seed_curves(res: ex.Results, name: str, seeds: int) -> NDArray[np.float64]:
    return np.stack([res.paths[ex.run_key(name, s)].urgency for s in range(seeds)])


def coverage(res: ex.Results, plan: ex.Plan) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, label, *_ in ex.COVERAGE_RUNS:
        u = _seed_curves(res, name, plan.seeds)
        out[name] = {"label": label, "slots": u.shape[1], "runs": _runs(curve_stats(u))}
    return out


def alpha(res: ex.Results, plan: ex.Plan) -> dict[str, Any]:
    n = plan.slots
    early = max(2, round(EARLY_FRACTION * n))
    return {"early_slots": early,
            "balanced": {"runs": _runs(curve_stats(_seed_curves(res, ex.TRACE_HIGH, plan.seeds)))},
            "no_balance": {"runs": _runs(curve_stats(_seed_curves(res, ex.NO_BALANCE, plan.seeds)))}}


def _sem(x: NDArray[np.float64]) -> float:
    return float(x.std(ddof=1) / np.sqrt(x.shape[0])) if x.shape[0] > 1 else 0.0


def gamma(res: ex.Results, plan: ex.Plan) -> dict[str, Any]:
    """Per M and g_disc: the mean over runs of each run's mean urgency and of its variance over the
    run (MODEL.md §2.2 'Fig. 5 variance'), with standard errors over the runs; run r has seed r."""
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


def replay_stats(rs: list[ex.ReplayOut], arrivals_per_uav: list[float]) -> dict[str, Any]:
    """Per seed: the replay of seed s's trace."""
    q = np.stack([r.result.mean_queue_bits for r in rs])
    half = q.shape[1] // 2
    return {"runs": _runs({"mean_buffer_bits": q.mean(-1), "final_buffer_bits": q[:, -1],
                           "slope_last_half_bits_per_slot": slope_per_slot(q[:, half:]),
                           "mean_power_w": np.array([r.result.weighted_power_w.mean() for r in rs]),
                           "arrivals_per_uav_bits_per_slot": np.array(arrivals_per_uav)})}


def arrivals_per_uav(res: ex.Results, trace: str, seeds: int) -> list[float]:
    out = []
    for s in range(seeds):
        tr = res.paths[ex.run_key(trace, s)].trace
        assert tr is not None
        out.append(float(tr.collected_bits.mean()))
    return out


def buffer(res: ex.Results, plan: ex.Plan) -> dict[str, Any]:
    arr = arrivals_per_uav(res, ex.TRACE_HIGH, plan.seeds)
    out: dict[str, Any] = {}
    for d in (None, *ex.DISTANCES_M):
        where = "gateway" if d is None else f"{d:g}"
        out[where] = {a: replay_stats([res.replays[ex.replay_key(ex.TRACE_HIGH, s, a, ex.FIG6_V, d)]
                                       for s in range(plan.seeds)], arr) for a in ex.BUFFER_SCHEMES}
    return out


POWER_SERIES = {"maxload_high": (ex.TRACE_HIGH, "maxload"), "proposed_high": (ex.TRACE_HIGH, "lyapunov"),
                "proposed_low": (ex.TRACE_LOW, "lyapunov"), "maxload_low": (ex.TRACE_LOW, "maxload")}


def power(res: ex.Results, plan: ex.Plan) -> dict[str, Any]:
    out: dict[str, Any] = {"V": list(ex.V_GRID)}
    for name, (trace, alloc) in POWER_SERIES.items():
        arr = arrivals_per_uav(res, trace, plan.seeds)
        out[name] = [replay_stats([res.replays[ex.replay_key(trace, s, alloc, v, None)] for s in range(plan.seeds)],
                                  arr) for v in ex.V_GRID]
    return out


def summarize(res: ex.Results, figures: tuple[str, ...], plan: ex.Plan,
              invocations: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Everything results.json holds. `invocations`: the store's recorded ones; its pool wall time and jobs
    computed are then theirs in sum (a rerender computes nothing), otherwise this run's."""
    out: dict[str, Any] = {"format": 2, "plan": plan.as_dict(), "figures": list(figures)}
    if "coverage" in figures:
        out["coverage"] = coverage(res, plan)
    if "alpha" in figures:
        out["alpha"] = alpha(res, plan)
    if "gamma" in figures:
        out["gamma"] = gamma(res, plan)
    if "buffer" in figures:
        out["buffer"] = buffer(res, plan)
    if "power" in figures:
        out["power"] = power(res, plan)
    work = ({"pool_wall_s": sum(r["wall_s"] for r in invocations), "computed": sum(r["computed"] for r in invocations),
             "invocations": len(invocations)} if invocations else {"pool_wall_s": res.wall_s, "computed": res.computed})
    out["jobs"] = {"paths": {k: {"wall_s": p.wall_s, "cpu_s": p.cpu_s, "train_steps": p.train_steps}
                             for k, p in res.paths.items()},
                   "replays": {k: {"wall_s": r.wall_s, "cpu_s": r.cpu_s} for k, r in res.replays.items()}, **work}
    return out


# ---------------------------------------------------------------------------------------------
# results.json written before per-run statistics (format 1: one seed, scalars)


def _wrap(stats: dict[str, Any], keep: tuple[str, ...] = ()) -> dict[str, Any]:
    runs = {k: [float(v)] for k, v in stats.items() if isinstance(v, (int, float)) and k not in keep}
    return {k: stats[k] for k in keep if k in stats} | {"runs": runs}


def upgrade(summ: dict[str, Any]) -> dict[str, Any]:
    """A format-1 results.json (one seed, a scalar per statistic) in today's form: every statistic a
    list of one run."""
    if summ.get("format", 1) >= 2:
        return summ
    out = dict(summ)
    out["format"] = 2
    out["plan"] = {"seeds": 1, **summ["plan"]}
    if "coverage" in summ:
        out["coverage"] = {k: _wrap(v, ("label", "slots")) for k, v in summ["coverage"].items()}
    if "alpha" in summ:
        al = summ["alpha"]
        out["alpha"] = {"early_slots": al["balanced"].get("early_slots", 0),
                        "balanced": _wrap(al["balanced"]), "no_balance": _wrap(al["no_balance"])}
    if "buffer" in summ:
        out["buffer"] = {w: {a: _wrap(s) for a, s in row.items()} for w, row in summ["buffer"].items()}
    if "power" in summ:
        out["power"] = {k: (v if k == "V" else [_wrap(s) for s in v]) for k, v in summ["power"].items()}
    return out
