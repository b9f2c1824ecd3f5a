"""Per-slot resource allocation: the drift-plus-penalty problem P2-B and the baselines (MODEL.md §1.10-1.12).

Every slot the cloud sees the queues Q_k(t) (bits) and the UAV-cloud gains Gamma_k(t) (linear) of the
K UAVs and picks, for all of them at once, the CPU frequency f_k (Hz), the transmit power p_k (W) and
the bandwidth share a_k (dimensionless) that solve

    P2-B:  min  - sum_k Q_k (D_l,k + D_tm,k)  +  V sum_k w_k (kappa f_k^3 + p_k)
           s.t. sum_k a_k <= 1,  a_k >= eps_bw,  0 <= f_k <= f_max,  0 <= p_k <= P_max,

with D_l = tau f / c_cpu (`core.edge.process_bits`) and D_tm = a W tau log2(1 + Gamma p/(a N0 W))
(`core.channel.offload_bits`). The objective is in bits^2 (queue bits times served bits; V is in
bits^2/W). It splits (paper eqs. (34) and (36)) into

* P3-A, the f-part, separable, closed form (paper eq. (35)), `optimal_frequency`;
* P3-B, the (p, a)-part, jointly convex (D_tm is a perspective), solved by the paper's alternation:
  P3-C (p for fixed a, closed form, `optimal_power`) and P3-D (a for fixed p, dual decomposition,
  `optimal_share`), MODEL.md §1.11.

How P3-B is solved (MODEL.md §1.11, with its stopping rules from `core.config.Lyapunov`):

1. Alternation. Start at a = 1/K. Each round: p = P3-C(a), then a = P3-D(p). P3-D maximises the
   dual D(mu) = -mu + sum_k g_k(mu) by an exact, bracketed search on mu over [0, mu_hi],
   mu_hi = max_k Q_k W tau psi(c_k/eps_bw) (safeguarded Newton steps on sum_k a_k(mu) = 1 that fall
   back to bisection; at most `mu_iterations`, until |sum a - 1| <= `mu_tol`), with the stationary
   point a_k^s(mu) = c_k z/(1 - z), z = -W0(-exp(-(m+1))), m = mu ln2/(Q_k W tau), in closed form
   (MODEL.md "The stationary point in closed form"). The alternation stops when max |delta a| <
   `alternation_tol`, when the objective is flat (a round improves it by less than
   `alternation_tol` relative, or by less than half the duality gap left after the round before),
   when the point is certified optimal (below), or after `alternation_rounds`.
2. Certificate. The joint problem (p eliminated by P3-C) has a closed-form dual function too, so
   the duality gap of the current point at the current mu is computed every round; a fixed point of
   the alternation has gap 0. At realistic loads (p* = P_max almost always, MODEL.md §4) round 1 is
   already certified.
3. Degeneracy (MODEL.md "Degeneracy to know about"). Where p is not clipped, p is proportional to a, so
   that UAV's joint (p, a) cost is linear in a and the alternation creeps along a flat valley
   (geometrically, by about 0.8 per round in bad cases). Unless certified, the alternation is
   finished by one exact dual solve of the *joint* problem: each UAV's joint response a_k(mu) is
   closed form with one downward jump, at mu = s_k, its marginal value on the linear piece; the
   root mu* is located among the jump points by binary search, and when it sits on a jump the band
   left over is split among the indifferent UAVs by interpolating between the two sides of the
   jump. That point is kept if it is no worse than the alternation's.
4. Feasibility is exact by construction: the shares above the floor are rescaled so that
   sum a = 1 exactly (the MODEL.md's slack sharing "in proportion to (a_k - eps_bw)", applied with
   either sign), a >= eps_bw, and p, f are clipped into their boxes.

UAVs with Q_k = 0 or c_k = Gamma_k p_k/(N0 W) = 0 get a_k = eps_bw; if every UAV is such, a = 1/K.

Internally the natural-log form is used: with A_k = Q_k W tau / ln 2 (bits^2 per nat per share),
b_k = Gamma_k / (N0 W) (SNR per watt at the whole band) and lam_k = V w_k (bits^2/W), the P3-B term
of UAV k is  -A_k a log(1 + b_k p / a) + lam_k p.

All functions are vectorized over the fleet axis K; arrays are float64, shape (K,).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from core.arrays import FloatArray
from core.channel import offload_bits
from core.config import Compute, Lyapunov, Radio
from core.edge import compute_power_w, process_bits

# The paper's defaults (frozen, so shared safely as argument defaults).
DEFAULT_COMPUTE = Compute()
DEFAULT_RADIO = Radio()
DEFAULT_CONTROL = Lyapunov()

_LN2 = math.log(2.0)
# Below this price ratio m = mu/A the Lambert-W route loses digits near its branch point (relative
# error about 1e-16/m); there psi^{-1} is refined by Halley steps on a series-accurate psi.
_M_SMALL = 0.1
_M_TINY = 1e-300
# The alternation's point is accepted when its joint duality gap is below this fraction of |objective|;
# otherwise the exact joint dual step runs.
_GAP_RTOL = 1e-12


class SlotAllocation(NamedTuple):
    """One slot's decision for all K UAVs (MODEL.md §1.10). Arrays are float64, shape (K,)."""

    f_hz: FloatArray
    """CPU frequency f_k, Hz, in [0, f_max]."""
    p_w: FloatArray
    """Transmit power p_tm,k, W, in [0, P_max]."""
    share: FloatArray
    """Bandwidth share a_k (of W), dimensionless, a_k >= eps_bw, sum_k a_k <= 1."""
    objective: float
    """P2-B value -sum Q (D_l + D_tm) + V sum w P, bits^2."""
    rounds: int
    """P3-C/P3-D alternation rounds used (0 where no alternation runs)."""
    mu: float
    """Multiplier of sum a <= 1 at the solution, bits^2 per unit share (0 where not computed)."""


# ---------------------------------------------------------------------------------------------
# Input checking


def _vector(name: str, value: ArrayLike, k: int | None = None) -> FloatArray:
    """`value` as a 1-D float64 array of finite, non-negative entries (length k when given)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of shape (K,), got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty: need at least one UAV")
    if k is not None and arr.shape[0] != k:
        raise ValueError(f"{name} has shape {arr.shape}, expected ({k},) like queue_bits")
    lo, hi = arr.min(), arr.max()
    if lo >= 0 and hi < math.inf:  # finite and non-negative (a NaN fails both tests)
        return arr
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} must be finite, got {float(arr[i])!r} at index {i}")
    neg = arr < 0
    if neg.any():
        i = int(np.flatnonzero(neg)[0])
        raise ValueError(f"{name} must be >= 0, got {float(arr[i])!r} at index {i}")
    return arr


def _scalar(name: str, value: float, *, positive: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {value!r}")
    return v


def _check_inputs(queue_bits: ArrayLike, gain: ArrayLike, V: float, weights: ArrayLike | None,
                  radio: Radio, slot_s: float) -> tuple[FloatArray, FloatArray, float, FloatArray]:
    """Validated (Q, Gamma, V, w); raises ValueError naming the offending input."""
    q = _vector("queue_bits", queue_bits)
    k = q.shape[0]
    g = _vector("gain", gain, k)
    v = _scalar("V", V)
    w = np.full(k, 1.0 / k) if weights is None else _vector("weights", weights, k)
    _scalar("slot_s", slot_s, positive=True)
    if k * radio.bw_floor > 1.0 + 1e-12:
        raise ValueError(f"infeasible bandwidth floor: K x bw_floor = {k} x {radio.bw_floor} > 1")
    return q, g, v, w


# ---------------------------------------------------------------------------------------------
# P3-B coefficients (natural-log form; see the module docstring)


class _P3B(NamedTuple):
    """One slot's P3-B: per-UAV coefficients, shape (K,), and the boxes."""

    A: FloatArray
    """Q W tau / ln 2: bits^2 per nat of (share x ln(1 + SNR))."""
    b: FloatArray
    """Gamma / (N0 W): SNR per watt over the whole band, 1/W."""
    lam: FloatArray
    """V w: price of a watt, bits^2/W."""
    p_max: float
    eps: float
    ratio: FloatArray
    """A/lam - 1/b, W per unit share: P3-C's unclipped power per share (inf where lam = 0)."""
    served: NDArray[np.bool_]
    """A > 0 and b > 0: the UAVs P3-C gives any power."""


def _coefficients(q: FloatArray, g: FloatArray, v: float, w: FloatArray, radio: Radio,
                  slot_s: float) -> _P3B:
    """The P3-B coefficients; raises ValueError if they overflow float64 (callers hold
    np.errstate(all="ignore"))."""
    bw = radio.bandwidth_hz
    A = q * (bw * slot_s / _LN2)
    b = g / (radio.noise_w_per_hz * bw)
    lam = v * w
    top = b * radio.p_max_w / radio.bw_floor
    # all >= 0, so each is finite if its largest entry is (a NaN max is not finite either)
    if not (math.isfinite(A.max()) and math.isfinite(top.max()) and math.isfinite(lam.max())):
        raise ValueError("queue_bits, gain, V or weights too large: the P2-B coefficients overflow float64")
    # P3-C's slope and support are fixed for the slot: computed once, not in every `_power`
    return _P3B(A, b, lam, radio.p_max_w, radio.bw_floor, A / lam - 1.0 / b, (A > 0) & (b > 0))


def _p3b_terms(a: FloatArray, p: FloatArray, pr: _P3B) -> FloatArray:
    """Per-UAV P3-B objective -A a ln(1 + b p/a) + lam p, bits^2, shape (K,)."""
    return -pr.A * a * np.log1p(pr.b * p / a) + pr.lam * p


# ---------------------------------------------------------------------------------------------
# P3-A and P3-C: closed forms (callers hold np.errstate(all="ignore"))


def _frequency(q: FloatArray, v: float, w: FloatArray, compute: Compute, slot_s: float) -> FloatArray:
    denom = 3.0 * compute.cycles_per_bit * w * compute.kappa * v
    stationary = np.sqrt(slot_s * q / denom)
    # Free power (V w kappa = 0): run flat out wherever there is data.
    f = np.where(denom > 0, stationary, np.where(q > 0, np.inf, 0.0))
    return np.minimum(f, compute.f_max_hz)


def _power(a: FloatArray, pr: _P3B) -> FloatArray:
    p = np.minimum(np.maximum(a * pr.ratio, 0.0), pr.p_max)  # ratio = inf where lam = 0 (free power): P_max
    return np.where(pr.served, p, 0.0)


# ---------------------------------------------------------------------------------------------
# psi and its inverse.  psi(x) = ln(1+x) - x/(1+x) is the marginal value (per unit A) of bandwidth
# share when the SNR per share is x (MODEL.md §1.11); in u = ln(1+x) it reads psi = u + exp(-u) - 1.


def _psi_u(u: FloatArray) -> FloatArray:
    """u + exp(-u) - 1 for u >= 0 (inf at inf), accurate to rounding also for small u."""
    # Taylor series u^2/2! - u^3/3! + ... - u^9/9! below 0.05 (truncation < 1e-16 relative), where
    # u + expm1(-u) would cancel.
    near = u < 0.05
    if not near.any():  # the usual case: skip the series' 16 array operations
        return u + np.expm1(-u)
    series = u * u * (1 / 2 - u * (1 / 6 - u * (1 / 24 - u * (1 / 120 - u * (
        1 / 720 - u * (1 / 5040 - u * (1 / 40320 - u / 362880)))))))
    return np.where(near, series, u + np.expm1(-u))


@functools.cache
def _lambertw() -> Callable[..., Any]:
    """scipy.special.lambertw, imported on first use: the agents' fallback rule (P3-A) never needs it,
    and scipy.special took a fifth of an agent's start-up."""
    from scipy.special import lambertw

    return lambertw


def _u_of_m(m: FloatArray) -> FloatArray:
    """u = ln(1 + x) with psi(x) = m, for m >= 0 (u = inf where m is huge), shape of m.

    Closed form (MODEL.md "The stationary point in closed form"): z = -W0(-exp(-(m+1))) = 1/(1+x), and
    since W e^W = -exp(-(m+1)), u = -ln z = m + 1 + W. Near W0's branch point (m small) W -> -1
    and digits are lost (relative error about 1e-16/m), so there u is refined by Halley steps from
    the inverse series s + s^2/6 + s^3/36, s = sqrt(2m), on the series-accurate psi.
    """
    neg_t = -1.0 - m  # exactly -(m + 1), and W - neg_t exactly (m + 1) + W
    u: FloatArray = _lambertw()(-np.exp(neg_t)).real - neg_t
    small = m < _M_SMALL
    if small.any():
        ms = np.maximum(m[small], _M_TINY)
        s = np.sqrt(2.0 * ms)
        us = s * (1.0 + s * (1 / 6 + s / 36))
        for _ in range(3):
            g = _psi_u(us) - ms
            g1 = -np.expm1(-us)
            us = us - 2.0 * g * g1 / (2.0 * g1 * g1 - g * np.exp(-us))
        u[small] = us
    return u


# ---------------------------------------------------------------------------------------------
# The exact dual search over mu (MODEL.md §1.11), shared by P3-D (fixed p) and the joint step


class _Piece(NamedTuple):
    """The n UAVs taking part in one dual search (the others sit at eps)."""

    idx: NDArray[np.intp]
    A: FloatArray
    c: FloatArray
    """SNR per share at the power used, b p: the fixed p (P3-D) or P_max (joint)."""
    s: FloatArray | None
    """Joint problem only: mu at which the response jumps down to eps (inf: never)."""
    left: FloatArray | None
    """Joint problem only: the share just left of the jump, clip(a_c, eps, 1)."""


def _response(mu: float, pc: _Piece, eps: float, left: bool = False, *,
              slope_too: bool = False) -> tuple[FloatArray, float]:
    """a_k(mu), shape (n,), and d(sum_k a_k)/d mu (for Newton steps; 0.0 unless `slope_too`).

    a_k(mu) = clip(c_k z/(1-z), eps, 1), the minimiser of h_k(a; mu) = -A_k a ln(1 + c_k/a) + mu a
    over [eps, 1]. On the joint problem it drops to eps once mu passes the jump point s_k (`left`:
    the value just left of mu, i.e. s_k = mu still counts as before the jump).
    """
    u = _u_of_m(mu / pc.A)
    sat = pc.c / np.expm1(u)
    a = np.minimum(np.maximum(sat, eps), 1.0)
    on = None if pc.s is None else ((pc.s >= mu) if left else (pc.s > mu))
    if on is not None:
        a = np.where(on, a, eps)
    if not slope_too:  # only Newton steps use it: the other callers skip its array ops
        return a, 0.0
    # d a_sat/d mu = -a (1+x)^2 / (A x^2) = -a / (A expm1(-u)^2), where a is not clipped.
    slope = np.where((sat > eps) & (sat < 1.0), -sat / (pc.A * np.expm1(-u) ** 2), 0.0)
    if on is not None:
        slope = np.where(on, slope, 0.0)
    return a, float(slope.sum())


def _rescale(a: FloatArray, eps: float, budget: float) -> FloatArray:
    """Shares with sum exactly `budget`: the parts above eps rescaled, MODEL.md's slack sharing "in
    proportion to (a_k - eps_bw)" applied with either sign (it also removes an excess <= mu_tol)."""
    excess = a - eps
    total = float(excess.sum())
    room = max(budget - eps * a.shape[0], 0.0)
    if total > 0.0:
        out = eps + excess * (room / total)
    else:
        out = np.full(a.shape[0], eps + room / a.shape[0])
    return np.minimum(out, 1.0)


def _midpoint(lo: float, hi: float) -> float:
    """Bisection point: arithmetic from 0 or on narrow brackets, geometric on wide ones."""
    if lo <= 0.0:
        return 0.5 * hi
    return math.sqrt(lo * hi) if hi > 4.0 * lo else 0.5 * (lo + hi)


def _median(x: FloatArray) -> float:
    """np.median of a finite 1-D array, bit for bit (the middle value, or the mean of the middle two),
    at a fraction of its cost on K-sized arrays."""
    n = x.shape[0]
    srt = np.sort(x)
    if n % 2:
        return float(srt[n // 2])
    return float(np.mean(srt[n // 2 - 1:n // 2 + 1]))


def _newton(pc: _Piece, eps: float, budget: float, lo: float, hi: float, mu0: float,
            control: Lyapunov) -> tuple[FloatArray, float]:
    """Root of sum_k a_k(mu) = budget on (lo, hi), where the sum is continuous and non-increasing.

    Safeguarded Newton (as Numerical Recipes' rtsafe): a Newton step is taken when it stays inside
    the bracket and at least halves the step before last, else the bracket is bisected; at most
    `mu_iterations` steps, until |sum a - budget| <= `mu_tol`. Returns the last shares and mu.
    """
    if not lo < mu0 < hi:
        # Cold start: the median over the UAVs of the mu at which each would get budget/n.
        mu0 = _median(pc.A * _psi_u(np.log1p(pc.c * (pc.A.shape[0] / budget))))
        if not lo < mu0 < hi:
            mu0 = _midpoint(lo, hi)
    mu = mu0
    step_old = step = hi - lo
    a, slope = _response(mu, pc, eps, slope_too=True)
    for _ in range(control.mu_iterations):
        total = float(a.sum())
        err = total - budget
        if abs(err) <= control.mu_tol:
            break
        if err > 0:
            lo = mu
        else:
            hi = mu
        if hi - lo <= 4e-16 * hi:
            break
        # Newton on ln S(mu) = ln budget: exact for one UAV at high SNR, where a ~ c exp(-mu/A - 1).
        newton = mu - total * math.log(total / budget) / slope if slope < 0 else math.nan
        nxt = newton if lo < newton < hi and abs(newton - mu) <= 0.5 * abs(step_old) else _midpoint(lo, hi)
        step_old, step = step, nxt - mu
        mu = nxt
        a, slope = _response(mu, pc, eps, slope_too=True)
    return a, mu


def _dual_share(pc: _Piece, k: int, eps: float, mu0: float,
                control: Lyapunov) -> tuple[FloatArray, float, FloatArray | None]:
    """Exact dual solve of the bandwidth split among the UAVs in `pc` (MODEL.md §1.11).

    Maximises D(mu) = -mu + sum_k g_k(mu) over mu in [0, mu_hi], i.e. finds sum_k a_k(mu) = 1.
    Returns the shares, shape (K,) (the UAVs outside `pc` at eps), mu, and where the search ended on a
    Newton step the response of `pc` at mu before rescaling (`_response`), else None.
    """
    n = pc.idx.shape[0]
    out = np.full(k, eps)
    budget = 1.0 - eps * (k - n)
    if float(n) <= budget:  # mu = 0 is already feasible: a = 1 (only K = 1)
        out[pc.idx] = 1.0
        return out, 0.0, None
    # mu_hi = max_k A_k psi(c_k/eps) puts every UAV at the floor (MODEL.md §1.11); all jumps lie below.
    mu_hi = float(np.max(pc.A * _psi_u(np.log1p(pc.c / eps))))
    if n * eps >= budget:  # K eps_bw = 1: no room above the floor; mu_hi is a dual optimum
        return out, mu_hi, None
    lo, hi = 0.0, mu_hi
    if pc.s is not None and pc.left is not None:
        jumps = np.unique(pc.s[np.isfinite(pc.s) & (pc.left > eps)])
        if jumps.size:
            # Binary search for neighbouring points with S(t_i) > budget >= S(t_j) (right values).
            pts = np.concatenate(([0.0], jumps, [mu_hi]))
            i, j = 0, pts.shape[0] - 1
            while j - i > 1:
                mid = (i + j) // 2
                if float(_response(float(pts[mid]), pc, eps)[0].sum()) > budget:
                    i = mid
                else:
                    j = mid
            lo, hi = float(pts[i]), float(pts[j])
            if j < pts.shape[0] - 1:
                a_r = _response(hi, pc, eps)[0]
                a_l = _response(hi, pc, eps, left=True)[0]
                s_r, s_l = float(a_r.sum()), float(a_l.sum())
                if s_l > budget:
                    # mu* = hi sits on a jump (MODEL.md "Degeneracy"): the UAVs indifferent there split
                    # what is left, by interpolation between the two sides of the jump.
                    t = (budget - s_r) / (s_l - s_r)
                    out[pc.idx] = _rescale(a_r + t * (a_l - a_r), eps, budget)
                    return out, hi, None
    a, mu = _newton(pc, eps, budget, lo, hi, mu0, control)
    out[pc.idx] = _rescale(a, eps, budget)
    return out, mu, a


class _Seen(NamedTuple):
    """A response already computed: `a` = `_response(mu, piece)` at the mu it was returned with."""

    piece: _Piece
    a: FloatArray


def _share_for_power(p: FloatArray, pr: _P3B, mu0: float,
                     control: Lyapunov) -> tuple[FloatArray, float, _Seen | None]:
    """P3-D: shares for fixed powers (each h_k(a; mu) is strictly convex in a: no jumps), mu, and the
    response the search ended on (None if it ended otherwise)."""
    c = pr.b * p
    act = (pr.A > 0) & (c > 0)
    k = pr.A.shape[0]
    if not act.any():
        return np.full(k, 1.0 / k), 0.0, None
    idx = np.flatnonzero(act)
    pc = _Piece(idx, pr.A[idx], c[idx], None, None)
    out, mu, a = _dual_share(pc, k, pr.eps, mu0, control)
    return out, mu, None if a is None else _Seen(pc, a)


def _joint_piece(pr: _P3B) -> _Piece | None:
    """The joint (p, a) problem per UAV, p eliminated by P3-C (MODEL.md "Degeneracy"); None if all idle.

    With theta = A b/lam, the SNR per share that the unclipped P3-C power reaches, UAV k is worth
    serving only if theta > 1. Its joint response is then a_sat(mu) = b P_max / x(mu/A) (full power)
    for mu < s_k = A psi(theta - 1) and eps beyond: at s_k it jumps down from a_c = b P_max/(theta-1),
    the share at which P3-C's power reaches P_max; between eps and a_c the UAV's cost is linear in a.
    """
    log_theta = np.log(pr.A) + np.log(pr.b) - np.log(pr.lam)  # +inf where lam = 0
    act = (log_theta > 0) & (pr.A > 0) & (pr.b > 0) & (pr.p_max > 0)
    if not act.any():
        return None
    idx = np.flatnonzero(act)
    lt = log_theta[idx]
    A = pr.A[idx]
    c = pr.b[idx] * pr.p_max
    left = np.minimum(np.maximum(c / np.expm1(lt), pr.eps), 1.0)
    return _Piece(idx, A, c, A * _psi_u(lt), left)


def _dual_value(mu: float, pr: _P3B, pc: _Piece | None, seen: _Seen | None = None) -> float:
    """D(mu) = -mu + sum_k min_{a in [eps,1], p in [0,P_max]} (F_k(a, p) + mu a), bits^2.

    A lower bound on the P3-B optimum for every mu >= 0 (weak duality), equal to it at mu*. `seen`: a
    P3-D response at this mu; where P3-D's powers were P_max for the same UAVs (the usual case), the
    joint response is that one with the jumps applied, and is not computed again.
    """
    k = pr.A.shape[0]
    a = np.full(k, pr.eps)
    if pc is not None:
        if seen is not None and pc.s is not None and _same_piece(seen.piece, pc):
            a[pc.idx] = np.where(pc.s > mu, seen.a, pr.eps)  # as `_response` applies the jumps
        else:
            a[pc.idx] = _response(mu, pc, pr.eps)[0]
    return float(-mu + np.sum(_p3b_terms(a, _power(a, pr), pr) + mu * a))


def _same_piece(a: _Piece, b: _Piece) -> bool:
    """The same UAVs with the same SNR per share (so the same A too): the same responses."""
    return a.idx.shape == b.idx.shape and bool((a.idx == b.idx).all()) and bool((a.c == b.c).all())


def _solve_p3b(pr: _P3B, control: Lyapunov) -> tuple[FloatArray, FloatArray, float, int]:
    """(share, power, mu, rounds) solving P3-B (MODEL.md §1.11): the alternation, then if needed the
    exact joint step.

    Each round: p = P3-C(a), a = P3-D(p) (warm-started at the last mu), p = P3-C(a). The alternation
    stops when (i) max |delta a| < `alternation_tol` (MODEL.md), (ii) the objective is flat: the round
    improved it by less than `alternation_tol` relative, or by less than half the duality gap left
    after the previous round (the degenerate valley), (iii) the point is certified: its duality gap
    on the joint problem at the round's mu is below _GAP_RTOL |objective| (a fixed point of the
    alternation has gap 0), or (iv) after `alternation_rounds`. Unless certified, the exact joint
    dual step follows and its point is kept if it is no worse.
    """
    k = pr.A.shape[0]
    pc = _joint_piece(pr)
    a = np.full(k, 1.0 / k)
    p = _power(a, pr)
    if pc is None:  # nobody is worth serving (Q Gamma = 0 or theta <= 1 for all): p = 0, a = 1/K
        return a, p, 0.0, 0
    mu = 0.0
    prev = math.inf
    prev_gap = math.inf
    certified = False
    rounds = 0
    for rounds in range(1, control.alternation_rounds + 1):  # noqa: B007 - rounds is reported
        a_new, mu, seen = _share_for_power(p, pr, mu, control)
        p = _power(a_new, pr)
        obj = float(np.sum(_p3b_terms(a_new, p, pr)))
        step = float(np.max(np.abs(a_new - a)))
        a = a_new
        gap = obj - _dual_value(mu, pr, pc, seen)
        certified = gap <= _GAP_RTOL * abs(obj)
        gain = prev - obj
        # Flat: the round gained almost nothing, or less than half of the gap it had left (the
        # alternation is creeping along the degenerate valley; the joint step finishes exactly).
        flat = gain <= control.alternation_tol * abs(obj) or gain < 0.5 * prev_gap
        if certified or step < control.alternation_tol or flat:
            break
        prev, prev_gap = obj, gap
    if certified:
        return a, p, mu, rounds
    a_j, mu_j, _ = _dual_share(pc, k, pr.eps, mu, control)
    p_j = _power(a_j, pr)
    # mu_j is the joint dual optimum, so it is reported either way; of the two primal points the
    # better is kept (they differ by rounding once the alternation has converged).
    if float(np.sum(_p3b_terms(a_j, p_j, pr))) <= float(np.sum(_p3b_terms(a, p, pr))):
        return a_j, p_j, mu_j, rounds
    return a, p, mu_j, rounds


# ---------------------------------------------------------------------------------------------
# Public API


def optimal_frequency(queue_bits: ArrayLike, V: float = 6e9, *, weights: ArrayLike | None = None,
                      compute: Compute = DEFAULT_COMPUTE, slot_s: float = 0.5) -> FloatArray:
    """P3-A (paper eq. (35)): f_k* = min(f_max, sqrt(tau Q_k / (3 c_cpu w_k kappa V))), Hz, shape (K,).

    The minimiser over [0, f_max] of -(tau Q_k/c_cpu) f + V w_k kappa f^3 (MODEL.md §1.11; sign as in
    MODEL.md §3 item 3). Where V w_k kappa = 0 it is f_max if Q_k > 0, else 0.
    """
    q = _vector("queue_bits", queue_bits)
    w = np.full(q.shape[0], 1.0 / q.shape[0]) if weights is None else _vector("weights", weights, q.shape[0])
    with np.errstate(all="ignore"):
        return _frequency(q, _scalar("V", V), w, compute, _scalar("slot_s", slot_s, positive=True))


def optimal_power(
    share: ArrayLike, queue_bits: ArrayLike, gain: ArrayLike, V: float = 6e9, *,
    weights: ArrayLike | None = None, radio: Radio = DEFAULT_RADIO, slot_s: float = 0.5,
) -> FloatArray:
    """P3-C: p_k* = min(max(a_k W (Q_k tau/(V w_k ln 2) - N0/Gamma_k), 0), P_max), W, shape (K,).

    The minimiser over [0, P_max] of -Q_k a_k W tau log2(1 + Gamma_k p/(a_k N0 W)) + V w_k p for
    the given shares `share` (shape (K,), a_k > 0) (MODEL.md §1.11). Where V w_k = 0 it is P_max (if
    Q_k Gamma_k > 0); where Q_k Gamma_k = 0 it is 0.
    """
    q, g, v, w = _check_inputs(queue_bits, gain, V, weights, radio, slot_s)
    a = _vector("share", share, q.shape[0])
    with np.errstate(all="ignore"):
        return _power(a, _coefficients(q, g, v, w, radio, slot_s))


def optimal_share(p_w: ArrayLike, queue_bits: ArrayLike, gain: ArrayLike, *, radio: Radio = DEFAULT_RADIO,
                  slot_s: float = 0.5, control: Lyapunov = DEFAULT_CONTROL) -> tuple[FloatArray, float]:
    """P3-D: the shares a (shape (K,)) for fixed powers p_w (W, shape (K,)), and the multiplier mu.

    Minimises -sum_k Q_k W tau a_k log2(1 + Gamma_k p_k/(a_k N0 W)) s.t. sum a <= 1, a >= eps_bw by
    the exact dual search of MODEL.md §1.11; mu is in bits^2 per unit share. UAVs with Q_k = 0 or
    p_k Gamma_k = 0 get eps_bw; if every UAV does, a = 1/K.
    """
    q, g, _, w = _check_inputs(queue_bits, gain, 0.0, None, radio, slot_s)
    p = _vector("p_w", p_w, q.shape[0])
    with np.errstate(all="ignore"):
        a, mu, _ = _share_for_power(p, _coefficients(q, g, 0.0, w, radio, slot_s), 0.0, control)
    return a, mu


def p2b_objective(
    alloc_or_arrays: SlotAllocation | tuple[ArrayLike, ArrayLike, ArrayLike],
    queue_bits: ArrayLike, gain: ArrayLike, V: float = 6e9, *, weights: ArrayLike | None = None,
    compute: Compute = DEFAULT_COMPUTE, radio: Radio = DEFAULT_RADIO, slot_s: float = 0.5,
) -> float:
    """P2-B value -sum_k Q_k (D_l,k + D_tm,k) + V sum_k w_k (kappa f_k^3 + p_k), bits^2 (MODEL.md §1.11).

    `alloc_or_arrays` is an `SlotAllocation` or a tuple (f_hz, p_w, share) of shape-(K,) arrays. Uses
    `process_bits`, `offload_bits` and `compute_power_w`, the formulas the queues are served with.
    Feasibility is not checked here.
    """
    q, g, v, w = _check_inputs(queue_bits, gain, V, weights, radio, slot_s)
    f_in: ArrayLike
    p_in: ArrayLike
    a_in: ArrayLike
    if isinstance(alloc_or_arrays, SlotAllocation):
        f_in, p_in, a_in = alloc_or_arrays.f_hz, alloc_or_arrays.p_w, alloc_or_arrays.share
    else:
        f_in, p_in, a_in = alloc_or_arrays
    k = q.shape[0]
    f, p, a = _vector("f_hz", f_in, k), _vector("p_w", p_in, k), _vector("share", a_in, k)
    return _objective(f, p, a, q, g, v, w, compute, radio, slot_s)


def _objective(f: FloatArray, p: FloatArray, a: FloatArray, q: FloatArray, g: FloatArray, v: float,
               w: FloatArray, compute: Compute, radio: Radio, slot_s: float) -> float:
    """`p2b_objective` on validated float64 arrays."""
    served = process_bits(f, compute, slot_s) + offload_bits(a, p, g, radio, slot_s)
    power = compute_power_w(f, compute) + p
    return float(-np.sum(q * served) + v * np.sum(w * power))


def p2b_lower_bound(
    mu: float, queue_bits: ArrayLike, gain: ArrayLike, V: float = 6e9, *, weights: ArrayLike | None = None,
    compute: Compute = DEFAULT_COMPUTE, radio: Radio = DEFAULT_RADIO, slot_s: float = 0.5,
) -> float:
    """A lower bound on the optimal P2-B value, bits^2, for any multiplier mu >= 0 (bits^2/share).

    The exact f-part (P3-A) plus the dual function D(mu) of P3-B with sum a <= 1 relaxed (weak
    duality); at mu = `SlotAllocation.mu` of `allocate` it equals `SlotAllocation.objective` up to rounding,
    which certifies the allocation as optimal.
    """
    q, g, v, w = _check_inputs(queue_bits, gain, V, weights, radio, slot_s)
    mu = _scalar("mu", mu)
    with np.errstate(all="ignore"):
        f = _frequency(q, v, w, compute, slot_s)
        pr = _coefficients(q, g, v, w, radio, slot_s)
        dual = _dual_value(mu, pr, _joint_piece(pr))
    f_part = float(-np.sum(q * process_bits(f, compute, slot_s))
                   + v * np.sum(w * compute_power_w(f, compute)))
    return f_part + dual


def _finish(f: FloatArray, p: FloatArray, a: FloatArray, q: FloatArray, g: FloatArray, v: float,
            w: FloatArray, compute: Compute, radio: Radio, slot_s: float, rounds: int,
            mu: float) -> SlotAllocation:
    # Inputs were validated by the caller and f, p, a are its float64 arrays: no second check.
    obj = _objective(f, p, a, q, g, v, w, compute, radio, slot_s)
    if not math.isfinite(obj):
        raise ValueError("queue_bits, gain or V too large: the P2-B objective overflows float64")
    return SlotAllocation(f, p, a, obj, rounds, mu)


def allocate(
    queue_bits: ArrayLike, gain: ArrayLike, V: float = 6e9, *, weights: ArrayLike | None = None,
    compute: Compute = DEFAULT_COMPUTE, radio: Radio = DEFAULT_RADIO, slot_s: float = 0.5,
    control: Lyapunov = DEFAULT_CONTROL,
) -> SlotAllocation:
    """The proposed scheme: the optimum of P2-B for one slot (MODEL.md §1.11; paper Sec. IV-C).

    queue_bits: Q_k(t), bits, shape (K,); gain: Gamma_k(t) = gam_k g0 (d0/d_k)^n_pl, linear, shape
    (K,); V: bits^2/W; weights: w_k, shape (K,), default 1/K; slot_s: tau, s. f from P3-A (closed
    form); (p, a) from the P3-C/P3-D alternation, certified by the duality gap or finished by the
    exact joint dual step (module docstring). Raises ValueError on non-finite or negative inputs,
    mismatched shapes, or K eps_bw > 1.
    """
    q, g, v, w = _check_inputs(queue_bits, gain, V, weights, radio, slot_s)
    with np.errstate(all="ignore"):
        f = _frequency(q, v, w, compute, slot_s)
        a, p, mu, rounds = _solve_p3b(_coefficients(q, g, v, w, radio, slot_s), control)
    return _finish(f, p, a, q, g, v, w, compute, radio, slot_s, rounds, mu)


def allocate_even(
    queue_bits: ArrayLike, gain: ArrayLike, V: float = 6e9, *, weights: ArrayLike | None = None,
    compute: Compute = DEFAULT_COMPUTE, radio: Radio = DEFAULT_RADIO, slot_s: float = 0.5,
    control: Lyapunov = DEFAULT_CONTROL,
) -> SlotAllocation:
    """Even-bandwidth baseline (MODEL.md §1.12): a = 1/K, f = f* (P3-A), p = p*(a = 1/K) (P3-C)."""
    q, g, v, w = _check_inputs(queue_bits, gain, V, weights, radio, slot_s)
    a = np.full(q.shape[0], 1.0 / q.shape[0])
    with np.errstate(all="ignore"):
        f = _frequency(q, v, w, compute, slot_s)
        p = _power(a, _coefficients(q, g, v, w, radio, slot_s))
    return _finish(f, p, a, q, g, v, w, compute, radio, slot_s, 0, 0.0)


def allocate_edge_only(
    queue_bits: ArrayLike, gain: ArrayLike, V: float = 6e9, *, weights: ArrayLike | None = None,
    compute: Compute = DEFAULT_COMPUTE, radio: Radio = DEFAULT_RADIO, slot_s: float = 0.5,
    control: Lyapunov = DEFAULT_CONTROL,
) -> SlotAllocation:
    """Edge-only baseline (MODEL.md §1.12): f = f* (P3-A), p = 0 (nothing offloaded), a = 1/K (unused)."""
    q, g, v, w = _check_inputs(queue_bits, gain, V, weights, radio, slot_s)
    k = q.shape[0]
    with np.errstate(all="ignore"):
        f = _frequency(q, v, w, compute, slot_s)
    return _finish(f, np.zeros(k), np.full(k, 1.0 / k), q, g, v, w, compute, radio, slot_s, 0, 0.0)


def allocate_offload_only(
    queue_bits: ArrayLike, gain: ArrayLike, V: float = 6e9, *, weights: ArrayLike | None = None,
    compute: Compute = DEFAULT_COMPUTE, radio: Radio = DEFAULT_RADIO, slot_s: float = 0.5,
    control: Lyapunov = DEFAULT_CONTROL,
) -> SlotAllocation:
    """Offload-only baseline (MODEL.md §1.12): f = 0, (p, a) the P3-B optimum exactly as in `allocate`."""
    q, g, v, w = _check_inputs(queue_bits, gain, V, weights, radio, slot_s)
    with np.errstate(all="ignore"):
        a, p, mu, rounds = _solve_p3b(_coefficients(q, g, v, w, radio, slot_s), control)
    return _finish(np.zeros(q.shape[0]), p, a, q, g, v, w, compute, radio, slot_s, rounds, mu)


def allocate_max_load(
    queue_bits: ArrayLike, gain: ArrayLike, V: float = 6e9, *, weights: ArrayLike | None = None,
    compute: Compute = DEFAULT_COMPUTE, radio: Radio = DEFAULT_RADIO, slot_s: float = 0.5,
    control: Lyapunov = DEFAULT_CONTROL,
) -> SlotAllocation:
    """Max-processing-load baseline (MODEL.md §1.12): f = f_max, p = P_max, a = 1/K (85 W per UAV)."""
    q, g, v, w = _check_inputs(queue_bits, gain, V, weights, radio, slot_s)
    k = q.shape[0]
    return _finish(np.full(k, compute.f_max_hz), np.full(k, radio.p_max_w), np.full(k, 1.0 / k),
                   q, g, v, w, compute, radio, slot_s, 0, 0.0)


Allocator = Callable[..., SlotAllocation]
"""Signature shared by every scheme: (queue_bits, gain, V, *, weights, compute, radio, slot_s, control)."""

ALLOCATORS: dict[str, Allocator] = {
    "lyapunov": allocate,
    "even": allocate_even,
    "edge": allocate_edge_only,
    "offload": allocate_offload_only,
    "maxload": allocate_max_load,
}
"""Resource schemes by name (MODEL.md §1.12): the proposed one and the four baselines."""
