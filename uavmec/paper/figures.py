"""The paper's figures as PNG files, with units on the axes and the paper's legends (Figs. 4-7).

Every curve over seeds is drawn as the mean over its runs with a 95% confidence band of that mean
(t interval over the runs; no band with one run).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from uavmec.paper import experiments as ex
from uavmec.paper.claims import LEVEL, t_crit

SLOT_S = 0.5
Arr = NDArray[np.float64]


def _save(fig: Any, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name


def mean_band(runs: Arr) -> tuple[Arr, Arr]:
    """runs (n, ...): the mean over the runs and the half-width of its 95% t interval (0 for n = 1)."""
    n = runs.shape[0]
    mean: Arr = runs.mean(0)
    if n < 2:
        return mean, np.zeros_like(mean)
    half: Arr = t_crit(n) * runs.std(0, ddof=1) / np.sqrt(n)
    return mean, half


def _band(ax: Any, x: Any, runs: Arr, label: str, floor: float | None = None, **kw: Any) -> None:
    m, h = mean_band(runs)
    lo, hi = m - h, m + h
    if floor is not None:
        m, lo, hi = np.maximum(m, floor), np.maximum(lo, floor), np.maximum(hi, floor)
    (line,) = ax.plot(x, m, label=label, **kw)
    if runs.shape[0] > 1:
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, lw=0)


def _seeds(res: ex.Results, name: str) -> Arr:
    runs = sorted((k for k in res.paths if k.rsplit("_s", 1)[0] == name), key=lambda k: int(k.rsplit("_s", 1)[1]))
    return np.stack([res.paths[k].urgency for k in runs])


def _n(res: ex.Results, name: str) -> int:
    return int(_seeds(res, name).shape[0])


def coverage(out: Path, res: ex.Results) -> str:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for key, label, policy, *_ in ex.COVERAGE_RUNS:
        u = _seeds(res, key)
        _band(ax, np.arange(u.shape[1]), u, label, lw=0.9, ls="--" if policy == "greedy" else "-")
    ax.set_xlabel("system slot t (tau = 0.5 s)")
    ax.set_ylabel("urgency (1/L) sum phi_l (slots)")
    ax.set_yscale("log")
    ax.set_title(f"Fig. 4a: data-collection urgency, mean of {_n(res, ex.TRACE_HIGH)} seeds "
                 f"({LEVEL:.0%} band)", fontsize=10)
    ax.legend(fontsize=8)
    return _save(fig, out / "fig4a_coverage.png")


def alpha(out: Path, res: ex.Results) -> str:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for key, label in ((ex.TRACE_HIGH, "with alpha balance (rho_j)"), (ex.NO_BALANCE, "without alpha balance")):
        u = _seeds(res, key)
        _band(ax, np.arange(u.shape[1]), u, label, lw=0.9)
    ax.set_xlabel("system slot t (tau = 0.5 s)")
    ax.set_ylabel("urgency (1/L) sum phi_l (slots)")
    ax.set_title(f"Fig. 4b: K=9, M=252, with and without the alpha balance, mean of {_n(res, ex.NO_BALANCE)} "
                 f"seeds ({LEVEL:.0%} band)", fontsize=10)
    ax.legend(fontsize=8)
    return _save(fig, out / "fig4b_alpha.png")


def gamma(out: Path, summary: dict[str, Any]) -> str:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    runs = summary["plan"]["gamma_runs"]
    for m, rows in summary["gamma"].items():
        g = [r["g_disc"] for r in rows]
        for ax, what in zip(axes, ("run_means", "run_vars"), strict=True):
            mean, half = mean_band(np.array([r[what] for r in rows], dtype=np.float64).T)
            ax.errorbar(g, mean, yerr=half, marker="o", ms=4, capsize=3, label=f"M={m[1:]} (sight {int(m[1:]) // 84})")
    slots = summary["plan"]["gamma_slots"]
    axes[0].set_ylabel(f"mean urgency over {slots} slots (slots)")
    axes[1].set_ylabel(f"variance of urgency over {slots} slots (slots^2)")
    for ax, t in zip(axes, ("a", "b"), strict=True):
        ax.set_xlabel("discount g_disc (paper gamma)")
        ax.set_title(f"Fig. 5{t}: mean of {runs} Monte Carlo runs per point (bars: {LEVEL:.0%} CI)", fontsize=9)
        ax.legend(fontsize=8)
    return _save(fig, out / "fig5_gamma.png")


LABELS = {"lyapunov": "proposed (Lyapunov)", "even": "even bandwidth a_k = 1/K", "edge": "edge-only",
          "offload": "offload-only", "maxload": "max processing load"}


def _replays(res: ex.Results, trace: str, alloc: str, v: float, d: float | None) -> list[ex.ReplayOut]:
    out = []
    s = 0
    while (key := ex.replay_key(trace, s, alloc, v, d)) in res.replays:
        out.append(res.replays[key])
        s += 1
    return out


def buffer(out: Path, res: ex.Results) -> list[str]:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    n = len(_replays(res, ex.TRACE_HIGH, "lyapunov", ex.FIG6_V, None))
    for ax, schemes, t in ((axes[0], ("edge", "offload", "lyapunov"), "a (edge_length2)"),
                           (axes[1], ("lyapunov", "even"), "b (edge_length1)")):
        for a in schemes:
            q = np.stack([r.result.mean_queue_bits for r in _replays(res, ex.TRACE_HIGH, a, ex.FIG6_V, None)])
            _band(ax, np.arange(q.shape[1]), q, LABELS[a], floor=1.0, lw=0.9)
        ax.set_yscale("log")
        ax.set_xlabel("system slot t (tau = 0.5 s)")
        ax.set_ylabel("mean edge buffer (1/K) sum Q_k (bits)")
        ax.set_title(f"Fig. 6{t}: K=9, M=252, V=6e9, gateway distances, mean of {n} seeds", fontsize=9)
        ax.legend(fontsize=8)
    names = [_save(fig, out / "fig6_buffer.png")]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    d = np.array(ex.DISTANCES_M)
    for a in ex.BUFFER_SCHEMES:
        y = np.array([[r.result.mean_queue_bits.mean() for r in _replays(res, ex.TRACE_HIGH, a, ex.FIG6_V, x)]
                      for x in d]).T
        mean, half = mean_band(y)
        ax.errorbar(d, np.maximum(mean, 1.0), yerr=half, marker="o", capsize=3, label=LABELS[a])
    ax.set_yscale("log")
    ax.set_xlabel("fixed UAV-cloud distance d_k (m)")
    ax.set_ylabel("mean edge buffer over the run (bits)")
    ax.set_title(f"Fig. 6 sensitivity: same traces and fading, fixed distances, mean of {n} seeds", fontsize=9)
    ax.legend(fontsize=8)
    names.append(_save(fig, out / "fig6_sensitivity.png"))
    return names


def power(out: Path, summary: dict[str, Any]) -> str:
    pw = summary["power"]
    v = np.array(pw["V"], dtype=np.float64)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    series = (("maxload_high", "max processing load"), ("proposed_high", "proposed, high data rate"),
              ("proposed_low", "proposed, low data rate (lam/2)"), ("maxload_low", "max load, low data rate"))
    n = len(pw["proposed_high"][0]["runs"]["mean_power_w"])
    for key, label in series:
        ls = ":" if key == "maxload_low" else "-"
        p = np.array([s["runs"]["mean_power_w"] for s in pw[key]], dtype=np.float64).T
        b = np.array([s["runs"]["mean_buffer_bits"] for s in pw[key]], dtype=np.float64).T
        _band(axes[0], v, p, label, marker="o", ls=ls)
        _band(axes[1], v, b, label, floor=1.0, marker="o", ls=ls)
    axes[0].set_ylabel("mean power sum_k w_k P_k (W)")
    axes[1].set_ylabel("mean edge buffer (bits)")
    axes[1].set_yscale("log")
    for ax, t in zip(axes, ("a", "b"), strict=True):
        ax.set_xscale("log")
        ax.set_xlabel("V (bits^2/W)")
        ax.set_title(f"Fig. 7{t}: K=9, M=252, gateway distances, mean of {n} seeds ({LEVEL:.0%} band)", fontsize=9)
        ax.legend(fontsize=8)
    return _save(fig, out / "fig7_power.png")
