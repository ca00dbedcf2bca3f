"""Three clocks to one: the audio's. MIDI and mocap are put on the audio's time line by a linear map
``t_audio = offset + (1 + drift) · t_other`` fitted per recording.

**MIDI -> audio.** The audio's onset strength (librosa, on the audio decimated to about 6 kHz,
which keeps the violin's fundamentals and first harmonics: 85 ms windows, 5 ms hop, frames time
stamped at their centres) is cross-correlated with the MIDI's onset train (one Gaussian of 10 ms
per onset) over the search range; the coarse offset is then refined by the median distance
between each MIDI onset and the audio onset peak within 40 ms of it (robust to notes the audio
does not show and onsets the MIDI lacks). Over a long take the clocks drift apart, so this is done
in windows (``WINDOW_S`` long, ``HOP_S`` apart): each window gives a local offset, a robust line
through them gives the offset and the drift (applied when it exceeds ``DRIFT_SIGNIFICANCE`` standard
errors and adds up to more than ``DRIFT_MIN_ACCUMULATED_S`` over the take; otherwise the offset is
the windows' mean). A take shorter than ``MIN_WINDOWS_FOR_DRIFT``
windows gets one fit over its whole length and no drift.

**Mocap -> audio.** A sync event wins where there is one:

* a timecode: the C3D's ``TIMECODE:START`` (``HH:MM:SS:FF``, at ``TIMECODE:RATE`` frames per
  second, plus ``TIMECODE:SUBFRAME``) against the audio's start timecode (a Broadcast WAV's
  ``bext`` time reference, or ``audio_timecode`` in the sidecar);
* a clap: two markers (the map's ``sync.clap``, e.g. on a clapperboard's arms or on the two hands)
  that meet; the clap is the frame of their closest approach (refined between frames), and in the
  audio the loudest transient above 2 kHz within the search range.

Otherwise the bow changes read from the bow's pose (each reversal of the bow's speed along its
hair, timed when the new stroke comes up to speed, :func:`bow_change_times`) are matched with the
audio's onsets exactly as the MIDI's onsets are. A sync event gives the offset; the drift still comes from
the windowed correlation when the take is long enough.

**Confidence.** Each fit reports its correlation peak (Pearson r), the margin of the peak over the
next-best lag more than 0.1 s away, the share of events matched with an audio onset, and for
windowed fits the share of windows that agree with the line (within ``INLIER_S``) and the line's
residual. A fit is low-confidence when the margin or a share is small; the import then warns,
naming the take, and ``--offset-midi`` / ``--offset-mocap`` override.

**Precision.** The onset strength of a bowed note peaks a few milliseconds after the note starts
(the attack): on the synthetic violinist the MIDI fits land 1-5 ms late and the bow-change fits
within 10 ms either way, inside a frame at 60 fps. A timecode or a clap has no such bias.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal

#: Correlation windows (s) for the drift fit.
WINDOW_S = 30.0
HOP_S = 15.0
MIN_WINDOWS_FOR_DRIFT = 4
#: A fitted drift is applied only when it exceeds this many standard errors and adds up to more than
#: ``DRIFT_MIN_ACCUMULATED_S`` over the windows' span (less is within the content-dependent bias of
#: the onset detectors, about ±10 ms, and within a frame or two).
DRIFT_SIGNIFICANCE = 3.0
DRIFT_MIN_ACCUMULATED_S = 0.03
#: A window's refined local offset agrees with the fitted line within this (s); coarse ones within
#: ``COARSE_INLIER_S``; an event matches an audio onset within ``MATCH_TOL_S``.
INLIER_S = 0.015
COARSE_INLIER_S = 0.04
MATCH_TOL_S = 0.04
#: Onset envelope: hop (s), window (s), target sample rate (Hz).
ENV_HOP_S = 0.005
ENV_WINDOW_S = 0.085
ENV_RATE_HZ = 6000
#: Gaussian width (s) of one event in an event train.
EVENT_SIGMA_S = 0.01
#: Low confidence: the peak's margin over the next-best lag, and the share of agreeing windows.
MIN_MARGIN = 0.1
MIN_INLIER_SHARE = 0.6
MIN_MATCHED_SHARE = 0.4
#: A bow change is timed when the new stroke reaches this speed along the hair (m/s).
BOW_CHANGE_SPEED = 0.1
#: The clap markers must come this close (m) to count as a clap.
CLAP_MAX_DISTANCE = 0.03


@dataclass
class ClockFit:
    """``t_audio = offset_s + (1 + drift) · t_other``."""

    clock: str  # "midi" or "mocap"
    offset_s: float
    drift: float = 0.0
    method: str = "correlation"  # correlation | timecode | clap | override | none
    drift_method: str = "none"  # windows | override | none
    confidence: float = 1.0
    low_confidence: bool = False
    details: dict = field(default_factory=dict)

    def to_audio(self, t: np.ndarray | float) -> np.ndarray:
        return self.offset_s + (1.0 + self.drift) * np.asarray(t, np.float64)

    def from_audio(self, t: np.ndarray | float) -> np.ndarray:
        return (np.asarray(t, np.float64) - self.offset_s) / (1.0 + self.drift)

    def summary(self) -> dict:
        return {
            "offset_s": round(float(self.offset_s), 5), "drift_ppm": round(float(self.drift) * 1e6, 1),
            "method": self.method, "drift_method": self.drift_method, "confidence": round(float(self.confidence), 3),
            "low_confidence": bool(self.low_confidence), **self.details,
        }  # fmt: skip

    def describe(self) -> str:
        d = self.details
        bits = [f"{self.clock} -> audio: offset {self.offset_s:+.4f} s, drift "
                f"{self.drift * 1e6:+.0f} ppm ({self.method}"]
        if self.drift_method != "none":
            bits[0] += f", drift from {self.drift_method}"
        bits[0] += ")"
        if "peak_r" in d:
            bits.append(f"peak r {d['peak_r']:.2f}, margin {d['margin']:.2f}")
        if "windows" in d:
            bits.append(f"{d['inliers']}/{d['windows']} windows agree, residual {d['residual_ms']:.1f} ms")
        bits.append(f"confidence {self.confidence:.2f}" + (" (LOW)" if self.low_confidence else ""))
        return "; ".join(bits)


# --- signals ----------------------------------------------------------------------------------------


def onset_envelope(audio: np.ndarray, sr: int) -> tuple[np.ndarray, float]:
    """``(envelope, rate)``: librosa's onset strength of ``audio`` (see the module doc)."""
    import librosa

    y = np.asarray(audio, np.float32)
    dec = max(1, int(sr // ENV_RATE_HZ))
    if dec > 1:
        y = signal.decimate(y, dec, ftype="fir", zero_phase=True).astype(np.float32)
    rate_in = sr / dec
    hop = max(1, int(round(rate_in * ENV_HOP_S)))
    n_fft = 1 << int(np.ceil(np.log2(ENV_WINDOW_S * rate_in)))
    env = librosa.onset.onset_strength(y=y, sr=rate_in, hop_length=hop, n_fft=n_fft, center=False)
    return env.astype(np.float64), rate_in / hop


def event_train(times: np.ndarray, rate: float, n: int, t0: float = 0.0, sigma_s: float = EVENT_SIGMA_S) -> np.ndarray:
    """Gaussians of ``sigma_s`` at ``times`` (s, from ``t0``) sampled at ``rate`` over ``n`` samples."""
    x = np.zeros(n)
    pos = (np.asarray(times, np.float64) - t0) * rate
    half = int(np.ceil(4 * sigma_s * rate))
    k = np.arange(-half, half + 1)
    for p in pos:
        c = int(np.floor(p))
        idx = c + k
        ok = (idx >= 0) & (idx < n)
        if ok.any():
            x[idx[ok]] += np.exp(-0.5 * ((idx[ok] - p) / (sigma_s * rate)) ** 2)
    return x


def _peak(c: np.ndarray, lags: np.ndarray, rate: float) -> tuple[float, float, float]:
    """``(lag_s, peak, margin)`` of a correlation curve: the best lag (refined by a parabola) and
    its margin over the best lag more than 0.1 s away."""
    i = int(np.argmax(c))
    d = 0.0
    if 0 < i < len(c) - 1:
        y0, y1, y2 = c[i - 1], c[i], c[i + 1]
        den = y0 - 2 * y1 + y2
        d = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    far = np.abs(lags - lags[i]) > 0.1 * rate
    second = c[far].max() if far.any() else -np.inf
    peak = float(c[i])
    margin = float((peak - second) / abs(peak)) if peak > 0 and np.isfinite(second) else 0.0
    return (lags[i] + d) / rate, peak, max(margin, 0.0)


def correlate(
    env: np.ndarray, rate: float, events: np.ndarray, lo: float, hi: float, span: tuple[float, float] | None = None
) -> tuple[float, float, float]:
    """The offset ``o`` in ``[lo, hi]`` (s) that best lines up ``events`` (times, other clock) with
    the envelope (audio clock, starting at 0): ``env(t + o)`` against ``train(t)``. Only the events
    within ``span`` (other clock) count. Returns ``(offset, pearson_r, margin)``."""
    ev = np.asarray(events, np.float64)
    if span is not None:
        ev = ev[(ev >= span[0]) & (ev < span[1])]
        t0, t1 = span
    else:
        t0, t1 = (ev.min() - 1.0, ev.max() + 1.0) if len(ev) else (0.0, 1.0)
    if len(ev) < 2:
        return float("nan"), 0.0, 0.0
    n = int(np.ceil((t1 - t0) * rate)) + 1
    train = event_train(ev, rate, n, t0)
    # The envelope segment that can overlap the train at any lag in [lo, hi].
    a0 = int(np.floor((t0 + lo) * rate))
    a1 = int(np.ceil((t0 + hi) * rate)) + n
    seg = np.zeros(a1 - a0)
    s0, s1 = max(a0, 0), min(a1, len(env))
    if s1 <= s0:
        return float("nan"), 0.0, 0.0
    seg[s0 - a0 : s1 - a0] = env[s0:s1]
    tz = train - train.mean()
    c = signal.correlate(seg, tz, mode="valid", method="fft")  # c[k] = Σ seg[k + j] tz[j], k = 0..len(seg)-n
    # Pearson normalisation per lag (the envelope's local mean and energy over the train's support).
    cs = np.concatenate([[0.0], np.cumsum(seg)])
    cs2 = np.concatenate([[0.0], np.cumsum(seg * seg)])
    k = np.arange(len(c))
    m = (cs[k + n] - cs[k]) / n
    var = np.maximum((cs2[k + n] - cs2[k]) / n - m * m, 1e-18)
    r = c / (n * np.sqrt(var) * tz.std())
    lags = k + a0 - int(np.floor(t0 * rate))  # in samples: offset = lag / rate (+ sub-sample)
    lag_s, peak, margin = _peak(r, lags.astype(np.float64), rate)
    # Correct the floor() of t0 * rate: lags count from floor(t0 * rate).
    lag_s += (np.floor(t0 * rate) - t0 * rate) / rate
    return float(np.clip(lag_s, lo, hi)), peak, margin


def onset_peaks(env: np.ndarray, rate: float) -> np.ndarray:
    """Times (s) of the envelope's onset peaks (librosa's peak picking; 50 ms apart at least)."""
    import librosa

    if len(env) < 3:
        return np.zeros(0)
    ref = float(np.percentile(env, 99)) if np.any(env > 0) else 1.0
    w = max(1, int(round(0.03 * rate)))
    pk = librosa.util.peak_pick(
        env, pre_max=w, post_max=w, pre_avg=4 * w, post_avg=4 * w, delta=0.05 * ref, wait=max(1, int(0.05 * rate))
    )
    out = []
    for i in pk:  # refine between samples
        if 0 < i < len(env) - 1:
            y0, y1, y2 = env[i - 1], env[i], env[i + 1]
            den = y0 - 2 * y1 + y2
            out.append((i + (0.5 * (y0 - y2) / den if den < 0 else 0.0)) / rate)
    return np.array(out)


def match_offset(peaks: np.ndarray, events: np.ndarray, guess: float, tol: float = MATCH_TOL_S) -> tuple[float, float]:
    """``(offset, matched share)``: the median of ``peak - event`` over the events that have an audio
    onset within ``tol`` of ``event + guess`` (robust to events without onsets and onsets without events)."""
    if len(peaks) == 0 or len(events) == 0:
        return float("nan"), 0.0
    target = np.asarray(events) + guess
    k = np.clip(np.searchsorted(peaks, target), 1, len(peaks) - 1)
    near = np.where(np.abs(peaks[k - 1] - target) < np.abs(peaks[k] - target), peaks[k - 1], peaks[k])
    ok = np.abs(near - target) < tol
    if ok.sum() < 2:
        return float("nan"), float(ok.mean())
    return float(np.median(near[ok] - np.asarray(events)[ok])), float(ok.mean())


def _robust_line(t: np.ndarray, o: np.ndarray, w: np.ndarray) -> tuple[float, float, np.ndarray]:
    """``(intercept, slope, inlier mask)`` of ``o ≈ a + b t``: the pair of windows with which the most
    (weighted) windows agree within ``COARSE_INLIER_S`` (all pairs: there are tens), refined by least squares."""
    n = len(t)
    best, best_in = None, None
    for i in range(n):
        for j in range(i + 1, n):
            if t[j] == t[i]:
                continue
            b = (o[j] - o[i]) / (t[j] - t[i])
            a = o[i] - b * t[i]
            inl = np.abs(o - (a + b * t)) < COARSE_INLIER_S
            score = (inl * w).sum()
            if best is None or score > best:
                best, best_in = score, inl
    inl = best_in if best_in is not None else np.ones(n, bool)
    A = np.stack([np.ones(inl.sum()), t[inl]], 1)
    (a, b), *_ = np.linalg.lstsq(A, o[inl], rcond=None)
    return float(a), float(b), inl


def _refit_line(c: np.ndarray, loc: np.ndarray, a: float, b: float, fixed_offset: float | None):
    """The line ``o = a + b t`` refitted to the refined local offsets ``loc`` at window centres ``c`` that lie within
    :data:`INLIER_S` of the coarse line (least squares; only the drift when the offset is fixed). Returns ``(a, b,
    inliers, residuals, the drift's standard error)``."""
    inl = np.isfinite(loc) & (np.abs(loc - (a + b * c)) < INLIER_S)
    if inl.sum() >= 2:
        if fixed_offset is None:
            A = np.stack([np.ones(inl.sum()), c[inl]], 1)
            (a, b), *_ = np.linalg.lstsq(A, loc[inl], rcond=None)
        else:
            b = float(np.sum(c[inl] * (loc[inl] - a)) / np.sum(c[inl] ** 2))
    res = loc[inl] - (a + b * c[inl]) if inl.any() else np.array([np.nan])
    se = float(np.std(res) / (np.std(c[inl]) * np.sqrt(inl.sum()))) if inl.sum() > 2 else float("nan")
    return a, b, inl, res, se


def fit_clock(
    clock: str, env: np.ndarray, rate: float, events: np.ndarray, other_span: tuple[float, float],
    max_offset_s: float, fixed_offset: float | None = None, peaks: np.ndarray | None = None,
) -> ClockFit:  # fmt: skip
    """Fit ``t_audio = offset + (1 + drift) t_other`` from the event times ``events`` (other clock)
    against the audio's onset envelope: a coarse cross-correlation finds the offset within
    ``±max_offset_s``, then the median distance of matched events to the audio's onset peaks
    refines it (see the module doc). ``other_span``: the other clock's ``(start, end)`` (s).
    ``fixed_offset``: the offset is known (a sync event); only the drift is fitted."""
    events = np.sort(np.asarray(events, np.float64))
    if peaks is None:
        peaks = onset_peaks(env, rate)
    t0, t1 = other_span
    dur = t1 - t0
    lo, hi = (-max_offset_s, max_offset_s) if fixed_offset is None else (fixed_offset - 0.2, fixed_offset + 0.2)
    starts = np.arange(t0, t1 - WINDOW_S + 1e-9, HOP_S) if dur >= WINDOW_S else np.zeros(0)
    none = ClockFit(clock, fixed_offset or 0.0, method="none", confidence=0.0, low_confidence=True,
                    details={"reason": "too few events to correlate"})  # fmt: skip
    if len(starts) < MIN_WINDOWS_FOR_DRIFT:
        fit = _fit_offset_only(clock, env, rate, events, peaks, lo, hi, other_span, fixed_offset)
        return none if fit is None else fit
    # Windows: a coarse full-range search each, a robust line through them, then refined local offsets.
    c, o, r, m = _window_offsets(env, rate, events, lo, hi, starts)
    if len(c) < 2:
        return none
    a, b, _ = _robust_line(c, o, np.clip(m, 0.02, 1.0))
    if fixed_offset is not None:
        a = fixed_offset
    loc, shares = _refined_window_offsets(peaks, events, c, a, b)
    a, b, inl, res, se = _refit_line(c, loc, a, b, fixed_offset)
    share = float(inl.mean())
    # A drift that the windows do not tell apart from zero is not applied (it would only tilt the
    # line by the local offsets' noise): the offset is then their mean.
    span = float(c[inl].max() - c[inl].min()) if inl.any() else 0.0
    b_fit = b
    significant = bool(np.isfinite(se) and abs(b) > DRIFT_SIGNIFICANCE * se and abs(b) * span > DRIFT_MIN_ACCUMULATED_S)
    if not significant and fixed_offset is None and inl.any():
        a, b = float(np.mean(loc[inl])), 0.0
        res = loc[inl] - a
    elif not significant:
        b = 0.0
    margin = float(np.median(m[inl])) if inl.any() else 0.0
    matched = float(np.median(shares[inl])) if inl.any() else 0.0
    # The local offset o(t) = t_audio - t = a + b t, so t_audio = a + (1 + b) t.
    return ClockFit(
        clock, float(a), float(b), method="correlation" if fixed_offset is None else "sync", drift_method="windows",
        confidence=float(np.clip(min(share / MIN_INLIER_SHARE, margin / (2 * MIN_MARGIN), matched / MIN_INLIER_SHARE),
                                 0, 1)),
        low_confidence=share < MIN_INLIER_SHARE or margin < MIN_MARGIN or matched < MIN_MATCHED_SHARE,
        details={
            "peak_r": round(float(np.median(r[inl])) if inl.any() else 0.0, 3), "margin": round(margin, 3),
            "matched": round(matched, 3), "windows": int(len(c)), "inliers": int(inl.sum()),
            "residual_ms": round(float(np.sqrt(np.mean(res**2)) * 1e3), 2),
            "drift_se_ppm": round(se * 1e6, 1) if np.isfinite(se) else None, "drift_significant": significant,
            "drift_fitted_ppm": round(float(b_fit) * 1e6, 1),
        },
    )  # fmt: skip


def _fit_offset_only(
    clock: str, env: np.ndarray, rate: float, events: np.ndarray, peaks: np.ndarray, lo: float, hi: float,
    span: tuple[float, float], fixed_offset: float | None,
) -> ClockFit | None:
    """:func:`fit_clock` over too short a span to fit a drift: one correlation over the whole span,
    refined by the matched onset peaks (None when the correlation finds nothing)."""
    coarse, r, margin = correlate(env, rate, events, lo, hi, span)
    if not np.isfinite(coarse):
        return None
    off, share = match_offset(peaks, events, coarse)
    if not np.isfinite(off):
        off = coarse
    conf = float(np.clip(min(margin / (2 * MIN_MARGIN), share / MIN_INLIER_SHARE), 0, 1))
    fit = ClockFit(clock, off if fixed_offset is None else fixed_offset, 0.0, confidence=conf,
                   low_confidence=margin < MIN_MARGIN or share < MIN_MATCHED_SHARE,
                   details={"peak_r": round(r, 3), "margin": round(margin, 3), "matched": round(share, 3)})  # fmt: skip
    if fixed_offset is not None:
        fit.method = "sync"
        fit.details["correlation_offset_s"] = round(off, 5)
    return fit


def _window_offsets(
    env: np.ndarray, rate: float, events: np.ndarray, lo: float, hi: float, starts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(centres, offsets, peak_r, margins)`` of the correlation windows (:data:`WINDOW_S` from each
    of ``starts``) whose coarse search finds an offset in ``[lo, hi]``."""
    c, o, r, m = [], [], [], []
    for s0 in starts:
        oo, rr, mm = correlate(env, rate, events, lo, hi, (s0, s0 + WINDOW_S))
        if np.isfinite(oo):
            c.append(s0 + WINDOW_S / 2), o.append(oo), r.append(rr), m.append(mm)
    return tuple(np.array(x) for x in (c, o, r, m))


def _refined_window_offsets(
    peaks: np.ndarray, events: np.ndarray, c: np.ndarray, a: float, b: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(offsets, matched shares)`` per window centre ``c``: its events matched with the audio's
    onset peaks around the line ``a + b·c`` (:func:`match_offset`)."""
    loc, shares = [], []
    for cc in c:
        sel = events[(events >= cc - WINDOW_S / 2) & (events < cc + WINDOW_S / 2)]
        oo, sh = match_offset(peaks, sel, a + b * cc)
        loc.append(oo), shares.append(sh)
    return np.array(loc), np.array(shares)


# --- events from the recordings ---------------------------------------------------------------------


def midi_onsets(midi) -> np.ndarray:
    """Unique note onsets (s, the MIDI's clock); a double stop counts once."""
    t = sorted(n.start for inst in midi.instruments if not inst.is_drum for n in inst.notes)
    out: list[float] = []
    for x in t:
        if not out or x - out[-1] > 0.02:
            out.append(x)
    return np.array(out)


def bow_change_times(violin: np.ndarray, bow: np.ndarray, fps: float) -> np.ndarray:
    """Bow changes (s, the mocap's clock) from the violin's and bow's world poses ``[F, 4, 3]``.

    The bow's speed along its hair, relative to the violin, is smoothed (Gaussian, σ 1/60 s); at
    each reversal the change is timed when the new stroke reaches :data:`BOW_CHANGE_SPEED` (the
    sound of a new stroke builds as the bow comes up to speed, which is when the audio's onset
    strength peaks), refined between frames. Reversals that never reach it (jitter of a resting
    bow) are not changes; changes closer than 50 ms are one."""
    from scipy.ndimage import gaussian_filter1d

    from violin_lightning import geometry

    local = geometry.pose_to_local(np.asarray(bow, np.float64), np.asarray(violin, np.float64))
    ok = np.isfinite(local).all((1, 2))
    if ok.sum() < 8:
        return np.zeros(0)
    if not ok.all():  # gaps: linear interpolation (a change inside a gap is lost)
        idx = np.arange(len(local))
        flat = local.reshape(len(local), -1)
        for k in range(flat.shape[1]):
            flat[~ok, k] = np.interp(idx[~ok], idx[ok], flat[ok, k])
        local = flat.reshape(local.shape)
    u = local[:, :3, 0]
    v = (np.gradient(local[:, 3], axis=0) * fps * u).sum(-1)
    v = gaussian_filter1d(v, sigma=max(fps / 60.0, 0.5), mode="nearest")
    thr = BOW_CHANGE_SPEED
    out: list[float] = []
    cross = np.flatnonzero(np.sign(v[1:]) * np.sign(v[:-1]) < 0)
    horizon = int(0.5 * fps)
    for i in cross:
        sgn = np.sign(v[i + 1])
        seg = sgn * v[i + 1 : i + 1 + horizon]
        above = np.flatnonzero(seg >= thr)
        if not len(above):
            continue
        j = i + 1 + int(above[0])
        prev = sgn * v[j - 1]
        f = (j - 1) + (thr - prev) / (sgn * v[j] - prev) if sgn * v[j] != prev else float(j)
        if ok[min(j, len(ok) - 1)]:
            t = f / fps
            if not out or t - out[-1] > 0.05:
                out.append(t)
    return np.array(out)


def clap_time(a: np.ndarray, b: np.ndarray, fps: float) -> tuple[float, float] | None:
    """``(time s, distance m)`` of the closest approach of two markers ``[F, 3]`` (the clap), or
    None when they never come within :data:`CLAP_MAX_DISTANCE`."""
    d = np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)
    if not np.isfinite(d).any():
        return None
    i = int(np.nanargmin(d))
    if d[i] > CLAP_MAX_DISTANCE:
        return None
    f = float(i)
    if 0 < i < len(d) - 1 and np.isfinite(d[i - 1]) and np.isfinite(d[i + 1]):
        # The distance closes and opens linearly around contact: the crossing of the two lines.
        left, right = d[i - 1] - d[i], d[i + 1] - d[i]
        if left > 0 and right > 0:
            f += 0.5 * (left - right) / max(left, right)
    return f / fps, float(d[i])


def audio_clap_time(audio: np.ndarray, sr: int, lo: float, hi: float) -> tuple[float, float]:
    """``(time s, strength)`` of the clap in the audio within ``[lo, hi]``: the loudest transient
    above 2 kHz (where a clap is loud and a violin quiet), timed where its 1 ms envelope first
    reaches half its peak. ``strength``: that peak over the window's median envelope."""
    i0, i1 = max(int(lo * sr), 0), min(int(hi * sr) + 1, len(audio))
    if i1 - i0 < int(0.01 * sr):
        return float("nan"), 0.0
    pad = int(0.01 * sr)
    a0 = max(i0 - pad, 0)
    x = np.asarray(audio[a0 : min(i1 + pad, len(audio))], np.float64)
    sos = signal.butter(4, min(2000.0, 0.45 * sr) / (0.5 * sr), btype="high", output="sos")
    e = np.abs(signal.sosfiltfilt(sos, x))
    w = max(1, int(0.001 * sr))
    e = np.convolve(e, np.ones(w) / w, mode="same")
    inner = e[i0 - a0 : i1 - a0]
    k = int(np.argmax(inner)) + (i0 - a0)
    peak = e[k]
    j = k
    while j > 0 and e[j - 1] >= 0.5 * peak:
        j -= 1
    med = float(np.median(inner)) or 1e-12
    return (a0 + j) / sr, float(peak / med)


_TC = re.compile(r"^\s*(\d{1,2})[:;](\d{2})[:;](\d{2})[:;.](\d{1,3})\s*$")


def parse_timecode(tc: str, rate: float, path=None) -> float:
    """``"HH:MM:SS:FF"`` at ``rate`` frames per second -> seconds since midnight."""
    m = _TC.match(str(tc))
    if not m:
        from violin_lightning.errors import RecordingError

        raise RecordingError(path or "timecode", f"bad timecode {tc!r} (expected HH:MM:SS:FF)")
    h, mi, s, f = (int(g) for g in m.groups())
    return 3600.0 * h + 60.0 * mi + s + f / float(rate)


def format_timecode(seconds: float, rate: float) -> tuple[str, float]:
    """``("HH:MM:SS:FF", subframe in [0, 1))`` of ``seconds`` since midnight at ``rate`` frames/s."""
    frames = seconds * rate
    whole = int(np.floor(frames + 1e-9))
    sub = frames - whole
    f = whole % int(round(rate))
    s = whole // int(round(rate))
    return f"{s // 3600:02d}:{(s // 60) % 60:02d}:{s % 60:02d}:{f:02d}", float(sub)


def bwf_time_reference(path: Path) -> float | None:
    """Seconds since midnight of a Broadcast WAV's first sample (its ``bext`` TimeReference), or None."""
    try:
        with open(path, "rb") as f:
            head = f.read(12)
            if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
                return None
            sr = None
            ref = None
            while True:
                ch = f.read(8)
                if len(ch) < 8:
                    break
                cid, size = ch[:4], struct.unpack("<I", ch[4:])[0]
                if cid == b"fmt ":
                    data = f.read(size)
                    sr = struct.unpack("<I", data[4:8])[0]
                elif cid == b"bext" and size >= 346:
                    data = f.read(size)
                    lo, hi = struct.unpack("<II", data[338:346])
                    ref = lo + (hi << 32)
                else:
                    f.seek(size, 1)
                if size % 2:
                    f.seek(1, 1)
                if sr is not None and ref is not None:
                    return ref / sr
    except OSError:
        return None
    return None


def add_bwf_time_reference(path: Path, seconds: float) -> None:
    """Insert a ``bext`` chunk with the TimeReference of ``seconds`` since midnight into a WAV file."""
    import soundfile as sf

    sr = sf.info(str(path)).samplerate
    raw = Path(path).read_bytes()
    bext = bytearray(602)
    ref = int(round(seconds * sr))
    bext[338:346] = struct.pack("<II", ref & 0xFFFFFFFF, ref >> 32)
    chunk = b"bext" + struct.pack("<I", len(bext)) + bytes(bext)
    body = raw[12:] + chunk
    Path(path).write_bytes(b"RIFF" + struct.pack("<I", 4 + len(body)) + b"WAVE" + body)
