"""Pictures of a run: the final urgency map with the UAVs' trails, and the curves over time.

Each UAV has one colour (`uav_colors`), the same in every picture, and is named by its id 0..K-1 as
in the logs and the CSV columns (x0_m, queue0_bits, ...).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from numpy.typing import NDArray

if TYPE_CHECKING:
    from uavmec.runlog import RunLog

LEGEND_UAVS = 12
"""up to this many UAVs the legends name each one; more are named on the map only."""


def uav_colors(k: int) -> list[Any]:
    """One colour per UAV, by id: tab10 up to 10 UAVs, tab20 up to 20, then hues a golden angle apart
    (neighbouring ids far apart on the wheel)."""
    if k <= 10:
        return [plt.get_cmap("tab10")(i) for i in range(k)]
    if k <= 20:
        return [plt.get_cmap("tab20")(i) for i in range(k)]
    return [plt.get_cmap("hsv")((i * 0.618034) % 1.0) for i in range(k)]


def urgency_map(path: Path, phi_map: NDArray[np.float64], area_m: tuple[float, float], log: RunLog,
                coverage_radius_m: float = 60.0) -> None:
    """Mean staleness phi per map cell at the end, each UAV's trail, start and final position with its
    coverage disc, and a legend saying which is which."""
    w, h = area_m
    colors = uav_colors(log.uavs)
    fig, ax = plt.subplots(figsize=(10, 6.6), dpi=110)
    im = ax.imshow(phi_map.T, origin="lower", extent=(0, w, 0, h), cmap="magma", aspect="equal")
    fig.colorbar(im, ax=ax, label="mean staleness $\\phi$ of the cell's sensors (slots since last collected)",
                 shrink=0.8)
    for k in range(log.uavs):
        c = colors[k]
        xs, ys = log.uav_x_m[:, k], log.uav_y_m[:, k]
        ax.plot(xs, ys, lw=1.1, color=c, alpha=0.9)
        ax.plot(xs[0], ys[0], marker="o", ms=5, color=c, mec="white", mew=0.6, ls="none")
        x, y = xs[-1], ys[-1]
        ax.add_patch(plt.Circle((x, y), coverage_radius_m, fill=False, color=c, lw=1.2, ls="--"))
        ax.plot(x, y, marker="^", ms=9, color=c, mec="black", mew=0.7, ls="none")
        ax.annotate(str(k), (x, y), xytext=(5, 5), textcoords="offset points", color="white", fontsize=8,
                    fontweight="bold")
    kinds = [Line2D([], [], color="0.6", lw=1.1, label="trail (path over the run)"),
             Line2D([], [], color="0.6", marker="o", mec="white", ls="none", label="start"),
             Line2D([], [], color="0.6", marker="^", ms=9, mec="black", ls="none", label="final position (id)"),
             Line2D([], [], color="0.6", lw=1.2, ls="--",
                    label=f"coverage disc at the end (r = {coverage_radius_m:g} m)")]
    per_uav = [Line2D([], [], color=colors[k], lw=2, label=f"UAV {k}") for k in range(min(log.uavs, LEGEND_UAVS))]
    if log.uavs > LEGEND_UAVS:
        per_uav.append(Line2D([], [], color="none", label=f"... UAV {log.uavs - 1} (ids on the map)"))
    ax.legend(handles=kinds + per_uav, loc="upper left", bbox_to_anchor=(1.2, 1.0), fontsize=8, frameon=False,
              title="marks (colour: the UAV)", title_fontsize=8)
    ax.set(xlim=(0, w), ylim=(0, h), xlabel="x (m)", ylabel="y (m)",
           title=f"Urgency map after {log.slots} slots and the UAVs' trails (K = {log.uavs}, ids 0..{log.uavs - 1})")
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def curves(path: Path, log: RunLog, slot_s: float = 0.5) -> None:
    """Urgency, each UAV's edge queue and the fleet's weighted power against time."""
    t = np.arange(log.slots) * slot_s
    colors = uav_colors(log.uavs)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.5), dpi=110, sharex=True)
    axes[0].plot(t, log.urgency, lw=0.8, color="black")
    axes[0].set_ylabel("urgency $(1/L)\\,\\Sigma_l\\,\\phi_l$\n(slots)")
    for k in range(log.uavs):
        axes[1].plot(t, log.queue_bits[:, k] / 1e6, lw=0.6, color=colors[k], alpha=0.8,
                     label=f"UAV {k}" if k < LEGEND_UAVS else None)
    axes[1].plot(t, log.queue_bits.mean(axis=1) / 1e6, lw=1.2, color="black", label="mean")
    axes[1].set_ylabel("edge queue $Q_k$\n(Mbit)")
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    axes[2].plot(t, log.weighted_power_w, lw=0.5, color="tab:green")
    axes[2].set_ylabel("weighted power\n$\\Sigma_k\\, w_k P_k$ (W)")
    axes[2].set_xlabel(f"time (s): system slot $t$ x $\\tau$ = {slot_s:g} s")
    axes[2].text(0.01, 0.95, "$P_k = \\kappa f_k^3$ (computing) $+ p_k$ (transmitting), $w_k = 1/K$",
                 transform=axes[2].transAxes, fontsize=8, va="top",
                 bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none"})
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title("Urgency, edge queues and power over the run")
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
