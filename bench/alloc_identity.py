"""Bit-identity harness for the allocator: record real `allocate` calls, then check a changed allocator
against them byte for byte.

`record` runs whole simulations (random and greedy paths, K = 3, 9, 32) and stores every call of
`core.lyapunov.allocate` there (inputs, and outputs as produced by the code of the time) in one .npz;
`check` feeds the recorded inputs to the current `allocate` and compares every output array as bytes,
and objective, rounds and mu exactly. A speed-up of the allocator must print 0 mismatches: the paper's
stores and the lock-step = sim guarantee rest on exact floats. Run both under the same pinned float
environment (docs/MODEL.md "floats"; `UAVMEC_PORTABLE_FLOATS=1`), since SIMD kernels differ in the last bits.

    python bench/alloc_identity.py record runs/alloc-trace.npz
    python bench/alloc_identity.py check runs/alloc-trace.npz
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import core.lyapunov as lyap
from core.config import Scenario
from uavmec.engine import RunOptions, run
from uavmec.options import PolicyName

RUNS: tuple[tuple[PolicyName, int, int], ...] = (
    ("random", 9, 3000), ("greedy", 9, 2000), ("random", 3, 2000), ("random", 32, 600))
"""(policy, K, slots) of the recorded simulations, seed 0 (greedy reaches other queue regimes than random)."""
FIELDS = ("f_hz", "p_w", "share")


def record(path: Path) -> None:
    calls: list[dict[str, Any]] = []
    original = lyap.ALLOCATORS["lyapunov"]

    def spy(queue_bits: Any, gain: Any, V: float = 6e9, **kw: Any) -> lyap.SlotAllocation:
        out = original(queue_bits, gain, V, **kw)
        calls.append({"q": np.array(queue_bits, dtype=np.float64), "g": np.array(gain, dtype=np.float64), "V": V,
                      "w": np.array(kw["weights"], dtype=np.float64), "control": kw["control"],
                      "compute": kw["compute"], "radio": kw["radio"], "slot_s": kw["slot_s"], "out": out})
        return out

    lyap.ALLOCATORS["lyapunov"] = spy
    try:
        for policy, k, slots in RUNS:
            scn = Scenario().with_(fleet={"count": k}, seed=0)
            n0 = len(calls)
            run(scn, RunOptions(slots=slots, policy=policy, alloc="lyapunov", progress=False))
            print(f"{policy} K={k} {slots} slots: {len(calls) - n0} allocate calls", flush=True)
    finally:
        lyap.ALLOCATORS["lyapunov"] = original
    ks = {c["q"].shape[0] for c in calls}
    arrays: dict[str, Any] = {}
    for k in sorted(ks):
        sel = [c for c in calls if c["q"].shape[0] == k]
        arrays[f"k{k}_q"] = np.stack([c["q"] for c in sel])
        arrays[f"k{k}_g"] = np.stack([c["g"] for c in sel])
        arrays[f"k{k}_w"] = np.stack([c["w"] for c in sel])
        arrays[f"k{k}_V"] = np.array([c["V"] for c in sel])
        for f in FIELDS:
            arrays[f"k{k}_{f}"] = np.stack([getattr(c["out"], f) for c in sel])
        arrays[f"k{k}_objective"] = np.array([c["out"].objective for c in sel])
        arrays[f"k{k}_rounds"] = np.array([c["out"].rounds for c in sel])
        arrays[f"k{k}_mu"] = np.array([c["out"].mu for c in sel])
    first = calls[0]
    if any(c["control"] != first["control"] or c["compute"] != first["compute"] or c["radio"] != first["radio"]
           or c["slot_s"] != first["slot_s"] for c in calls):
        sys.exit("the recorded runs used different allocator parameters; this harness stores one set")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, ks=np.array(sorted(ks)), **arrays)
    print(f"{len(calls)} calls -> {path}")


def check(path: Path) -> int:
    if not path.is_file():
        sys.exit(f"{path}: no such trace; make one with `python bench/alloc_identity.py record {path}`")
    with np.load(path) as npz:
        data = {name: npz[name] for name in npz.files}  # NpzFile decompresses on every access
    scn = Scenario()
    bad = total = 0
    per_k: list[str] = []
    for k in data["ks"]:
        q, g, w, V = data[f"k{k}_q"], data[f"k{k}_g"], data[f"k{k}_w"], data[f"k{k}_V"]
        t0 = time.process_time()
        outs = [lyap.allocate(q[i], g[i], float(V[i]), weights=w[i], compute=scn.compute, radio=scn.radio,
                              slot_s=scn.slot_s, control=scn.lyapunov) for i in range(q.shape[0])]
        per_k.append(f"K={k} {1e3 * (time.process_time() - t0) / q.shape[0]:.3f}")
        for i, out in enumerate(outs):
            same = (all(np.asarray(getattr(out, f)).tobytes() == data[f"k{k}_{f}"][i].tobytes() for f in FIELDS)
                    and out.objective == data[f"k{k}_objective"][i] and out.rounds == data[f"k{k}_rounds"][i]
                    and out.mu == data[f"k{k}_mu"][i])
            total += 1
            if not same:
                bad += 1
                if bad <= 5:
                    print(f"K={k} call {i}: differs (share {out.share} vs {data[f'k{k}_share'][i]})")
    print(f"{bad} mismatches of {total} recorded calls; ms CPU per call: {', '.join(per_k)}")
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=("record", "check"))
    ap.add_argument("trace", type=Path)
    args = ap.parse_args()
    if args.mode == "record":
        record(args.trace)
        return 0
    return check(args.trace)


if __name__ == "__main__":
    sys.exit(main())
