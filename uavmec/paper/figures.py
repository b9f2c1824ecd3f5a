"""The paper's figures as PNG files, with units on the axes and the paper's legends (Figs. 4-7)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from uavmec.paper import experiments as ex

SLOT_S = 0.5


def _save(fig: Any, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name


def coverage(out: Path, res: ex.Results) -> str:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for key, label, policy, *_ in ex.COVERAGE_RUNS:
        u = res.paths[key].urgency
        ax.plot(np.arange(u.shape[0]), u, lw=0.9, label=label, ls="--" if policy == "greedy" else "-")
    ax.set_xlabel("system slot t (tau = 0.5 s)")
    ax.set_ylabel("urgency (1/L) sum phi_l (slots)")
    ax.set_yscale("log")
    ax.set_title("Fig. 4a: data-collection urgency")
    ax.legend(fontsize=8)
    return _save(fig, out / "fig4a_coverage.png")


def alpha(out: Path, res: ex.Results) -> str:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for key, label in ((ex.TRACE_HIGH, "with alpha balance (rho_j)"), (ex.NO_BALANCE, "without alpha balance")):
        u = res.paths[key].urgency
        ax.plot(np.arange(u.shape[0]), u, lw=0.9, label=label)
    ax.set_xlabel("system slot t (tau = 0.5 s)")
    ax.set_ylabel("urgency (1/L) sum phi_l (slots)")
    ax.set_title("Fig. 4b: K=9, M=252, with and without the alpha balance")
    ax.legend(fontsize=8)
    return _save(fig, out / "fig4b_alpha.png")


def gamma(out: Path, summary: dict[str, Any]) -> str:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for m, rows in summary["gamma"].items():
        g = [r["g_disc"] for r in rows]
        for ax, what in zip(axes, ("mean", "var"), strict=True):
            ax.errorbar(g, [r[what] for r in rows], yerr=[r[f"{what}_sem"] for r in rows], marker="o", ms=4,
                        capsize=3, label=f"M={m[1:]} (sight {int(m[1:]) // 84} m)")
    runs, slots = summary["plan"]["gamma_runs"], summary["plan"]["gamma_slots"]
    axes[0].set_ylabel(f"mean urgency over {slots} slots (slots)")
    axes[1].set_ylabel(f"variance of urgency over {slots} slots (slots^2)")
    for ax, t in zip(axes, ("a", "b"), strict=True):
        ax.set_xlabel("discount g_disc (paper gamma)")
        ax.set_title(f"Fig. 5{t}: {runs} Monte Carlo runs per point (error bars: 1 s.e.)", fontsize=9)
        ax.legend(fontsize=8)
    return _save(fig, out / "fig5_gamma.png")


LABELS = {"lyapunov": "proposed (Lyapunov)", "even": "even bandwidth a_k = 1/K", "edge": "edge-only",
          "offload": "offload-only", "maxload": "max processing load"}


def buffer(out: Path, res: ex.Results) -> list[str]:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, schemes, t in ((axes[0], ("edge", "offload", "lyapunov"), "a (edge_length2)"),
                           (axes[1], ("lyapunov", "even"), "b (edge_length1)")):
        for a in schemes:
            q = res.replays[ex.replay_key(ex.TRACE_HIGH, a, ex.FIG6_V, None)].result.mean_queue_bits
            ax.plot(np.arange(q.shape[0]), np.maximum(q, 1.0), lw=0.9, label=LABELS[a])
        ax.set_yscale("log")
        ax.set_xlabel("system slot t (tau = 0.5 s)")
        ax.set_ylabel("mean edge buffer (1/K) sum Q_k (bits)")
        ax.set_title(f"Fig. 6{t}: K=9, M=252, V=6e9, gateway distances", fontsize=9)
        ax.legend(fontsize=8)
    names = [_save(fig, out / "fig6_buffer.png")]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    d = np.array(ex.DISTANCES_M)
    for a in ex.BUFFER_SCHEMES:
        y = [res.replays[ex.replay_key(ex.TRACE_HIGH, a, ex.FIG6_V, x)].result.mean_queue_bits.mean() for x in d]
        ax.plot(d, np.maximum(y, 1.0), marker="o", label=LABELS[a])
    ax.set_yscale("log")
    ax.set_xlabel("fixed UAV-cloud distance d_k (m)")
    ax.set_ylabel("mean edge buffer over the run (bits)")
    ax.set_title("Fig. 6 sensitivity: same trace and fading, fixed distances", fontsize=9)
    ax.legend(fontsize=8)
    names.append(_save(fig, out / "fig6_sensitivity.png"))
    return names


def power(out: Path, summary: dict[str, Any]) -> str:
    pw = summary["power"]
    v = pw["V"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    series = (("maxload_high", "max processing load"), ("proposed_high", "proposed, high data rate"),
              ("proposed_low", "proposed, low data rate (lam/2)"), ("maxload_low", "max load, low data rate"))
    for key, label in series:
        axes[0].plot(v, [s["mean_power_w"] for s in pw[key]], marker="o", label=label,
                     ls=":" if key == "maxload_low" else "-")
        axes[1].plot(v, [max(s["mean_buffer_bits"], 1.0) for s in pw[key]], marker="o", label=label,
                     ls=":" if key == "maxload_low" else "-")
    axes[0].set_ylabel("mean power sum_k w_k P_k (W)")
    axes[1].set_ylabel("mean edge buffer (bits)")
    axes[1].set_yscale("log")
    for ax, t in zip(axes, ("a", "b"), strict=True):
        ax.set_xscale("log")
        ax.set_xlabel("V (bits^2/W)")
        ax.set_title(f"Fig. 7{t}: K=9, M=252, gateway distances", fontsize=9)
        ax.legend(fontsize=8)
    return _save(fig, out / "fig7_power.png")
