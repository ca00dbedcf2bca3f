"""The oracle: the notes a violin motion plays (string, stop, bow strokes), read from the motion with no learning,
the exact inverse of the synthetic violinist."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from violin_lightning.instrument.bow import (
    DOUBLE_STOP_WINDOW_DEG,
    STRING_INCLINATION_DEG,
    _line_closest,
    bow_inclination,
    string_directions,
    velocity_from_bowing,
)
from violin_lightning.instrument.strings import (
    OPEN_STRINGS,
    STRING_LENGTH,
    semitones_from_distance,
    string_endpoints,
)

#: Inclinations of the seven bow states (degrees): G, G+D, D, D+A, A, A+E, E.
_STATE_DEG = np.array([19.5, 13.0, 6.5, 0.0, -6.5, -13.0, -19.5])
#: A fingertip stops a string when its distance to that string is below this fraction of the
#: distance of the third-nearest fingertip (and it is nearer to that string than to any other).
PRESS_RATIO = 0.6
#: A stopping fingertip stops every string within this factor of its distance to the nearest string
#: (a finger lying across two strings stops a fifth).
ACROSS_RATIO = 1.25
#: A fingertip farther than this from every string stops none (m).
PRESS_MAX = 0.025
#: Bow contact: the hair is within this distance (m) of the played string, above the take's floor.
CONTACT_MARGIN = 0.012
#: The take's own hair-string distance floor (its 10th percentile) counts up to this much (m).
CONTACT_FLOOR_MAX = 0.015
#: Shortest run (frames) of a bow direction or of a (string, pitch) label that makes a note.
MIN_RUN = 3


@dataclass
class OracleResult:
    """What :func:`decode` reads from motion.

    ``notes [N,4]``: (onset_s, offset_s, pitch_midi, velocity_1_127). Per frame: ``string [F]``
    (0..3 = G,D,A,E, the lower string of a double stop; −1 = bow not on a string), ``semitone [F]``
    (continuous MIDI pitch of that string: open pitch + stop semitones; NaN without contact),
    ``bow_velocity [F]`` (m/s along the hair, + = down-bow toward the tip), ``bow_position [F]``
    (contact coordinate along the hair from the frog, m), ``contact [F]``; ``double_stop [F]``,
    ``semitone_upper [F]`` (the upper string of a double stop, else NaN), ``beta [F]`` (bow-bridge
    distance, m), ``inclination [F]`` (rad), ``noise_std`` (estimated joint noise, m), ``fps``.
    """

    notes: np.ndarray
    string: np.ndarray
    semitone: np.ndarray
    bow_velocity: np.ndarray
    bow_position: np.ndarray
    contact: np.ndarray
    fps: float
    double_stop: np.ndarray | None = None
    semitone_upper: np.ndarray | None = None
    beta: np.ndarray | None = None
    inclination: np.ndarray | None = None
    noise_std: float = 0.0


def _fill_nan(x: np.ndarray) -> np.ndarray:
    """Linear interpolation over time of NaN frames, per coordinate (edges held)."""
    if not np.isnan(x).any():
        return x
    flat = x.reshape(len(x), -1).copy()
    idx = np.arange(len(x))
    for c in range(flat.shape[1]):
        bad = np.isnan(flat[:, c])
        if bad.all():
            flat[:, c] = 0.0
        elif bad.any():
            flat[bad, c] = np.interp(idx[bad], idx[~bad], flat[~bad, c])
    return flat.reshape(x.shape)


def estimate_noise(x: np.ndarray) -> float:
    """Std (m) of white joint noise in motion ``x [F, R, 3]``, from the median absolute third
    difference over frames and coordinates (the third difference of white noise has std
    ``sqrt(20)·sigma``; smooth motion contributes little)."""
    if len(x) < 8:
        return 0.0
    d3 = np.diff(np.asarray(x, dtype=np.float64), 3, axis=0)
    return float(np.nanmedian(np.abs(d3)) / (0.6745 * np.sqrt(20.0)))


def _smoothing_window(noise: float) -> int:
    """Savitzky-Golay window (odd frames) for a noise std (m): none (1) below 0.3 mm, else 5 frames
    or more, growing by 4 frames per doubling of the noise from 2 mm (9 frames)."""
    if noise < 3e-4:
        return 1
    w = int(round(9 + 4 * np.log2(noise / 0.002)))
    return int(np.clip(w | 1, 5, 31))


def _runs_of(labels: np.ndarray) -> list[tuple[int, int]]:
    change = np.flatnonzero(np.diff(labels) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(labels)]])
    return list(zip(starts.tolist(), ends.tolist()))


def _mode_filter(labels: np.ndarray, width: int) -> np.ndarray:
    """Sliding-window mode of integer ``labels`` (odd ``width``; ties keep the centre value)."""
    if width <= 1 or len(labels) < width:
        return labels
    h = width // 2
    pad = np.concatenate([np.full(h, labels[0]), labels, np.full(h, labels[-1])])
    stack = np.stack([pad[j : j + len(labels)] for j in range(width)], 1)
    counts = (stack[:, :, None] == stack[:, None, :]).sum(-1).astype(np.float64)
    counts[:, h] += 0.5
    return stack[np.arange(len(labels)), np.argmax(counts, axis=1)]


def _clean_labels(labels: np.ndarray, min_run: int) -> np.ndarray:
    """Merge runs shorter than ``min_run`` into their longer neighbour (repeatedly)."""
    lab = labels.copy()
    for _ in range(4):
        runs = _runs_of(lab)
        if len(runs) < 2:
            break
        changed = False
        for i, (s, e) in enumerate(runs):
            if e - s < min_run:
                left = runs[i - 1] if i > 0 else None
                right = runs[i + 1] if i + 1 < len(runs) else None
                if left is None and right is None:
                    continue
                if right is None or (left is not None and left[1] - left[0] >= right[1] - right[0]):
                    lab[s:e] = lab[left[0]]
                else:
                    lab[s:e] = lab[right[0]]
                changed = True
        if not changed:
            break
    return lab


def press_height_threshold(heights: np.ndarray) -> float:
    """The take's own boundary between stopping and lifted fingertip heights (m): the two-class
    (Otsu) split of the log heights over all frames and fingers, used when the classes are well
    apart (centres more than 1.8× apart); otherwise ``inf`` (the per-frame rule alone decides)."""
    h = np.asarray(heights, dtype=np.float64)
    h = np.log(np.clip(h[np.isfinite(h)], 1e-4, PRESS_MAX * 4))
    if h.size < 8:
        return np.inf
    hs = np.sort(h)
    n = hs.size
    c = np.cumsum(hs)
    k = np.arange(1, n)
    m0 = c[:-1] / k
    m1 = (c[-1] - c[:-1]) / (n - k)
    score = k * (n - k) * (m1 - m0) ** 2
    i = int(np.argmax(score))
    if m1[i] - m0[i] < np.log(1.8):
        return np.inf
    return float(np.exp(0.5 * (m0[i] + m1[i])))


def _stopped_semitones(tips: np.ndarray) -> np.ndarray:
    """Stop semitones ``[F, 4]`` per string from fingertips ``[F, K, 3]`` (violin frame): the
    fingertips that stop a string are those near it relative to the others (see
    :data:`PRESS_RATIO`) and below the take's own stop/lift boundary
    (:func:`press_height_threshold`), and nearer to it than to any other string (within
    :data:`ACROSS_RATIO`); the one nearest the bridge
    sets the stop (continuous semitones; 0 = open)."""
    B, N = string_endpoints()
    u = -string_directions()  # nut -> bridge
    rel = tips[:, :, None, :] - N[None, None]  # [F,K,4,3]
    d = (rel * u[None, None]).sum(-1)  # along the string from the nut
    perp = rel - d[..., None] * u[None, None]
    h = np.linalg.norm(perp, axis=-1)  # [F,K,4]
    inside = (d > -0.005) & (d < 0.9 * STRING_LENGTH)
    h = np.where(inside, h, np.inf)
    hmin = np.min(h, axis=2)  # [F,K]
    # Per frame: nearer than the third-nearest fingertip (at most two fingers stop, in a double stop).
    ref = np.sort(np.where(np.isfinite(hmin), hmin, PRESS_MAX * 2), axis=1)[:, min(2, hmin.shape[1] - 1), None]
    press = (hmin < PRESS_RATIO * ref) & (hmin < PRESS_MAX) & (hmin < press_height_threshold(hmin))
    out = np.zeros((len(tips), 4))
    for s in range(4):
        # The string nearest the fingertip, or one about as near (a finger lying across two strings).
        on_s = press & (h[:, :, s] <= ACROSS_RATIO * hmin)
        ds = np.where(on_s, d[:, :, s], -np.inf).max(axis=1)
        out[:, s] = np.where(np.isfinite(ds), semitones_from_distance(np.maximum(ds, 0.0)), 0.0)
    return out


def decode(x: np.ndarray, fps: float, min_run: int = MIN_RUN) -> OracleResult:
    """Read the notes that motion plays, with no learning (the inverse of the synthetic violinist,
    usable on any motion, generated motion included).

    ``x [F, 77, 3]``: the model tensor (violin-local frame, metres; bow rotation rows 73..75 and
    frog position row 76). Steps, all relative decisions:

    1. Noise: the joint noise is estimated (:func:`estimate_noise`) and the inputs are smoothed by a
       Savitzky-Golay filter whose window grows with it; bow rotations are projected onto SO(3).
    2. String: the bow inclination psi (:func:`bow_inclination`) picks the nearest of the four
       string inclinations, or a double stop within ±:data:`DOUBLE_STOP_WINDOW_DEG` of a midpoint.
       Contact: the hair line passes within :data:`CONTACT_MARGIN` (plus three noise stds) of that
       string, above the take's own floor (its 10th percentile distance, at most
       :data:`CONTACT_FLOOR_MAX`).
    3. Bow: the contact coordinate (from the frog) and beta are where the hair line meets the
       played string (interpolated between strings by the inclination during a crossing); the
       velocity is the rate of the contact coordinate.
    4. Pitch: per string, the fingertips that stop it (:func:`_stopped_semitones`); the one nearest
       the bridge sets the stop, ``n = −12 log2(1 − d/L)``; none is the open string.
    5. Onsets: bow reversals and starts (runs of one sign of the velocity, at least ``min_run``
       frames, each started at the velocity minimum before it; a stroke is also split where the
       speed dips without reversing, :data:`DIP_RATIO`), and inside a stroke changes of the
       (string, rounded pitch) label lasting ``min_run`` frames or more (after a 5-frame mode
       filter on noisy motion). A note ends at the next
       onset or where the bow stops or leaves the string.
    6. Pitch of a note: the open pitch plus the rounded median stop over the note's central frames
       (vibrato cancels). Velocity: :func:`velocity_from_bowing` of the median speed and beta.
    """
    from violin_lightning import skeleton as sk

    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (sk.N_ROWS, 3):
        raise ValueError(f"decode expects motion [F, {sk.N_ROWS}, 3], got {x.shape}")
    F = len(x)
    if F < 4:
        nan = np.full(F, np.nan)
        return OracleResult(np.zeros((0, 4)), np.full(F, -1), nan, np.zeros(F), nan, np.zeros(F, bool), float(fps))
    xs, noise, w = _denoised(x)
    R = _project_rotations(xs[:, sk.BOW_R_ROWS, :])
    t = xs[:, sk.BOW_T_ROW, :]
    psi = bow_inclination(R)
    psi_deg = np.rad2deg(psi)
    state = _string_states(psi_deg)
    lower = state // 2
    double = state % 2 == 1
    upper = np.minimum(lower + double, 3)
    dist, position, beta = _hair_on_played_string(psi_deg, t, R)
    floor = min(float(np.percentile(dist, 10)), CONTACT_FLOOR_MAX)
    contact = dist < floor + CONTACT_MARGIN + 3.0 * noise
    v, a_fixed = _bow_velocity_and_travel(position, fps)
    stops, semi, semi_up = _pitches(xs, lower, upper, double)
    upper_label = np.where(double, np.rint(np.nan_to_num(semi_up)), 0).astype(np.int64)
    label = state * 10000 + np.rint(semi).astype(np.int64) * 100 + upper_label
    notes = _segment_strokes(v, a_fixed, contact, label, noise, w, fps, min_run)
    return OracleResult(
        notes=_read_notes(notes, state, v, beta, stops, fps), string=np.where(contact, lower, -1),
        semitone=np.where(contact, semi, np.nan), bow_velocity=v, bow_position=np.where(contact, position, np.nan),
        contact=contact, fps=float(fps), double_stop=double & contact,
        semitone_upper=np.where(contact, semi_up, np.nan), beta=beta, inclination=psi, noise_std=noise,
    )  # fmt: skip


def _pitches(xs: np.ndarray, lower: np.ndarray, upper: np.ndarray, double: np.ndarray):
    """Pitch per string from the fingertips of the denoised motion ``xs``: ``(stops [F, 4], the lower played
    string's pitch, the upper string's pitch of a double stop (NaN otherwise))`` in semitones."""
    from violin_lightning import skeleton as sk

    tips = xs[:, list(sk.idx(*(f"l_{f}_tip" for f in sk.FINGERS))), :]
    stops = _stopped_semitones(tips)  # [F,4]
    open_ = np.asarray(OPEN_STRINGS, dtype=np.float64)
    rows_f = np.arange(len(xs))
    semi = open_[lower] + stops[rows_f, lower]
    semi_up = np.where(double, open_[upper] + stops[rows_f, upper], np.nan)
    return stops, semi, semi_up


def _denoised(x: np.ndarray) -> tuple[np.ndarray, float, int]:
    """Decode's step 1: ``(xs, noise, w)``, the motion with NaN frames filled and Savitzky-Golay
    smoothed over a window of ``w`` frames that grows with the estimated joint ``noise`` (m) of the
    left hand and the bow (no smoothing when ``w < 5``)."""
    from scipy.signal import savgol_filter

    from violin_lightning import skeleton as sk

    F = len(x)
    x = _fill_nan(x)
    rows = list(sk.LEFT_HAND_ROWS) + list(sk.BOW_POSE_ROWS)
    noise = estimate_noise(x[:, rows])
    w = min(_smoothing_window(noise), (F - 1) | 1 if (F - 1) % 2 else F - 2)
    if w >= 5:
        xs = savgol_filter(x, w, 3 if w <= 7 else 2, axis=0, mode="interp")
    else:
        xs = x
    return xs, noise, w


def _project_rotations(R: np.ndarray) -> np.ndarray:
    """The nearest rotations ``[F, 3, 3]`` (SVD, determinant +1) to smoothed bow rotation rows."""
    U, _, Vt = np.linalg.svd(R)
    Dm = np.ones((len(R), 3))
    Dm[:, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ (Dm[:, :, None] * Vt)


def _string_states(psi_deg: np.ndarray) -> np.ndarray:
    """Per frame, the string state of the bow inclination (degrees): ``2·s`` on string ``s``,
    ``2·s + 1`` for the double stop of ``s`` and ``s + 1``, which holds only within
    ±:data:`DOUBLE_STOP_WINDOW_DEG` of its midpoint (else the nearer single string)."""
    state = np.argmin(np.abs(psi_deg[:, None] - _STATE_DEG[None]), axis=1)
    mid = state % 2 == 1
    far = np.abs(psi_deg - _STATE_DEG[state]) > DOUBLE_STOP_WINDOW_DEG
    fix = mid & far
    state[fix] = np.where(psi_deg[fix] > _STATE_DEG[state[fix]], state[fix] - 1, state[fix] + 1)
    return state


def _hair_on_played_string(psi_deg: np.ndarray, t: np.ndarray,
                           R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(dist, position, beta)`` of the hair line against the played string, a continuous string
    coordinate from the inclination (between strings during a crossing): see :func:`_line_closest`."""
    sigma = np.interp(-psi_deg, -np.asarray(STRING_INCLINATION_DEG), [0.0, 1.0, 2.0, 3.0])
    Bv, Nv = string_endpoints()
    s0 = np.clip(np.floor(sigma), 0, 2).astype(np.int64)
    fr = (sigma - s0)[:, None]
    Bs = (1 - fr) * Bv[s0] + fr * Bv[s0 + 1]
    us = (1 - fr) * Nv[s0] + fr * Nv[s0 + 1] - Bs
    us = us / np.linalg.norm(us, axis=-1, keepdims=True)
    return _line_closest(t, R[:, :, 0], Bs, us)


def _bow_velocity_and_travel(position: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """``(v, travel)``: the rate (m/s, + toward the tip) of the contact coordinate along the hair,
    and the distance travelled along the hair since the first frame (its integral, m)."""
    from scipy.signal import savgol_filter

    F = len(position)
    v = savgol_filter(position, 5, 2, deriv=1, mode="interp") * fps if F >= 5 else np.gradient(position) * fps
    travel = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]))]) / fps
    return v, travel


def _segment_strokes(
    v: np.ndarray, travel: np.ndarray, contact: np.ndarray, label: np.ndarray, noise: float, w: int, fps: float,
    min_run: int,
) -> list[list[int]]:
    """Decode's step 5: the notes ``[onset, offset, label_start, label_end, stroke, label]`` (frames)
    of the bow strokes (runs of one sign of the velocity on the string, split at speed dips) and of
    the (string, pitch) label changes inside each stroke."""
    sig_v = noise * 1.2 * fps * np.sqrt(12.0 / (w * (w * w - 1.0))) if w >= 5 else noise * fps * 0.5
    v_thr = max(0.015, 3.0 * sig_v)
    moving = contact & (np.abs(v) > v_thr)
    sign = np.where(moving, np.sign(v), 0).astype(np.int64)
    notes = []
    runs = [(s, e) for s, e in _runs_of(sign) if sign[s] != 0]
    runs = [r for s, e in runs for r in _split_at_dips(np.abs(v), s, e, min_run)]
    runs = [(s, e) for s, e in runs if e - s >= min_run and abs(travel[e - 1] - travel[s]) > 0.004]
    eps = 0.3 * v_thr
    mode_w = 1 if w < 5 else 5
    for k, (s, e) in enumerate(runs):
        i, j = _stroke_reversals(v, contact, s, e, eps)
        # Labels are read while the bow moves; the first note starts at the reversal before the
        # run, the last ends at the stop after it. (onset frame, offset frame, label frames)
        lab = _clean_labels(_mode_filter(label[s:e], mode_w), min_run)
        segs = [[s + a0, s + a1, s + a0, s + a1, k, int(lab[a0])] for a0, a1 in _runs_of(lab)]
        segs[0][0] = i
        segs[-1][1] = j
        notes += segs
    return _tidy_run_edges(notes, min_run)


def _stroke_reversals(v: np.ndarray, contact: np.ndarray, s: int, e: int, eps: float) -> tuple[int, int]:
    """Where the moving run ``[s, e)`` of a stroke starts and stops: walked out (up to 6 frames each
    way, on the string) while the speed keeps falling, to the first frame at rest (speed ``<= eps``)."""
    i = s
    while i > 0 and contact[i - 1] and abs(v[i - 1]) < abs(v[i]) and s - i < 6:
        i -= 1
        if abs(v[i]) <= eps:
            break
    j = e
    while j < len(v) and contact[j] and abs(v[j]) < abs(v[j - 1]) and j - e < 6:
        j += 1
        if abs(v[j - 1]) <= eps:
            break
    return i, j


def _read_notes(
    notes: list[list[int]], state: np.ndarray, v: np.ndarray, beta: np.ndarray, stops: np.ndarray, fps: float
) -> np.ndarray:
    """Decode's step 6: ``[N, 4]`` (onset_s, offset_s, pitch, velocity) sorted by onset and pitch,
    each segment read over its central frames; consecutive segments of one stroke that read the same
    pitches are one note (label noise), and a double stop is two notes."""
    out = []
    for a0, a1, l0, l1, run, _ in notes:
        n = l1 - l0
        c0, c1 = l0 + int(0.2 * n), max(l0 + int(0.2 * n) + 1, l1 - int(0.2 * n))
        st = int(np.bincount(state[c0:c1]).argmax())
        lo = st // 2
        vel = float(velocity_from_bowing(np.median(np.abs(v[c0:c1])), np.median(beta[c0:c1])))
        p_lo = OPEN_STRINGS[lo] + int(np.rint(np.median(stops[c0:c1, lo])))
        p_hi = OPEN_STRINGS[lo + 1] + int(np.rint(np.median(stops[c0:c1, lo + 1]))) if st % 2 == 1 else -1
        out.append([a0 / fps, a1 / fps, p_lo, p_hi, vel, run])
    keep: list[list[float]] = []
    for r in out:
        k = keep[-1] if keep else None
        if k is not None and r[5] == k[5] and r[2] == k[2] and r[3] == k[3]:
            k[1] = r[1]
        else:
            keep.append(list(r))
    rows_out = []
    for on, off, p_lo, p_hi, vel, _ in keep:
        rows_out.append([on, off, p_lo, vel])
        if p_hi >= 0:
            rows_out.append([on, off, p_hi, vel])
    arr = np.array(rows_out, dtype=np.float64).reshape(-1, 4)
    if len(arr):
        arr = arr[np.lexsort((arr[:, 2], arr[:, 0]))]
    return arr


def _tidy_run_edges(notes: list[list[int]], min_run: int) -> list[list[int]]:
    """A stroke's short last segment that already reads the next stroke's first label (the finger
    went down just before the bow change) is dropped; a stroke's short first segment that still
    reads the previous stroke's last label (the old finger lifted just after the bow change) is
    merged into the segment after it. Notes are ``[onset, offset, label_start, label_end, run,
    label]`` (frame indices, stroke index, label)."""
    short = 2 * min_run
    out = [list(n) for n in notes]
    keep = [True] * len(out)
    for k in range(len(out) - 1):
        a, b = out[k], out[k + 1]
        if a[4] == b[4] or b[0] - a[1] > 3:
            continue
        la, lb = a[5], b[5]
        same_run_prev = k > 0 and out[k - 1][4] == a[4]
        if a[3] - a[2] < short and same_run_prev and la == lb:
            keep[k] = False
            out[k - 1][1] = a[1]
        nxt_same = k + 2 < len(out) and out[k + 2][4] == b[4]
        if b[3] - b[2] < short and nxt_same and lb == la:
            keep[k + 1] = False
            out[k + 2][0] = b[0]
    return [n for n, kp in zip(out, keep) if kp]


#: A stroke is split where the speed dips below this fraction of the peaks on both sides (a stop
#: without reversal: portato).
DIP_RATIO = 0.3


def _split_at_dips(speed: np.ndarray, s: int, e: int, min_run: int) -> list[tuple[int, int]]:
    """Split the run ``[s, e)`` at local speed minima below :data:`DIP_RATIO` of the highest speed
    on each side (searched up to 12 frames away); each part keeps at least ``min_run`` frames."""
    out = []
    start = s
    i = s + min_run
    while i < e - min_run:
        if speed[i] <= speed[i - 1] and speed[i] < speed[i + 1]:
            left = speed[max(start, i - 12) : i].max()
            right = speed[i + 1 : min(e, i + 13)].max()
            if speed[i] < DIP_RATIO * min(left, right):
                out.append((start, i))
                start = i + 1
                i = start + min_run
                continue
        i += 1
    out.append((start, e))
    return out
