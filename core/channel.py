"""UAV-to-cloud channel: distances, block fading, gain and the offload rate (MODEL.md §1.10, §2.2).

Pure numpy over the fleet axis K. The rate formula lives here once; the allocator (cloud) and the
edge queue (agents) both call it.
"""

from __future__ import annotations

import numpy as np

from core.arrays import FloatArray
from core.config import Radio


def cloud_distance_m(uav_xy: FloatArray, radio: Radio) -> FloatArray:
    """d_k, shape (K,), metres: to the gateway (floored at `min_distance_m`) or the fixed distance."""
    xy = np.asarray(uav_xy, dtype=np.float64)
    if radio.distance_mode == "fixed":
        return np.full(xy.shape[0], radio.fixed_distance_m)
    ground = np.hypot(xy[:, 0] - radio.gateway_x_m, xy[:, 1] - radio.gateway_y_m)
    return np.maximum(ground, radio.min_distance_m)


def draw_fading(rng: np.random.Generator, k: int) -> FloatArray:
    """gam_k(t) ~ Exp(1), i.i.d. over UAVs (one block per slot), shape (K,)."""
    return rng.standard_exponential(k)


def channel_gain(fading: FloatArray, distance_m: FloatArray, radio: Radio) -> FloatArray:
    """Gamma_k = gam_k * g0 * (d0 / d_k)^n_pl, linear power gain, shape (K,)."""
    return fading * radio.g0 * (radio.d0_m / distance_m) ** radio.path_loss_exp


def offload_bits(share: FloatArray, p_w: FloatArray, gain: FloatArray, radio: Radio,
                 slot_s: float) -> FloatArray:
    """D_tm,k = a W tau log2(1 + Gamma p / (a N0 W)), bits per slot, shape (K,); 0 where a = 0 or p = 0."""
    a = np.asarray(share, dtype=np.float64)
    w = radio.bandwidth_hz
    snr_per_share = np.asarray(gain, dtype=np.float64) * np.asarray(p_w, dtype=np.float64) / (
        radio.noise_w_per_hz * w)
    with np.errstate(divide="ignore", invalid="ignore"):
        bits = a * w * slot_s * np.log2(1.0 + snr_per_share / a)
    return np.where((a > 0) & (snr_per_share > 0), bits, 0.0)
