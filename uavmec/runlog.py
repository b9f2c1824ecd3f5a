"""Per-slot record of a run and the files made from it: summary.json, timeseries.csv, pictures.

The engine, the distributed launcher and the MCAP report all fill a `RunLog` and call
`write_outputs`, so their files have one format.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from core.arrays import FloatArray
from core.books import Books
from core.choices import LEARNED_POLICIES, AllocatorName, PolicyName
from core.config import Scenario


class _Alloc(Protocol):
    @property
    def f_hz(self) -> FloatArray: ...
    @property
    def p_w(self) -> FloatArray: ...
    @property
    def share(self) -> FloatArray: ...


EDGE_FIELDS = ("queue_bits", "power_w", "weighted_power_w", "f_hz", "p_w", "share")
"""The fields `RunLog.record_edge` fills; the path layer never reads them."""


@dataclass
class RunLog:
    """Arrays over slots t (first axis, T) and UAVs k (second axis, K)."""

    urgency: FloatArray
    """(T,) (1/L) sum phi after slot t."""
    uav_x_m: FloatArray
    """(T, K) ground position the sensors saw in slot t."""
    uav_y_m: FloatArray
    action: NDArray[np.int64]
    """(T, K) the path-step action in force during slot t."""
    queue_bits: NDArray[np.int64]
    """(T, K) Q_k(t + 1), after slot t's service."""
    power_w: FloatArray
    """(T, K) P_k(t) = kappa f^3 + p_tm."""
    weighted_power_w: FloatArray
    """(T,) sum_k w_k P_k(t)."""
    collected_bits: NDArray[np.int64]
    """(T, K) A_u,k(t)."""
    gain: FloatArray
    """(T, K) Gamma_k(t)."""
    f_hz: FloatArray
    p_w: FloatArray
    share: FloatArray

    @classmethod
    def empty(cls, slots: int, k: int) -> RunLog:
        def f2() -> FloatArray:
            return np.zeros((slots, k))

        return cls(np.zeros(slots), f2(), f2(), np.zeros((slots, k), dtype=np.int64),
                   np.zeros((slots, k), dtype=np.int64), f2(), np.zeros(slots), np.zeros((slots, k), dtype=np.int64),
                   f2(), f2(), f2(), f2())

    @property
    def slots(self) -> int:
        return int(self.urgency.shape[0])

    @property
    def uavs(self) -> int:
        return int(self.uav_x_m.shape[1])

    def record_path(self, t: int, urgency: float, uav_xy: FloatArray, actions: NDArray[np.int64],
                    collected_bits: NDArray[np.int64], gain: FloatArray) -> None:
        """Slot t's path layer: what the sensors, the planners and the channel did."""
        self.urgency[t] = urgency
        self.uav_x_m[t] = uav_xy[:, 0]
        self.uav_y_m[t] = uav_xy[:, 1]
        self.action[t] = actions
        self.collected_bits[t] = collected_bits
        self.gain[t] = gain

    def record_edge(self, t: int, queue_bits: NDArray[np.int64], power_w: FloatArray, weights: FloatArray,
                    alloc: _Alloc) -> None:
        """Slot t's edge layer (`EDGE_FIELDS`): the allocation and the queues it left."""
        self.queue_bits[t] = queue_bits
        self.power_w[t] = power_w
        self.weighted_power_w[t] = float(np.dot(weights, power_w))
        self.f_hz[t] = alloc.f_hz
        self.p_w[t] = alloc.p_w
        self.share[t] = alloc.share

    def edge_arrays(self) -> dict[str, NDArray[Any]]:
        return {name: getattr(self, name) for name in EDGE_FIELDS}

    def take_edge(self, arrays: dict[str, NDArray[Any]]) -> None:
        """The edge layer's fields from another log of the same run (`edge_arrays`)."""
        for name in EDGE_FIELDS:
            getattr(self, name)[...] = arrays[name]

    def truncated(self, slots: int) -> RunLog:
        """The first `slots` slots (a run stopped early)."""
        return RunLog(**{f.name: getattr(self, f.name)[:slots] for f in fields(self)})

    def save_npz(self, path: Path) -> None:
        np.savez_compressed(path, **{f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def load_npz(cls, path: Path) -> RunLog:
        with np.load(path) as data:
            return cls(**{f.name: data[f.name] for f in fields(cls)})


def run_identity(scn: Scenario, policy: PolicyName, alloc: AllocatorName, learn: bool) -> dict[str, Any]:
    """What a run is, as summary.json opens (the same for `sim`, `up` and a report of a recording)."""
    return {"seed": scn.seed, "policy": policy, "alloc": alloc, "V": scn.lyapunov.V,
            "discount": scn.learning.discount, "sight_m": scn.learning.sight_m,
            "alpha_balance": scn.learning.alpha_balance, "learn": learn and policy in LEARNED_POLICIES}


def distributed_identity(scn: Scenario, policy: PolicyName, alloc: AllocatorName, learn: bool, mode: str,
                         run_id: str) -> dict[str, Any]:
    """`run_identity` of a distributed run (`up` live, or `report` from its recording)."""
    return {**run_identity(scn, policy, alloc, learn), "runtime": "distributed", "mode": mode, "run_id": run_id}


def summarize(log: RunLog, books: Books, meta: dict[str, Any], wall_s: float) -> dict[str, Any]:
    """The numbers of summary.json (MODEL.md §1.6 urgency, §1.10 buffer and power metrics, the books)."""
    half = log.slots // 2
    first = log.urgency[: min(2000, log.slots)]
    out: dict[str, Any] = {
        "mean_urgency": float(log.urgency.mean()),
        "std_urgency": float(log.urgency.std()),
        "mean_urgency_second_half": float(log.urgency[half:].mean()),
        "std_urgency_first_2000": float(first.std()),
        "final_urgency": float(log.urgency[-1]),
        "mean_queue_bits": float(log.queue_bits.mean()),
        "final_mean_queue_bits": float(log.queue_bits[-1].mean()),
        "mean_power_w": float(log.weighted_power_w.mean()),
        "collected_bits": int(log.collected_bits.sum()),
        "generated_bits": books.generated_bits,
        "sensor_buffer_bits": books.sensor_buffer_bits,
        "queue_bits_end": books.queue_bits,
        "processed_bits": books.processed_bits,
        "offloaded_bits": books.offloaded_bits,
        "books_balanced": books.balanced,
        "slots": log.slots,
        "uavs": log.uavs,
    }
    out.update(meta)
    out["wall_s"] = wall_s
    out["slots_per_s"] = log.slots / wall_s if wall_s > 0 else math.inf
    return out


def strict(value: Any) -> Any:
    """`value` with every non-finite float (NaN, inf) as None, so it is strict JSON (RFC 8259: jq,
    JavaScript and most parsers refuse a bare NaN); numpy scalars become Python numbers."""
    if isinstance(value, dict):
        return {str(k): strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def json_text(value: Any, **kw: Any) -> str:
    """The one way run files (summary.json) are written: `strict`, then json.dumps(allow_nan=False)."""
    return json.dumps(strict(value), allow_nan=False, **kw)


WALL_CLOCK_KEYS = ("wall_s", "slots_per_s")
"""summary.json keys that differ between otherwise identical runs."""


def write_timeseries(log: RunLog, path: Path) -> None:
    """timeseries.csv: slot, urgency, mean queue, weighted power, then per UAV x, y, queue, action."""
    k = log.uavs
    head = ["slot", "urgency", "mean_queue_bits", "weighted_power_w"]
    for i in range(k):
        head += [f"x{i}_m", f"y{i}_m", f"queue{i}_bits", f"action{i}"]
    per_uav = np.stack([log.uav_x_m, log.uav_y_m, log.queue_bits.astype(np.float64),
                        log.action.astype(np.float64)], axis=2).reshape(log.slots, 4 * k)
    cols = np.column_stack([np.arange(log.slots), log.urgency, log.queue_bits.mean(axis=1), log.weighted_power_w,
                            per_uav])
    fmt = ["%d", "%.17g", "%.17g", "%.17g"] + ["%.17g", "%.17g", "%d", "%d"] * k
    np.savetxt(path, cols, fmt=fmt, delimiter=",", header=",".join(head), comments="")


def write_outputs(out_dir: Path, log: RunLog, summary: dict[str, Any], urgency_map: FloatArray,
                  area_m: tuple[float, float], *, pictures: bool = True) -> None:
    """summary.json, timeseries.csv, urgency_map.npz and (optionally) the PNG pictures."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json_text(summary, indent=2, sort_keys=True) + "\n")
    write_timeseries(log, out_dir / "timeseries.csv")
    np.savez_compressed(out_dir / "urgency_map.npz", phi=urgency_map, area_m=np.array(area_m))
    if pictures:
        from uavmec import plots  # matplotlib only when pictures are wanted

        plots.urgency_map(out_dir / "urgency_map.png", urgency_map, area_m, log)
        plots.curves(out_dir / "curves.png", log)
