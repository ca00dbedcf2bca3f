"""Marker processing shared by every import: gap filling, low-pass filtering, resampling, the
rigid fits of the violin and the bow, and the calibration of their templates from a static trial.

**Gaps** follow the data pipeline's rules (``data/cache.py``): a marker's NaN run of up to
``max_gap_frames`` take frames inside the recording is filled (here by a cubic through the 4
samples on each side, which keeps curvature better than the cache's linear fill); longer runs and
runs at the ends stay NaN, so the joints that need that marker are NaN there and the cache masks
those frames. The rigid fits need no filled markers: a violin or bow marker that is missing is
left out of that frame's fit (``geometry.kabsch`` with missing markers).

**Fill error.** A fill is only as good as the motion across the gap is smooth: a cubic through the
hand's samples either side of a bow change misses the change (up to 115 mm on the synthetic
violinist's right hand in 12-frame gaps). Each fill's error is estimated (:func:`fill_error`) from the
motion near the gap and across it; a fill estimated above ``max_fill_error_mm``
(:data:`MAX_FILL_ERROR_MM` by default), or one with nothing to test it on, is not made: the run stays
missing (``recording.py`` masks its frames in the take).

**Filter.** Every import low-passes the markers with a zero-phase Butterworth filter
(2nd order, run forward and backward: 4th-order magnitude, no lag), at ``lowpass_hz`` (12 Hz by
default: above the vibrato, 5-7 Hz, and the bow's reversals; a common cut-off for marker data of
hand motion). Each run of present samples is filtered on its own.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from violin_lightning import geometry

#: Gap fills whose estimated error (:func:`fill_error`) is over this many millimetres are masked.
MAX_FILL_ERROR_MM = 10.0
#: :func:`fill_error` tests the fill on runs of measured samples within this many seconds of the gap.
FILL_PROBE_S = 1.0
#: Fewest present markers of a rigid fit.
MIN_RIGID_MARKERS = 3
#: A rigid object whose residual exceeds the threshold in more than this fraction of its fitted
#: frames is not rigid (a wrong label, a wrong template): an error, not gaps.
NONRIGID_FRACTION = 0.5


def runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """Runs ``[start, end)`` of True in a 1-D boolean array."""
    f = np.concatenate([[False], np.asarray(flags, bool), [False]]).astype(np.int8)
    d = np.diff(f)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _cubic_fill_operator(length: int, context: int = 4) -> np.ndarray:
    """``W [length, 2 context]``: the least-squares cubic through ``context`` samples either side of a run of
    ``length`` (at offsets ``-context..-1`` and ``length..length+context-1``), evaluated on the run."""
    t = np.concatenate([np.arange(-context, 0), np.arange(length, length + context)]).astype(np.float64)
    return np.vander(np.arange(length, dtype=np.float64), 4) @ np.linalg.pinv(np.vander(t, 4))


def _context(ok: np.ndarray, s: int, e: int, context: int) -> tuple[np.ndarray, np.ndarray]:
    """The present samples a fill of ``[s, e)`` reads: up to ``context`` on each side, within ``3 context``
    frames of the run."""
    left = np.flatnonzero(ok[max(0, s - 3 * context) : s])[-context:] + max(0, s - 3 * context)
    right = np.flatnonzero(ok[e : e + 3 * context])[:context] + e
    return left, right


def fill_error(X: np.ndarray, ok: np.ndarray, s: int, e: int, reach: int, context: int = 4) -> float:
    """The estimated error (the unit of ``X``) of filling the run ``[s, e)`` of one marker's trajectory
    ``X [F, 3]`` (``ok [F]``: present), the larger of two:

    - **nearby:** the largest 3-D error the cubic fill makes on every run of ``e - s`` present samples
      within ``reach`` frames of the gap whose ``context`` samples either side are present too, hidden and
      filled from them (how the motion around the gap fares);
    - **across:** how far the lines through the ``context`` samples on either side of the gap miss each
      other at its middle (a reversal or a lift inside the gap, which no nearby run shows).

    NaN when either cannot be made (no such nearby run; fewer than 2 samples on a side)."""
    L, F = e - s, len(ok)
    left, right = _context(ok, s, e, context)
    if len(left) < 2 or len(right) < 2:
        return float("nan")
    mid = 0.5 * (s + e - 1)
    ends = [np.linalg.lstsq(np.vander(idx - mid, 2), X[idx], rcond=None)[0][1] for idx in (left, right)]
    across = float(np.linalg.norm(ends[0] - ends[1]))  # each line's value at the gap's middle
    n = L + 2 * context
    lo, hi = max(0, s - reach - n), min(F, e + reach + n)
    seg = ok[lo:hi]
    if len(seg) < n:
        return float("nan")
    c = np.concatenate([[0], np.cumsum(seg, dtype=np.int64)])
    starts = lo + np.flatnonzero(c[n:] - c[:-n] == n)
    if not len(starts):
        return float("nan")
    around = np.r_[0:context, context + L : n]
    pred = np.einsum("lk,pkd->pld", _cubic_fill_operator(L, context), X[starts[:, None] + around[None]])
    meas = X[starts[:, None] + context + np.arange(L)[None]]
    return max(float(np.linalg.norm(pred - meas, axis=-1).max()), across)


def fill_gaps(
    points: np.ndarray, max_gap: int, context: int = 4, columns: np.ndarray | None = None,
    max_error: float | None = None, reach: int = 0,
) -> tuple[np.ndarray, np.ndarray, list[list]]:
    """Fill interior NaN runs of at most ``max_gap`` frames of each marker of ``points [F, M, 3]``
    (of the markers where ``columns [M]`` is True, default all).

    Returns ``(filled, was_filled [F, M] bool, runs)`` where ``runs[m]`` lists every missing run of
    marker ``m`` as ``(start, end, filled, error)``. A run is filled by the least-squares cubic through up
    to ``context`` present samples on each side (a line when fewer than 4 are available). ``max_error``
    (the unit of ``points``): a run whose :func:`fill_error` (over ``reach`` frames) exceeds it, or cannot
    be estimated, is left missing; ``error`` is that estimate (None where none was made).
    """  # fmt: skip
    P = np.array(points, dtype=np.float64, copy=True)
    F, M, _ = P.shape
    missing = np.isnan(P).any(-1)
    was = np.zeros((F, M), bool)
    out: list[list] = [[] for _ in range(M)]
    for m in np.flatnonzero(missing.any(0)):
        ok = ~missing[:, m]
        for s, e in runs(missing[:, m]):
            fill = 0 < s and e < F and e - s <= max_gap and (columns is None or bool(columns[m]))
            err = None
            if fill and max_error is not None:
                err = fill_error(points[:, m], ok, s, e, reach, context)
                fill = bool(err <= max_error)  # NaN (no run to test on): not filled
            out[m].append((s, e, bool(fill), err))
            if not fill:
                continue
            left, right = _context(ok, s, e, context)
            idx = np.concatenate([left, right])
            t = (idx - s).astype(np.float64)
            deg = 3 if len(idx) >= 4 else 1
            V = np.vander(t, deg + 1)
            coef, *_ = np.linalg.lstsq(V, P[idx, m], rcond=None)
            tt = np.arange(0, e - s, dtype=np.float64)
            P[s:e, m] = np.vander(tt, deg + 1) @ coef
            was[s:e, m] = True
    return P, was, out


def lowpass(points: np.ndarray, fps: float, cutoff_hz: float, order: int = 2) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``points [F, ...]`` along frames, per run of present samples
    (runs too short for the filter's padding are left as they are). ``cutoff_hz <= 0``: unchanged."""
    if cutoff_hz is None or cutoff_hz <= 0:
        return points
    if cutoff_hz >= 0.5 * fps:
        raise ValueError(f"low-pass cut-off {cutoff_hz} Hz is not below the Nyquist frequency {0.5 * fps} Hz")
    sos = signal.butter(order, cutoff_hz / (0.5 * fps), output="sos")
    F = points.shape[0]
    X = np.array(points, dtype=np.float64, copy=True).reshape(F, -1)
    pad = 3 * (2 * len(sos) + 1)
    bad = np.isnan(X)
    if not bad.any():
        if F > pad:
            X = signal.sosfiltfilt(sos, X, axis=0)
        return X.reshape(points.shape)
    # Columns that share a missing pattern are filtered together.
    patterns: dict[bytes, list[int]] = {}
    for c in range(X.shape[1]):
        patterns.setdefault(np.packbits(bad[:, c]).tobytes(), []).append(c)
    for cols in patterns.values():
        for s, e in runs(~bad[:, cols[0]]):
            if e - s > pad:
                X[s:e, cols] = signal.sosfiltfilt(sos, X[s:e, cols], axis=0)
    return X.reshape(points.shape)


def sample_at(points: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``points [F, ...]`` at fractional frame positions ``frames [N]``; NaN
    outside ``[0, F-1]`` or next to a missing sample. Integer positions give the samples exactly."""
    F = points.shape[0]
    X = np.asarray(points, np.float64).reshape(F, -1)
    f = np.asarray(frames, np.float64)
    i0 = np.floor(f).astype(np.int64)
    a = (f - i0)[:, None]
    inside = (f >= 0) & (f <= F - 1)
    i0c = np.clip(i0, 0, F - 1)
    i1c = np.clip(i0 + 1, 0, F - 1)
    exact = a[:, 0] == 0
    out = np.where(exact[:, None], X[i0c], (1 - a) * X[i0c] + a * X[i1c])
    out[~inside] = np.nan
    return out.reshape((len(f),) + points.shape[1:])


def rigid_fit(P: np.ndarray, template: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pose [F,4,3], rms [F] m, n_used [F])`` of markers ``P [F, K, 3]`` (NaN = missing) on a
    template ``[K, 3]``; frames with fewer than 3 markers are NaN."""
    pose, rms = geometry.kabsch(P, template, min_markers=MIN_RIGID_MARKERS)
    return pose, rms, (~np.isnan(P).any(-1)).sum(-1)


def calibrate_template(P: np.ndarray, tracking: int, landmarks: np.ndarray) -> tuple[np.ndarray, float]:
    """Template ``[K_tracking, 3]`` in the object frame from a static trial ``P [F, K, 3]`` whose first
    ``tracking`` columns are the tracking markers and the rest the landmarks (known object-frame
    positions ``landmarks``). Returns ``(template, landmark rms residual in m)``."""
    pose, rms = geometry.kabsch(P[:, tracking:], landmarks, min_markers=MIN_RIGID_MARKERS)
    local = geometry.points_to_local(P[:, :tracking], pose)  # [F, K, 3]
    with np.errstate(invalid="ignore"):
        return np.nanmean(local, axis=0), float(np.nanmedian(rms))
