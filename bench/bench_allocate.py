"""Benchmark of the per-slot allocator `core.lyapunov.allocate` against a cvxpy solve of P3-B.

Realistic instances (MODEL.md §1.10, §2.1): queues Q_k ~ U[0, 2e6] bits, gains Gamma_k = gam_k g0 (d0/d)^4
with gam_k ~ Exp(1) and d ~ U[50, 400] m, V = 6e9. Prints the median over instances of the wall time
of `allocate` (best of 3 calls per instance) for K = 9 and K = 1000 (targets: <= 1 ms and <= 50 ms)
and the speed ratio to the cvxpy (CLARABEL) solve of the same instances, both the whole
`Problem.solve()` and the time inside CLARABEL alone, with the P2-B objective gap between the two.

K = 1000 uses bw_floor = 1e-4: with the default 1e-3, K eps_bw = 1 pins every share to the floor
and the problem is trivial.

    python bench/bench_allocate.py [--instances N] [--cvxpy-instances M]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings

import numpy as np

from core.config import Compute, Radio
from core.lyapunov import allocate, optimal_frequency, p2b_objective

TARGET_MS = {9: 1.0, 1000: 50.0}


def instances(rng: np.random.Generator, k: int, n: int, radio: Radio) -> list[tuple[np.ndarray, np.ndarray]]:
    """n instances (Q bits, Gamma linear), each shape (k,)."""
    out = []
    for _ in range(n):
        q = rng.uniform(0.0, 2e6, k)
        d = rng.uniform(50.0, 400.0, k)
        g = rng.standard_exponential(k) * radio.g0 * (radio.d0_m / d) ** radio.path_loss_exp
        out.append((q, g))
    return out


def cvxpy_solve(q: np.ndarray, g: np.ndarray, V: float, radio: Radio, compute: Compute,
                slot_s: float) -> tuple[float, float, float]:
    """(P2-B objective, seconds in `solve()`, seconds inside CLARABEL) of the cvxpy route.

    f closed form; (p, a) from CLARABEL on P3-B as an exponential cone, a exp(r/a) <= a + c y with
    y = p/P_max and c = Gamma P_max/(N0 W), both sides divided by max(c, 1) for conditioning, at
    tolerance 1e-10. CLARABEL stalls on some K = 1000 instances unless the objective is scaled up,
    so a few objective scalings are tried in turn; the times are those of the attempt that
    succeeded (nan objective if none did).
    """
    import cvxpy as cp

    k = q.shape[0]
    w = np.full(k, 1.0 / k)
    A = q * radio.bandwidth_hz * slot_s / np.log(2.0)
    c = g / (radio.noise_w_per_hz * radio.bandwidth_hz) * radio.p_max_w
    lam_p = V * w * radio.p_max_w
    kap = np.maximum(c, 1.0)
    base = max(float(A.max()), float(lam_p.max()), 1.0)
    a, y, r = cp.Variable(k), cp.Variable(k), cp.Variable(k)
    cons = [cp.constraints.ExpCone(r - cp.multiply(np.log(kap), a), a,
                                   cp.multiply(1.0 / kap, a) + cp.multiply(c / kap, y)),
            cp.sum(a) <= 1, a >= radio.bw_floor, y >= 0, y <= 1]
    for mult in (1.0, float(k), 100.0):
        prob = cp.Problem(cp.Minimize(cp.sum(cp.multiply(-A * (mult / base), r)
                                             + cp.multiply(lam_p * (mult / base), y))), cons)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        except cp.error.SolverError:
            continue
        dt = time.perf_counter() - t0
        f = optimal_frequency(q, V, compute=compute, slot_s=slot_s)
        p = np.clip(np.asarray(y.value), 0.0, 1.0) * radio.p_max_w
        share = np.maximum(np.asarray(a.value), radio.bw_floor)
        obj = p2b_objective((f, p, share), q, g, V, compute=compute, radio=radio, slot_s=slot_s)
        return obj, dt, float(prob.solver_stats.solve_time or math.nan)
    return math.nan, math.nan, math.nan


def bench(k: int, n: int, n_cvx: int, seed: int) -> None:
    radio = Radio() if k * Radio().bw_floor < 1.0 else Radio(bw_floor=1e-4)
    compute = Compute()
    V, slot_s = 6e9, 0.5
    rng = np.random.default_rng(seed)
    cases = instances(rng, k, n, radio)
    for q, g in cases[:3]:  # warm-up
        allocate(q, g, V, radio=radio)
    times, rounds = [], []
    for q, g in cases:
        best = math.inf
        for _ in range(3):  # best of 3 per instance: other processes share the 2 cores
            t0 = time.perf_counter()
            alloc = allocate(q, g, V, radio=radio)
            best = min(best, time.perf_counter() - t0)
        times.append(best)
        rounds.append(alloc.rounds)
    med = statistics.median(times) * 1e3
    verdict = "ok" if med <= TARGET_MS[k] else "MISSED"
    print(f"K={k:5d}  allocate median {med:8.3f} ms  (p90 {np.percentile(times, 90) * 1e3:.3f} ms, "
          f"target {TARGET_MS[k]:g} ms: {verdict}); rounds median {statistics.median(rounds):g}, "
          f"max {max(rounds)}; {n} instances, bw_floor {radio.bw_floor:g}")
    if n_cvx <= 0:
        return
    cvx_t, inner_t, ours_t, gaps = [], [], [], []
    for i, (q, g) in enumerate(cases[:n_cvx]):
        obj, dt, inner = cvxpy_solve(q, g, V, radio, compute, slot_s)
        if not math.isfinite(obj):
            continue
        cvx_t.append(dt)
        inner_t.append(inner)
        ours_t.append(times[i])
        gaps.append((allocate(q, g, V, radio=radio).objective - obj) / abs(obj))
    if not gaps:
        print("         cvxpy: CLARABEL failed on every instance")
        return
    med_cvx, med_inner, med_ours = (statistics.median(x) for x in (cvx_t, inner_t, ours_t))
    print(f"         cvxpy solve() median {med_cvx * 1e3:9.2f} ms (CLARABEL itself {med_inner * 1e3:.2f} ms): "
          f"allocate is {med_cvx / med_ours:,.1f}x faster ({med_inner / med_ours:,.1f}x vs the solver alone); "
          f"P2-B gap (ours - cvxpy)/|cvxpy| in [{min(gaps):.1e}, {max(gaps):.1e}] over {len(gaps)} "
          f"instances ({n_cvx - len(gaps)} where CLARABEL failed)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instances", type=int, default=300)
    ap.add_argument("--cvxpy-instances", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    for k in (9, 1000):
        n = args.instances if k < 100 else max(args.instances // 10, 5)
        bench(k, n, min(args.cvxpy_instances, n), args.seed)


if __name__ == "__main__":
    main()
