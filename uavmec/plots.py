"""Pictures of a run: the final urgency map with the UAVs' trails, and the curves over time."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from uavmec.runlog import RunLog


def urgency_map(path: Path, phi_map: NDArray[np.float64], area_m: tuple[float, float], log: RunLog,
                coverage_radius_m: float = 60.0) -> None:
    """Mean staleness phi per map cell at the end, the UAV trails and their final coverage discs."""
    w, h = area_m
    fig, ax = plt.subplots(figsize=(9, 6.3), dpi=110)
    im = ax.imshow(phi_map.T, origin="lower", extent=(0, w, 0, h), cmap="magma", aspect="equal")
    fig.colorbar(im, ax=ax, label="mean staleness $\\phi$ of the cell's sensors (slots)")
    for k in range(log.uavs):
        ax.plot(log.uav_x_m[:, k], log.uav_y_m[:, k], lw=1.0, color="cyan", alpha=0.8)
        x, y = log.uav_x_m[-1, k], log.uav_y_m[-1, k]
        ax.add_patch(plt.Circle((x, y), coverage_radius_m, fill=False, color="white", lw=1.0))
        ax.plot(x, y, marker="^", color="white", ms=7)
        ax.annotate(str(k + 1), (x, y), xytext=(4, 4), textcoords="offset points", color="white", fontsize=8)
    ax.set(xlim=(0, w), ylim=(0, h), xlabel="x (m)", ylabel="y (m)",
           title=f"Urgency map after {log.slots} slots, UAV trails (K = {log.uavs})")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def curves(path: Path, log: RunLog, slot_s: float = 0.5) -> None:
    """Urgency, mean edge queue and weighted power against time."""
    t = np.arange(log.slots)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), dpi=110, sharex=True)
    axes[0].plot(t, log.urgency, lw=0.8)
    axes[0].set_ylabel("urgency (slots)")
    axes[1].plot(t, log.queue_bits.mean(axis=1), lw=0.8, color="tab:orange")
    axes[1].set_ylabel("mean edge queue (bits)")
    axes[2].plot(t, log.weighted_power_w, lw=0.5, color="tab:green")
    axes[2].set_ylabel("$\\sum_k w_k P_k$ (W)")
    axes[2].set_xlabel(f"system slot ({slot_s} s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title("Urgency, edge buffer and power over the run")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
