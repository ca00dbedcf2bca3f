"""Smooth building blocks: every trajectory of the synthetic violinist is C2. Piecewise-constant
plans are joined by quintic blends, and random motion is a quintic spline through random keys."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import make_interp_spline


def quintic(x: np.ndarray) -> np.ndarray:
    """The C2 quintic blend ``6x⁵ − 15x⁴ + 10x³`` on [0, 1] (clamped outside)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def blend_steps(t: np.ndarray, v0: float, deltas, starts, ends) -> np.ndarray:
    """``v0 + Σ_k Δ_k · quintic((t − start_k)/(end_k − start_k))`` for sorted ``t`` ``[T]``;
    ``deltas`` may be ``[K]`` or ``[K, C]`` (vector steps) -> ``[T]`` or ``[T, C]``."""
    deltas = np.asarray(deltas, dtype=np.float64)
    shape = (len(t),) + deltas.shape[1:]
    out = np.zeros(shape) + v0
    nonzero = np.any(deltas.reshape(len(deltas), -1) != 0, axis=1) if len(deltas) else []
    for d, s, e, nz in zip(deltas, starts, ends, nonzero):
        if not nz:
            continue
        e = max(e, s + 1e-6)
        i0, i1 = np.searchsorted(t, [s, e])
        if i1 < len(t):
            out[i1:] += d
        if i1 > i0:
            w = quintic((t[i0:i1] - s) / (e - s))
            out[i0:i1] += w.reshape((-1,) + (1,) * (deltas.ndim - 1)) * d
    return out


def spline_noise(
    rng: np.random.Generator, t: np.ndarray, rate_hz: float, std: float | np.ndarray, channels: int = 1
) -> np.ndarray:
    """Smooth random motion ``[T, channels]``: a quintic (C4) spline through zero-mean Gaussian keys
    spaced about ``1/rate_hz`` apart (jittered), std ``std`` per channel."""
    # Keys on whole seconds of the span, so that one seed gives one function at any frame rate.
    t0, t1 = np.floor(float(t[0])) - 2.0 / rate_hz, np.ceil(float(t[-1]) + 0.05) + 2.0 / rate_hz
    n = max(int(np.ceil((t1 - t0) * rate_hz)) + 1, 7)
    keys = np.linspace(t0, t1, n)
    keys[1:-1] += rng.uniform(-0.25, 0.25, n - 2) / rate_hz
    vals = rng.normal(0.0, 1.0, (n, channels)) * np.asarray(std, dtype=np.float64)
    return make_interp_spline(keys, vals, k=5)(t)


def smooth(x: np.ndarray, fps: int, seconds: float) -> np.ndarray:
    """Zero-phase smoothing of ``x`` by a quintic spline through its block means (C4)."""
    if len(x) < 8:
        return x
    step = max(int(seconds * fps), 2)
    idx = np.arange(0, len(x), step)
    means = np.array([x[i : i + step].mean() for i in idx])
    centres = idx + 0.5 * (np.minimum(idx + step, len(x)) - idx) - 0.5
    if len(centres) < 6:
        return np.full_like(x, x.mean())
    return make_interp_spline(centres, means, k=5)(np.arange(len(x)))
