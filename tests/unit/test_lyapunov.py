"""The per-slot allocator P2-B and the baselines (core.lyapunov), checked against independent solvers.

* P3-A (f*) and P3-C (p*) closed forms against a bounded 1-D numeric minimisation;
* psi^{-1} (the Lambert-W stationary point) against 40-digit arithmetic;
* P3-D (a for fixed p) and the whole allocation against cvxpy (CLARABEL, exponential cone) on more
  than 200 instances, edge cases included: relative P2-B gap <= 1e-6, constraints to 1e-9, and the
  allocator's own duality certificate;
* feasibility and optimality properties on hypothesis-generated instances;
* the baselines' definitions, the MODEL.md §4 numbers, and input validation.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import minimize_scalar

from core.channel import offload_bits
from core.config import Compute, Lyapunov, Radio
from core.edge import compute_power_w, process_bits
from core.lyapunov import (
    ALLOCATORS,
    SlotAllocation,
    allocate,
    allocate_edge_only,
    allocate_even,
    allocate_max_load,
    allocate_offload_only,
    optimal_frequency,
    optimal_power,
    optimal_share,
    p2b_lower_bound,
    p2b_objective,
)

COMPUTE = Compute()
RADIO = Radio()
TAU = 0.5
V0 = 6e9
N0W = RADIO.noise_w_per_hz * RADIO.bandwidth_hz

GAP_TOL = 1e-6       # relative P2-B gap against cvxpy (the brief's bound; never loosened)
FEAS_TOL = 1e-9      # constraint satisfaction
CERT_TOL = 1e-9      # allocator's own duality certificate, relative


def gains_at(distance_m: np.ndarray | float, fading: np.ndarray | float = 1.0) -> np.ndarray:
    """Gamma = gam g0 (d0/d)^n_pl (MODEL.md §1.10)."""
    d = np.asarray(distance_m, dtype=float)
    return np.asarray(fading) * RADIO.g0 * (RADIO.d0_m / d) ** RADIO.path_loss_exp


# ---------------------------------------------------------------------------------------------
# The independent reference: f by the printed formula, (p, a) by cvxpy on P3-B


def ref_frequency(q: np.ndarray, V: float, w: np.ndarray, compute: Compute = COMPUTE) -> np.ndarray:
    """Paper eq. (fopt), written out again here."""
    with np.errstate(divide="ignore"):
        f = np.sqrt(TAU * q / (3 * compute.cycles_per_bit * w * compute.kappa * V))
    return np.minimum(compute.f_max_hz, np.nan_to_num(f, nan=0.0, posinf=compute.f_max_hz))


def _cvx_p3b(q: np.ndarray, g: np.ndarray, V: float, w: np.ndarray, radio: Radio,
             tol: float) -> tuple[np.ndarray, np.ndarray]:
    """P3-B by CLARABEL. Variables: a, y = p/P_max in [0, 1] and r_k <= a ln(1 + c y/a), c = b P_max.

    The rate is written as an exponential cone a exp(r/a) <= a + c y; for conditioning both sides
    are divided by kap = max(c, 1) (r shifted by a ln kap), so the cone's third argument stays O(1)
    however strong the channel (the substitution x = c p of MODEL.md §1.11, normalised).
    """
    k = q.shape[0]
    A = q * radio.bandwidth_hz * TAU / math.log(2.0)
    c = g / (radio.noise_w_per_hz * radio.bandwidth_hz) * radio.p_max_w
    lam_p = V * w * radio.p_max_w
    kap = np.maximum(c, 1.0)
    scale = max(float(A.max()), float(lam_p.max()), 1.0)
    a, y, r = cp.Variable(k), cp.Variable(k), cp.Variable(k)
    cons = [cp.constraints.ExpCone(r - cp.multiply(np.log(kap), a), a,
                                   cp.multiply(1.0 / kap, a) + cp.multiply(c / kap, y)),
            cp.sum(a) <= 1, a >= radio.bw_floor, y >= 0, y <= 1]
    prob = cp.Problem(cp.Minimize(cp.sum(cp.multiply(-A / scale, r) + cp.multiply(lam_p / scale, y))), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(solver="CLARABEL", tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol, tol_ktratio=tol,
                   max_iter=500)
    share = np.maximum(np.asarray(a.value, dtype=float), radio.bw_floor)
    power = np.clip(np.asarray(y.value, dtype=float), 0.0, 1.0) * radio.p_max_w
    return share, power


def reference_objective(q: np.ndarray, g: np.ndarray, V: float, w: np.ndarray, radio: Radio = RADIO,
                        compute: Compute = COMPUTE) -> float:
    """P2-B value of the independent solution (f from the formula, (p, a) from cvxpy)."""
    for tol in (1e-10, 1e-8):  # the tight solve first; a looser one only if CLARABEL gives up
        try:
            share, power = _cvx_p3b(q, g, V, w, radio, tol)
            break
        except cp.error.SolverError:
            continue
    else:  # pragma: no cover - would mean the reference itself failed
        raise AssertionError("cvxpy failed at every tolerance")
    f = ref_frequency(q, V, w, compute)
    return p2b_objective((f, power, share), q, g, V, weights=w, compute=compute, radio=radio, slot_s=TAU)


def assert_feasible(al: SlotAllocation, radio: Radio = RADIO, compute: Compute = COMPUTE) -> None:
    k = al.share.shape[0]
    for arr in (al.f_hz, al.p_w, al.share):
        assert arr.shape == (k,) and arr.dtype == np.float64 and np.isfinite(arr).all()
    assert al.share.sum() <= 1.0 + 1e-12, al.share.sum()
    assert (al.share >= radio.bw_floor).all(), al.share.min()
    assert (al.p_w >= 0).all() and (al.p_w <= radio.p_max_w).all()
    assert (al.f_hz >= 0).all() and (al.f_hz <= compute.f_max_hz).all()
    assert math.isfinite(al.objective) and isinstance(al.rounds, int)


def certified_gap(al: SlotAllocation, q: np.ndarray, g: np.ndarray, V: float, w: np.ndarray | None = None,
                  radio: Radio = RADIO, compute: Compute = COMPUTE) -> float:
    """(objective - lower bound at the allocator's mu) / max(|objective|, 1): >= 0, 0 when optimal."""
    lb = p2b_lower_bound(al.mu, q, g, V, weights=w, compute=compute, radio=radio, slot_s=TAU)
    return (al.objective - lb) / max(abs(al.objective), 1.0)


# ---------------------------------------------------------------------------------------------
# Closed forms against 1-D numeric minimisation


def test_frequency_matches_numeric_minimum() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = float(10 ** rng.uniform(0, 7))
        V = float(10 ** rng.uniform(7, 12))
        w = float(rng.uniform(0.01, 1.0))
        f = optimal_frequency([q], V, weights=[w])[0]

        def cost(x: float, q: float = q, V: float = V, w: float = w) -> float:
            return -(TAU * q / COMPUTE.cycles_per_bit) * x + V * w * COMPUTE.kappa * x ** 3

        num = minimize_scalar(cost, bounds=(0.0, COMPUTE.f_max_hz), method="bounded",
                              options={"xatol": 1e-3})
        assert cost(f) <= num.fun + 1e-9 * abs(num.fun) + 1e-9
        assert f == pytest.approx(num.x, rel=1e-5, abs=1.0)


def test_power_matches_numeric_minimum() -> None:
    rng = np.random.default_rng(2)
    for _ in range(300):
        q = float(10 ** rng.uniform(2, 7))
        gain = float(gains_at(rng.uniform(50, 800), rng.exponential()))
        a = float(10 ** rng.uniform(-3, 0))
        V = float(10 ** rng.uniform(8, 11))
        w = 1.0 / 9
        p = optimal_power([a], [q], [gain], V, weights=[w])[0]

        def cost(x: float, q: float = q, g: float = gain, a: float = a, V: float = V) -> float:
            rate = a * RADIO.bandwidth_hz * TAU * math.log2(1 + g * x / (a * N0W))
            return -q * rate + V * x / 9

        num = minimize_scalar(cost, bounds=(0.0, RADIO.p_max_w), method="bounded", options={"xatol": 1e-10})
        best = min(num.fun, cost(0.0), cost(RADIO.p_max_w))
        assert cost(p) <= best + 1e-10 * abs(best) + 1e-6
        assert 0.0 <= p <= RADIO.p_max_w


def test_power_edge_cases() -> None:
    # Q Gamma = 0: nothing to gain by transmitting; V w = 0: power is free, so P_max.
    assert optimal_power([0.1, 0.1], [0.0, 1e6], [1e-14, 0.0]).tolist() == [0.0, 0.0]
    assert optimal_power([0.5, 0.5], [1e6, 1e6], [1e-14, 1e-14], V=0.0).tolist() == [5.0, 5.0]


def test_lambert_w_stationary_point_to_40_digits() -> None:
    mpmath = pytest.importorskip("mpmath")
    from core.lyapunov import _psi_u, _u_of_m

    mpmath.mp.dps = 40
    m = np.concatenate([np.logspace(-14, 2.7, 300), [1e-3, 1e-2, 0.0999999, 0.1000001]])
    u = _u_of_m(m)
    for mi, ui in zip(m, u, strict=True):
        exact = mpmath.findroot(lambda v, mi=mi: v + mpmath.e ** (-v) - 1 - mpmath.mpf(mi),
                                mpmath.sqrt(2 * mpmath.mpf(mi)) if mi < 1 else mpmath.mpf(mi) + 1)
        assert abs(ui - float(exact)) <= 4e-15 * float(exact), (mi, ui, exact)
    # psi itself, series branch and closed branch
    for ui in (1e-9, 1e-4, 0.049, 0.051, 0.3, 5.0):
        exact = mpmath.mpf(ui) + mpmath.e ** (-mpmath.mpf(ui)) - 1
        assert float(_psi_u(np.array([ui]))[0]) == pytest.approx(float(exact), rel=1e-14)
    assert np.isposinf(_u_of_m(np.array([1e6]))).all() or (_u_of_m(np.array([1e6])) > 1e6).all()


# ---------------------------------------------------------------------------------------------
# P3-D against cvxpy


def test_share_for_fixed_power_matches_cvxpy() -> None:
    rng = np.random.default_rng(3)
    for trial in range(30):
        k = int(rng.choice([1, 2, 5, 9, 30]))
        q = rng.uniform(0, 2e6, k) * (rng.random(k) < 0.85)
        g = gains_at(rng.uniform(50, 400, k), rng.exponential(size=k))
        p = rng.uniform(0, RADIO.p_max_w, k) * (rng.random(k) < 0.9)
        share, mu = optimal_share(p, q, g)
        assert share.sum() <= 1 + 1e-12 and (share >= RADIO.bw_floor).all() and mu >= 0
        A = q * RADIO.bandwidth_hz * TAU
        c = g * p / N0W

        def rate_obj(a: np.ndarray, A: np.ndarray = A, c: np.ndarray = c) -> float:
            return float(-np.sum(A * a * np.log2(1 + c / a)))

        if not ((q > 0) & (c > 0)).any():
            assert np.allclose(share, 1.0 / k), trial
            continue
        a = cp.Variable(k)
        scale = float(A.max())
        prob = cp.Problem(cp.Minimize(cp.sum(cp.multiply(A / scale / math.log(2), cp.rel_entr(a, a + c)))),
                          [cp.sum(a) <= 1, a >= RADIO.bw_floor])
        prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        ref = rate_obj(np.maximum(a.value, RADIO.bw_floor))
        assert abs(rate_obj(share) - ref) <= GAP_TOL * abs(ref), trial
        assert rate_obj(share) <= ref + 1e-9 * abs(ref), trial


# ---------------------------------------------------------------------------------------------
# allocate against cvxpy: 245 instances in 13 families


Instance = tuple[np.ndarray, np.ndarray, float, np.ndarray | None, Radio]


def _realistic(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    q = rng.uniform(0, 2e6, k)
    return q, gains_at(rng.uniform(50, 400, k), rng.exponential(size=k))


def _family(name: str, rng: np.random.Generator) -> Instance:  # noqa: C901 - one branch per family
    k = 9
    radio = RADIO
    V = V0
    w = None
    q, g = _realistic(rng, k)
    if name == "some_zero_queues":
        q = q * (rng.random(k) < 0.5)
    elif name == "all_zero_queues":
        q = np.zeros(k)
    elif name == "strong_channels":
        g = g * 10 ** rng.uniform(2, 6, k)
    elif name == "weak_channels":
        g = g * 10 ** rng.uniform(-6, -2, k)
    elif name == "mixed_extremes":
        q = 10 ** rng.uniform(0, 7, k) * (rng.random(k) < 0.8)
        g = g * 10 ** rng.uniform(-6, 6, k)
    elif name == "pmax_binding":
        q = rng.uniform(1e6, 2e7, k)
    elif name == "floor_binding":
        k = 50
        radio = Radio(bw_floor=0.01)
        q, g = _realistic(rng, k)
        g = g * np.where(rng.random(k) < 0.6, 1e-3, 1.0)
    elif name == "valley":  # moderate queues: P3-C's power stays unclipped, the cost is linear in a
        k = int(rng.choice([2, 3, 5, 9]))
        q = rng.uniform(5e3, 1e5, k)
        g = gains_at(rng.uniform(50, 400, k), rng.exponential(size=k))
    elif name == "marginal":
        # The optimum puts one UAV strictly inside its linear piece (eps < a < a_c, p < P_max):
        # mu* sits on that UAV's jump and the band is split there. About 1 draw in 12 is such.
        while True:
            k = int(rng.choice([2, 3, 5]))
            q = rng.uniform(5e3, 1e5, k)
            g = gains_at(rng.uniform(50, 400, k), rng.exponential(size=k))
            al = allocate(q, g)
            if ((al.p_w > 0) & (al.p_w < radio.p_max_w) & (al.share > radio.bw_floor)).any():
                break
    elif name == "ties":  # identical UAVs, all indifferent at the optimum (unclipped p at a = 1/K)
        k = int(rng.choice([2, 4, 9]))
        q = np.full(k, rng.uniform(5e3, 3e4))
        g = np.full(k, float(gains_at(rng.uniform(100, 400))))
    elif name == "k1":
        k = 1
        q, g = _realistic(rng, k)
        q = q * (rng.random() < 0.8)
    elif name == "k100":
        k = 100
        q, g = _realistic(rng, k)
    elif name == "weights_and_V":
        w = rng.dirichlet(np.ones(k))
        V = float(10 ** rng.uniform(8, 11))
        q = q * (rng.random(k) < 0.8)
    else:
        assert name == "realistic"
    return q, g, V, w, radio


FAMILIES = ["realistic", "some_zero_queues", "all_zero_queues", "strong_channels", "weak_channels",
            "mixed_extremes", "pmax_binding", "floor_binding", "valley", "marginal", "ties", "k1", "k100",
            "weights_and_V"]


@pytest.mark.parametrize("family", FAMILIES)
def test_allocate_matches_cvxpy(family: str) -> None:
    rng = np.random.default_rng(FAMILIES.index(family) + 100)
    n = 5 if family == "all_zero_queues" else 20
    seen_pmax = seen_floor = seen_unclipped = 0
    for i in range(n):
        q, g, V, w, radio = _family(family, rng)
        al = allocate(q, g, V, weights=w, radio=radio, slot_s=TAU)
        assert_feasible(al, radio)
        assert al.objective == pytest.approx(p2b_objective(al, q, g, V, weights=w, radio=radio), rel=1e-15)
        ww = np.full(q.shape[0], 1.0 / q.shape[0]) if w is None else w
        ref = reference_objective(q, g, V, ww, radio)
        gap = (al.objective - ref) / max(abs(ref), 1.0)
        if not q.any():  # all queues empty
            assert al.objective == 0.0 and ref >= -1e-6  # nothing to serve, nothing to spend
            assert (al.f_hz == 0).all() and (al.p_w == 0).all() and np.allclose(al.share, 1 / q.shape[0])
            continue
        assert abs(gap) <= GAP_TOL, (family, i, al.objective, ref, gap)
        assert certified_gap(al, q, g, V, w, radio) <= CERT_TOL, (family, i)
        seen_pmax += int((al.p_w == radio.p_max_w).any())
        seen_floor += int((al.share == radio.bw_floor).any())
        seen_unclipped += int(((al.p_w > 0) & (al.p_w < radio.p_max_w)).any())
    # The families do exercise what they are named after.
    if family == "pmax_binding":
        assert seen_pmax == n
    if family == "floor_binding":
        assert seen_floor == n
    if family == "valley":
        assert seen_unclipped == n


def test_ties_split_the_band_evenly() -> None:
    # Four identical UAVs whose P3-C power stays below P_max at a = 1/4: every split with a_k <= a_c
    # is optimal; the allocator must use the whole band and give a valid one.
    q = np.full(4, 1.5e4)
    g = np.full(4, float(gains_at(300.0)))
    al = allocate(q, g)
    assert_feasible(al)
    assert al.share.sum() == pytest.approx(1.0, abs=1e-12)
    assert ((al.p_w > 0) & (al.p_w < RADIO.p_max_w)).all()
    np.testing.assert_allclose(al.share, 0.25, rtol=1e-12)
    assert abs(al.objective - reference_objective(q, g, V0, np.full(4, 0.25))) <= GAP_TOL * abs(al.objective)


def test_degenerate_valley_is_finished_exactly() -> None:
    # An instance on which the plain alternation creeps (about 0.8 per round, MODEL.md "Degeneracy"):
    # after 47 rounds it is still 4e-12 off; with one round allowed the joint step must still land.
    q = np.array([26719.15845013, 28317.10565695, 82448.21439519])
    g = np.array([4.72494690e-14, 8.32843142e-14, 8.02905265e-15])
    ref = reference_objective(q, g, V0, np.full(3, 1 / 3))
    for rounds in (1, 2, 50):
        al = allocate(q, g, control=Lyapunov(alternation_rounds=rounds))
        assert_feasible(al)
        assert al.rounds <= rounds
        assert abs(al.objective - ref) <= GAP_TOL * abs(ref)
        assert certified_gap(al, q, g, V0) <= 1e-12


def test_stopping_rules_are_honoured() -> None:
    rng = np.random.default_rng(4)
    q, g = _realistic(rng, 9)
    loose = allocate(q, g, control=Lyapunov(alternation_tol=0.5, mu_tol=1e-3, mu_iterations=3))
    tight = allocate(q, g)
    assert_feasible(loose)
    assert loose.rounds == 1
    assert loose.objective >= tight.objective - 1e-9 * abs(tight.objective)


# ---------------------------------------------------------------------------------------------
# Properties on generated instances


@st.composite
def instances(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """K in 1..40; queues 0 or 1..1e8 bits; gains 0 or 1e-24..1e-6 (log-uniform); V 0 or up to 1e13."""
    k = draw(st.integers(1, 40))
    vec = {"dtype": np.float64, "shape": k}
    q = draw(hnp.arrays(elements=st.one_of(st.just(0.0), st.floats(1.0, 1e8)), **vec))
    log_g = draw(hnp.arrays(elements=st.floats(-24.0, -6.0), **vec))
    off = draw(hnp.arrays(dtype=np.bool_, shape=k))
    g = np.where(off, 0.0, 10.0 ** log_g)
    V = draw(st.one_of(st.just(0.0), st.floats(1e6, 1e13)))
    w = draw(hnp.arrays(elements=st.floats(0.0, 1.0), **vec))
    return q, g, V, w


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(instances())
def test_feasible_and_optimal_on_generated_instances(inst: tuple[np.ndarray, np.ndarray, float, np.ndarray]) -> None:
    q, g, V, w = inst
    al = allocate(q, g, V, weights=w)
    assert_feasible(al)
    assert al.rounds <= Lyapunov().alternation_rounds
    # Every scheme's decision is feasible for P2-B, so none may beat the optimum ...
    for name, scheme in ALLOCATORS.items():
        other = scheme(q, g, V, weights=w)
        assert_feasible(other)
        assert al.objective <= other.objective + 1e-9 * max(abs(other.objective), 1.0), name
    # ... and the allocator's duality certificate closes.
    assert certified_gap(al, q, g, V, w) <= CERT_TOL


@settings(max_examples=60, deadline=None)
@given(instances(), st.floats(0.0, 1e14))
def test_lower_bound_is_a_lower_bound(inst: tuple[np.ndarray, np.ndarray, float, np.ndarray], mu: float) -> None:
    q, g, V, w = inst
    al = allocate(q, g, V, weights=w)
    assert p2b_lower_bound(mu, q, g, V, weights=w) <= al.objective + 1e-9 * max(abs(al.objective), 1.0)


# ---------------------------------------------------------------------------------------------
# Baselines (MODEL.md §1.12)


def test_registry() -> None:
    assert set(ALLOCATORS) == {"lyapunov", "even", "edge", "offload", "maxload"}
    assert ALLOCATORS["lyapunov"] is allocate


def test_baselines_follow_their_definitions() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        k = int(rng.choice([1, 6, 9]))
        q, g = _realistic(rng, k)
        q = q * (rng.random(k) < 0.8)
        f_star = ref_frequency(q, V0, np.full(k, 1 / k))
        prop = allocate(q, g)

        even = allocate_even(q, g)
        assert np.array_equal(even.share, np.full(k, 1 / k))
        np.testing.assert_allclose(even.f_hz, f_star, rtol=1e-12)
        np.testing.assert_array_equal(even.p_w, optimal_power(np.full(k, 1 / k), q, g))

        edge = allocate_edge_only(q, g)
        assert (edge.p_w == 0).all()
        np.testing.assert_allclose(edge.f_hz, f_star, rtol=1e-12)
        assert (offload_bits(edge.share, edge.p_w, g, RADIO, TAU) == 0).all()

        off = allocate_offload_only(q, g)
        assert (off.f_hz == 0).all()
        np.testing.assert_array_equal(off.share, prop.share)
        np.testing.assert_array_equal(off.p_w, prop.p_w)

        mx = allocate_max_load(q, g)
        assert (mx.f_hz == COMPUTE.f_max_hz).all() and (mx.p_w == RADIO.p_max_w).all()
        assert np.array_equal(mx.share, np.full(k, 1 / k))
        for b in (even, edge, off, mx):
            assert_feasible(b)
            assert b.objective == pytest.approx(p2b_objective(b, q, g), rel=1e-15)
            assert prop.objective <= b.objective + 1e-9 * abs(b.objective)


def test_max_load_costs_85_watts_per_uav() -> None:
    mx = allocate_max_load(np.full(9, 1e5), gains_at(np.full(9, 300.0)))
    power = compute_power_w(mx.f_hz, COMPUTE) + mx.p_w
    np.testing.assert_allclose(power, 85.0, rtol=1e-12)  # 80 W compute + 5 W radio (MODEL.md §1.12)
    # and it processes the edge ceiling tau f_max / c_cpu = 3.33e5 bits/slot (MODEL.md §4)
    np.testing.assert_allclose(process_bits(mx.f_hz, COMPUTE, TAU), 1e9 / 3000, rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# MODEL.md §4 numbers


def test_spec4_frequency_numbers() -> None:
    k = 9
    f = optimal_frequency([1e4, 1e5, 3e5, 6e5], V0, weights=np.full(4, 1 / k))
    np.testing.assert_allclose(f[:3] / 1e9, [0.29, 0.91, 1.58], atol=0.005)
    assert f[3] == COMPUTE.f_max_hz
    # 0.2 W, 7.6 W, 39.5 W to the digits MODEL.md gives
    assert [round(x, n) for x, n in zip(compute_power_w(f[:3], COMPUTE), (1, 1, 1), strict=True)] == [0.2, 7.6, 39.5]
    # saturation at Q = f_max^2 3 c_cpu w kappa V / tau = 8e-5 V = 4.8e5 bits
    q_sat = COMPUTE.f_max_hz ** 2 * 3 * COMPUTE.cycles_per_bit * (1 / k) * COMPUTE.kappa * V0 / TAU
    assert q_sat == pytest.approx(4.8e5, rel=1e-12)
    below, at = optimal_frequency([q_sat * (1 - 1e-9), q_sat], V0, weights=np.full(2, 1 / k))
    assert below < COMPUTE.f_max_hz and at == COMPUTE.f_max_hz
    # the V grid 1e8 .. 1e11 moves the saturation point from 8e3 to 8e6 bits
    for V, q in ((1e8, 8e3), (1e11, 8e6)):
        lo, hi = optimal_frequency([q * 0.999, q], V, weights=np.full(2, 1 / k))
        assert lo < COMPUTE.f_max_hz and hi == pytest.approx(COMPUTE.f_max_hz, rel=1e-12)


def test_spec4_power_saturates_near_2_2e4_bits() -> None:
    g = gains_at(300.0)
    # SNR per share at a = 1/9, gam = 1, P_max: 13.9
    assert float(g) * RADIO.p_max_w / (N0W / 9) == pytest.approx(13.9, abs=0.05)
    qs = np.linspace(1e4, 4e4, 301)
    p = np.array([optimal_power([1 / 9], [qi], [g], V0, weights=[1 / 9])[0] for qi in qs])
    q_star = qs[np.argmax(p >= RADIO.p_max_w)]
    assert 2.2e4 <= q_star <= 2.3e4  # "p* hits P_max once Q >~ 2.2e4 bits"


@pytest.mark.parametrize(("distance_m", "mu_expected"), [(200.0, 2.8e12), (300.0, 1.5e12), (400.0, 0.8e12)])
def test_spec4_multiplier_scale(distance_m: float, mu_expected: float) -> None:
    # K = 9 identical UAVs, Q = 6e5, gam = 1: mu* about 1.5e12 at d = 300 (0.8e12 - 2.8e12 for 400 - 200).
    al = allocate(np.full(9, 6e5), np.full(9, float(gains_at(distance_m))))
    np.testing.assert_allclose(al.share, 1 / 9, rtol=1e-9)
    assert (al.p_w == RADIO.p_max_w).all()
    assert al.mu == pytest.approx(mu_expected, rel=0.08)


# ---------------------------------------------------------------------------------------------
# Robustness


BAD: list[tuple[str, Callable[[], object]]] = [
    ("queue_bits must be finite", lambda: allocate([np.nan, 1.0], [1e-14, 1e-14])),
    ("queue_bits must be finite", lambda: allocate([np.inf, 1.0], [1e-14, 1e-14])),
    ("queue_bits must be >= 0", lambda: allocate([-1.0, 1.0], [1e-14, 1e-14])),
    ("gain must be finite", lambda: allocate([1.0, 1.0], [np.nan, 1e-14])),
    ("gain must be >= 0", lambda: allocate([1.0, 1.0], [-1e-14, 1e-14])),
    ("weights must be finite", lambda: allocate([1.0, 1.0], [1e-14, 1e-14], weights=[np.inf, 1.0])),
    ("weights must be >= 0", lambda: allocate([1.0, 1.0], [1e-14, 1e-14], weights=[-0.5, 1.0])),
    ("V must be finite", lambda: allocate([1.0], [1e-14], V=np.nan)),
    ("V must be finite", lambda: allocate([1.0], [1e-14], V=-1.0)),
    ("slot_s must be", lambda: allocate([1.0], [1e-14], slot_s=0.0)),
    (r"expected \(2,\)", lambda: allocate([1.0, 2.0], [1e-14])),
    ("1-D array", lambda: allocate([[1.0, 2.0]], [[1e-14, 1e-14]])),
    ("empty", lambda: allocate([], [])),
    ("infeasible bandwidth floor", lambda: allocate(np.ones(1001), np.full(1001, 1e-14))),
    ("overflow", lambda: allocate([1e305], [1e-14])),
    ("queue_bits must be finite", lambda: allocate_even([np.nan], [1e-14])),
    ("gain must be finite", lambda: allocate_max_load([1.0], [np.inf])),
    ("share must be finite", lambda: p2b_objective(([0.0], [0.0], [np.nan]), [1.0], [1e-14])),
]


@pytest.mark.parametrize(("message", "call"), BAD, ids=[f"{i}-{m}" for i, (m, _) in enumerate(BAD)])
def test_bad_inputs_raise_value_error(message: str, call: Callable[[], object]) -> None:
    with pytest.raises(ValueError, match=message):
        call()


def test_single_uav_takes_the_whole_band() -> None:
    al = allocate([1e6], [float(gains_at(300.0))])
    assert al.share.tolist() == [1.0] and al.p_w.tolist() == [RADIO.p_max_w] and al.mu == 0.0
    assert_feasible(al)


def test_thousand_uavs() -> None:
    rng = np.random.default_rng(6)
    q, g = _realistic(rng, 1000)
    at_floor = allocate(q, g)  # K eps_bw = 1 with the default floor: every share is the floor
    assert_feasible(at_floor)
    np.testing.assert_allclose(at_floor.share, 1e-3, rtol=1e-12)
    assert certified_gap(at_floor, q, g, V0) <= CERT_TOL  # and mu is still a dual optimum
    radio = Radio(bw_floor=1e-4)
    al = allocate(q, g, radio=radio)
    assert_feasible(al, radio)
    assert al.share.sum() == pytest.approx(1.0, abs=1e-12)
    assert certified_gap(al, q, g, V0, radio=radio) <= CERT_TOL
    assert al.objective <= allocate_even(q, g, radio=radio).objective


def test_extreme_gains_and_queues() -> None:
    for q, g in (([1e6, 1e6], [1e-2, 1e-30]), ([1e12, 1.0], [1e-14, 1e-14]), ([1e6] * 3, [0.0] * 3),
                 ([1e300, 1e6], [1e-14, 1e-14]), ([1e-300, 1e6], [1e-300, 1e-14])):
        al = allocate(q, g)
        assert_feasible(al)
        assert certified_gap(al, np.array(q), np.array(g), V0) <= CERT_TOL
    # free power (V = 0): run everything flat out; prohibitive power: nothing runs, a = 1/K
    free = allocate([1e6, 0.0], [1e-14, 1e-14], V=0.0)
    assert free.f_hz.tolist() == [COMPUTE.f_max_hz, 0.0] and free.p_w[0] == RADIO.p_max_w
    dear = allocate([1e6, 1e6], [1e-14, 1e-14], V=1e30)
    assert (dear.p_w == 0).all() and dear.share.tolist() == [0.5, 0.5]


def test_p2b_objective_formula() -> None:
    rng = np.random.default_rng(7)
    q, g = _realistic(rng, 9)
    f = rng.uniform(0, 2e9, 9)
    p = rng.uniform(0, 5, 9)
    a = rng.dirichlet(np.ones(9))
    rate = a * 2e6 * TAU * np.log2(1 + g * p / (a * N0W))
    by_hand = -np.sum(q * (TAU * f / 3000 + rate)) + V0 * np.sum((1e-26 * f ** 3 + p) / 9)
    assert p2b_objective((f, p, a), q, g, V0) == pytest.approx(by_hand, rel=1e-12)
