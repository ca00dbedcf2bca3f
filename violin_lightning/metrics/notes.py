"""Notes from MIDI rolls, and the named note measures of ``docs/paper.md``.

* :func:`rolls_to_notes` is the one function in the project that turns rolls ``[F, 3, P]`` (A's
  output or true rolls) into notes ``[N, 4]`` (onset_s, offset_s, pitch_midi, velocity_1_127).
* **note F1** (:func:`note_f1`): pitch-aware note-onset F1, mir_eval's
  ``precision_recall_f1_overlap`` with ``offset_ratio=None`` and a 50 ms onset tolerance.
* **onset F1** (:func:`onset_f1`): pitch-agnostic, ``mir_eval.onset.f_measure`` with a 50 ms window
  on the unique onset times.
* **string accuracy** and **semitone error** (:func:`oracle_measures`): the oracle's per-frame
  measures.
* **bowing F1** (:func:`bowing_f1`): bow changes from the reversals of the bow's contact
  coordinate along the hair, matched within ±3 frames with their direction.

Over windows, every measure is a mean over the windows with at least :data:`MIN_WINDOW_FRAMES`
valid frames (:func:`counting_windows`), with ``_x_update`` (sums and counts) and a compute step,
the functional forms of the metric classes in :mod:`violin_lightning.metrics.classes`.
"""

from __future__ import annotations

from typing import Any

import mir_eval
import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d

from violin_lightning import skeleton as sk

__all__ = [
    "rolls_to_notes",
    "note_f1",
    "onset_f1",
    "note_measures",
    "oracle_measures",
    "bow_coordinate",
    "bow_changes",
    "bowing_prf",
    "bowing_f1",
    "MIN_WINDOW_FRAMES",
    "counting_windows",
    "transcription_measures",
    "oracle_window_measures",
    "bowing_window_f1",
]


def _np(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def rolls_to_notes(
    rolls: np.ndarray | torch.Tensor,
    fps: float,
    pitch_min: int = 55,
    onset_threshold: float = 0.5,
    frame_threshold: float = 0.5,
    min_frames: int = 1,
    sustained_start: bool = False,
    orphan_frames: int | None = None,
) -> np.ndarray:
    """Notes ``[N, 4]`` float64 (onset_s, offset_s, pitch_midi, velocity_1_127) from rolls
    ``[F, 3, P]`` (channel 0 onset probability, 1 frame probability, 2 velocity/127).

    * A note starts at each peak of the onset channel at or above ``onset_threshold``: a frame
      ``t`` with ``o[t] >= thr``, ``o[t] > o[t-1]`` and ``o[t] >= o[t+1]`` (a plateau starts one
      note, at its first frame; ``o[-1]`` counts as 0).
    * It lasts from its onset frame while the frame channel stays ``>= frame_threshold``, and ends
      before the next onset peak of the same pitch; it is at least one frame long (the onset
      frame). Frames ``t0..t1-1`` give ``onset = t0/fps`` and ``offset = t1/fps`` s (the inverse of
      the roll convention: a note is active on frames ``round(start·fps) .. round(end·fps)-1``).
    * Notes shorter than ``min_frames`` frames are dropped.
    * Velocity: the mean of the velocity channel over the note's frames × 127, clipped to [1, 127].

    Sorted by onset, then pitch. Frame activity without an onset peak starts no note, except, with
    ``sustained_start``, activity at the first frame: a note that began before the window starts one
    at frame 0; and with ``orphan_frames`` a run of at least that many active frames that no onset peak
    starts (a transcriber that heard the note but missed its attack) starts a note at its first frame."""
    r = _np(rolls).astype(np.float64, copy=False)
    if r.ndim != 3 or r.shape[1] != 3:
        raise ValueError(f"rolls_to_notes: rolls must be [F, 3, P], got shape {r.shape}")
    if fps <= 0:
        raise ValueError(f"rolls_to_notes: fps must be > 0, got {fps}")
    F, _, P = r.shape
    onset, frame, vel = r[:, 0], r[:, 1], r[:, 2]
    prev = np.vstack([np.zeros((1, P)), onset[:-1]])
    nxt = np.vstack([onset[1:], np.full((1, P), -np.inf)])
    peaks = (onset >= onset_threshold) & (onset > prev) & (onset >= nxt)
    active = frame >= frame_threshold
    if sustained_start and F:
        peaks[0] |= active[0]
    if orphan_frames:
        peaks |= _orphan_starts(active, peaks, int(orphan_frames))
    notes = []
    for p in range(P):
        starts = np.flatnonzero(peaks[:, p])
        for k, t0 in enumerate(starts):
            limit = starts[k + 1] if k + 1 < len(starts) else F
            t1 = t0 + 1
            while t1 < limit and active[t1, p]:
                t1 += 1
            if t1 - t0 < min_frames:
                continue
            v = float(np.clip(vel[t0:t1, p].mean() * 127.0, 1.0, 127.0))
            notes.append((t0 / fps, t1 / fps, float(pitch_min + p), v))
    if not notes:
        return np.zeros((0, 4), dtype=np.float64)
    out = np.asarray(notes, dtype=np.float64)
    return out[np.lexsort((out[:, 2], out[:, 0]))]


def _orphan_starts(active: np.ndarray, peaks: np.ndarray, n: int) -> np.ndarray:
    """``[F, P]``: the first frame of each run of at least ``n`` active frames holding no onset peak."""
    out = np.zeros_like(active)
    for p in range(active.shape[1]):
        f = np.concatenate([[False], active[:, p], [False]])
        starts, ends = np.flatnonzero(~f[:-1] & f[1:]), np.flatnonzero(f[:-1] & ~f[1:])
        for s, e in zip(starts, ends):
            if e - s >= n and not peaks[s:e, p].any():
                out[s, p] = True
    return out


def _check_notes(n: Any, name: str) -> np.ndarray:
    a = np.asarray(n, dtype=np.float64)
    if a.size == 0:
        return np.zeros((0, 4))
    if a.ndim != 2 or a.shape[1] < 3:
        raise ValueError(f"{name}: notes must be [N, 4] (onset_s, offset_s, pitch, velocity), got {a.shape}")
    return a


def note_f1(ref: np.ndarray, est: np.ndarray, onset_tolerance: float = 0.05) -> float:
    """**note F1**: pitch-aware note-onset F1 of ``est`` against ``ref`` (both ``[N, 4]``), with
    ``mir_eval.transcription.precision_recall_f1_overlap(offset_ratio=None, onset_tolerance=0.05)``
    (pitches compared within mir_eval's default 50 cents). Both empty → 1.0; one empty → 0.0."""
    ref, est = _check_notes(ref, "note_f1 ref"), _check_notes(est, "note_f1 est")
    if len(ref) == 0 and len(est) == 0:
        return 1.0
    if len(ref) == 0 or len(est) == 0:
        return 0.0
    _, _, f, _ = mir_eval.transcription.precision_recall_f1_overlap(
        ref[:, :2],
        mir_eval.util.midi_to_hz(ref[:, 2]),
        est[:, :2],
        mir_eval.util.midi_to_hz(est[:, 2]),
        onset_tolerance=onset_tolerance,
        offset_ratio=None,
    )
    return float(f)


def onset_f1(ref: np.ndarray, est: np.ndarray, window: float = 0.05) -> float:
    """**onset F1**: pitch-agnostic ``mir_eval.onset.f_measure`` with a 50 ms window on the unique
    onset times (column 0) of ``ref`` and ``est``. Both empty → 1.0; one empty → 0.0."""
    ref, est = _check_notes(ref, "onset_f1 ref"), _check_notes(est, "onset_f1 est")
    r = np.unique(ref[:, 0]) if len(ref) else np.zeros(0)
    e = np.unique(est[:, 0]) if len(est) else np.zeros(0)
    if len(r) == 0 and len(e) == 0:
        return 1.0
    if len(r) == 0 or len(e) == 0:
        return 0.0
    f, _, _ = mir_eval.onset.f_measure(r, e, window=window)
    return float(f)


def note_measures(ref: np.ndarray, est: np.ndarray) -> dict[str, float]:
    """``{"note_f1", "onset_f1"}`` of notes ``est`` against ``ref``."""
    return {"note_f1": note_f1(ref, est), "onset_f1": onset_f1(ref, est)}


def oracle_measures(pred: Any, gt: Any, ref_notes: np.ndarray) -> dict[str, float]:
    """The oracle's measures for ``pred = decode(x_pred)`` against ``gt = decode(x_gt)`` (objects with
    the ``OracleResult`` fields ``notes``, ``string``, ``semitone``, ``contact``):

    * ``note_f1``, ``onset_f1``: ``pred.notes`` against the true notes ``ref_notes`` [N, 4];
    * ``string_accuracy``: fraction of the frames where ``gt`` has contact on which
      ``pred.string == gt.string`` (NaN if ``gt`` never has contact);
    * ``semitone_error``: mean ``|pred.semitone - gt.semitone|`` (semitones) over the frames where
      both have contact and finite pitch (NaN if there is none)."""
    ps, gs = np.asarray(pred.string), np.asarray(gt.string)
    if ps.shape != gs.shape:
        raise ValueError(f"oracle_measures: pred and gt cover different frames: {ps.shape} vs {gs.shape}")
    pc, gc = np.asarray(pred.contact, dtype=bool), np.asarray(gt.contact, dtype=bool)
    out = note_measures(ref_notes, pred.notes)
    out["string_accuracy"] = float(np.mean(ps[gc] == gs[gc])) if gc.any() else float("nan")
    pst = np.asarray(pred.semitone, dtype=np.float64)
    gst = np.asarray(gt.semitone, dtype=np.float64)
    both = pc & gc & np.isfinite(pst) & np.isfinite(gst)
    out["semitone_error"] = float(np.mean(np.abs(pst[both] - gst[both]))) if both.any() else float("nan")
    return out


# --- bowing ----------------------------------------------------------------------------------


def bow_coordinate(x: np.ndarray | torch.Tensor) -> np.ndarray:
    """Where the bridge lies along the bow hair, measured from the frog (m), per frame: ``[F]``.

    ``x [F, 77, 3]`` violin-local. The bow's translation ``t`` (row 76) is the frog in the violin
    frame, the bridge is the origin, and the hair axis ``u`` is the first column of the bow
    rotation (rows 73..75, normalised): ``s = (0 - t) · u``. ``s`` grows during a down-bow."""
    a = _np(x).astype(np.float64, copy=False)
    if a.ndim != 3 or a.shape[1:] != (sk.N_ROWS, 3):
        raise ValueError(f"bow_coordinate: x must be [F, {sk.N_ROWS}, 3], got shape {a.shape}")
    R = a[:, list(sk.BOW_R_ROWS), :]  # [F, 3, 3], columns are the bow axes
    u = R[:, :, 0]
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
    t = a[:, sk.BOW_T_ROW, :]
    return -(t * u).sum(-1)


def bow_changes(
    x: np.ndarray | torch.Tensor, fps: float, smooth_s: float = 0.03, min_excursion: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """Bow changes of motion ``x [F, 77, 3]``: ``(frames [K] int, directions [K] int)``.

    The contact coordinate :func:`bow_coordinate` is smoothed with a Gaussian of ``smooth_s``
    seconds (σ), then its turning points are found with hysteresis: an extremum counts once the
    coordinate has moved ``min_excursion`` metres back from it (this also drops jitter). Direction
    ``+1``: the bow turns to a down-bow (a minimum of the coordinate); ``-1``: to an up-bow (a
    maximum). The start and end of the sequence are not bow changes."""
    s = bow_coordinate(x)
    if smooth_s > 0 and len(s) > 1:
        s = gaussian_filter1d(s, sigma=smooth_s * fps, mode="nearest")
    frames: list[int] = []
    dirs: list[int] = []
    if len(s) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    direction = 0  # unknown until the first excursion
    ext_i, lo_i, hi_i = 0, 0, 0
    for i in range(1, len(s)):
        v = s[i]
        if direction == 0:
            if v < s[lo_i]:
                lo_i = i
            if v > s[hi_i]:
                hi_i = i
            if v - s[lo_i] >= min_excursion:
                direction, ext_i = 1, i  # moving up (down-bow) from lo
            elif s[hi_i] - v >= min_excursion:
                direction, ext_i = -1, i
        elif direction == 1:
            if v >= s[ext_i]:
                ext_i = i
            elif s[ext_i] - v >= min_excursion:
                frames.append(ext_i)
                dirs.append(-1)
                direction, ext_i = -1, i
        else:
            if v <= s[ext_i]:
                ext_i = i
            elif v - s[ext_i] >= min_excursion:
                frames.append(ext_i)
                dirs.append(1)
                direction, ext_i = 1, i
    return np.asarray(frames, dtype=np.int64), np.asarray(dirs, dtype=np.int64)


def bowing_prf(
    x_pred: np.ndarray | torch.Tensor,
    x_gt: np.ndarray | torch.Tensor,
    fps: float,
    tol_frames: int = 3,
    **change_kwargs: Any,
) -> tuple[float, float, float]:
    """``(precision, recall, F1)`` of the predicted bow changes against the true ones: a predicted
    change matches a true one of the same direction within ``±tol_frames`` frames (one-to-one,
    maximum matching per direction). Both without changes → (1, 1, 1); one without → 0."""
    fp, dp = bow_changes(x_pred, fps, **change_kwargs)
    fg, dg = bow_changes(x_gt, fps, **change_kwargs)
    if len(fp) == 0 and len(fg) == 0:
        return 1.0, 1.0, 1.0
    if len(fp) == 0 or len(fg) == 0:
        return 0.0, 0.0, 0.0
    hits = 0
    for d in (-1, 1):
        r, e = fg[dg == d].astype(np.float64), fp[dp == d].astype(np.float64)
        if len(r) and len(e):
            hits += len(mir_eval.util.match_events(r, e, float(tol_frames)))
    p, rc = hits / len(fp), hits / len(fg)
    f = 0.0 if hits == 0 else 2 * p * rc / (p + rc)
    return p, rc, f


def bowing_f1(
    x_pred: np.ndarray | torch.Tensor,
    x_gt: np.ndarray | torch.Tensor,
    fps: float,
    tol_frames: int = 3,
    **kw: Any,
) -> float:
    """**bowing F1** (ELGAR): F1 of bow changes (reversals of the frog-to-bridge coordinate along
    the hair) of ``x_pred`` against ``x_gt`` (``[F, 77, 3]`` violin-local), matched within
    ``±tol_frames`` with the same direction. See :func:`bow_changes` and :func:`bowing_prf`."""
    return bowing_prf(x_pred, x_gt, fps, tol_frames, **kw)[2]


# --- per-window measures (functional forms of the metric classes) ------------------------------

#: A window counts for the note measures when it has at least this many valid frames (shorter
#: windows, e.g. a take's last few frames, hold too little to read a note from).
MIN_WINDOW_FRAMES = 8
TRANSCRIPTION_MEASURES: tuple[str, ...] = ("note_f1", "onset_f1")
ORACLE_MEASURES: tuple[str, ...] = ("note_f1", "onset_f1", "string_accuracy", "semitone_error")


def counting_windows(mask: Any, n_windows: int, n_frames: int) -> list[tuple[int, np.ndarray]]:
    """``[(window index, valid frames [F] bool)]`` of the windows that count: at least
    :data:`MIN_WINDOW_FRAMES` valid frames (``mask [B, F]``; None = every frame valid). A window's
    valid frames are taken in order and the others dropped before notes are read."""
    m = np.ones((n_windows, n_frames), bool) if mask is None else _np(mask).astype(bool)
    if m.shape != (n_windows, n_frames):
        raise ValueError(f"mask must be [B, F] = {(n_windows, n_frames)}, got {m.shape}")
    return [(i, m[i]) for i in range(n_windows) if int(m[i].sum()) >= MIN_WINDOW_FRAMES]


def _sums(per_window: list[dict[str, float]], names: tuple[str, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(sums [M] float64, counts [M] int64)`` of the finite values of each measure over windows."""
    v = np.array([[w[n] for n in names] for w in per_window], np.float64).reshape(-1, len(names))
    ok = np.isfinite(v)
    return torch.from_numpy(np.where(ok, v, 0.0).sum(0)), torch.from_numpy(ok.sum(0).astype(np.int64))


def measures_compute(sums: torch.Tensor, counts: torch.Tensor, names: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """``{name: sum / count}`` (NaN where no window counted)."""
    c = counts.to(sums.dtype)
    mean = torch.where(counts > 0, sums / c.clamp_min(1), torch.full_like(sums, float("nan")))
    return {n: mean[k] for k, n in enumerate(names)}


def _transcription_update(
    pred_rolls: Any,
    true_rolls: Any,
    mask: Any = None,
    fps: float = 60.0,
    pitch_min: int = 55,
    onset_threshold: float = 0.5,
    frame_threshold: float = 0.5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sums and counts of note F1 and onset F1 (:data:`TRANSCRIPTION_MEASURES`) over the counting
    windows: notes read by :func:`rolls_to_notes` from predicted rolls ``[B, F, 3, P]`` (with the
    thresholds) against the notes of the true rolls."""
    pr, gt = _np(pred_rolls).astype(np.float64), _np(true_rolls).astype(np.float64)
    if pr.shape != gt.shape:
        raise ValueError(f"predicted and true rolls differ in shape: {pr.shape} vs {gt.shape}")
    out = []
    for i, keep in counting_windows(mask, pr.shape[0], pr.shape[1]):
        ref = rolls_to_notes(gt[i][keep], fps, pitch_min)
        est = rolls_to_notes(pr[i][keep], fps, pitch_min, onset_threshold=onset_threshold,
                             frame_threshold=frame_threshold)
        out.append(note_measures(ref, est))
    return _sums(out, TRANSCRIPTION_MEASURES)


def _note_list_update(
    est_notes: list, true_rolls: Any, mask: Any = None, fps: float = 60.0, pitch_min: int = 55
) -> tuple[torch.Tensor, torch.Tensor]:
    """As :func:`_transcription_update` for notes already read (``est_notes[b] [N, 4]``, e.g. a
    transcription of window ``b``'s audio), against the notes of the true rolls."""
    gt = _np(true_rolls).astype(np.float64)
    if len(est_notes) != gt.shape[0]:
        raise ValueError(f"{len(est_notes)} note lists for {gt.shape[0]} windows")
    out = [note_measures(rolls_to_notes(gt[i][keep], fps, pitch_min), est_notes[i])
           for i, keep in counting_windows(mask, gt.shape[0], gt.shape[1])]  # fmt: skip
    return _sums(out, TRANSCRIPTION_MEASURES)


def transcription_measures(pred_rolls: Any, true_rolls: Any, mask: Any = None, **kw: Any) -> dict[str, torch.Tensor]:
    """Mean note F1 and onset F1 over the counting windows (see :func:`_transcription_update`)."""
    return measures_compute(*_transcription_update(pred_rolls, true_rolls, mask, **kw), TRANSCRIPTION_MEASURES)


def _oracle_update(
    pred: Any, target: Any, midi: Any, mask: Any = None, fps: float = 60.0, pitch_min: int = 55
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sums and counts of the oracle's measures (:data:`ORACLE_MEASURES`, see :func:`oracle_measures`)
    over the counting windows: ``instrument.decode`` of the predicted motion ``[B, F, 77, 3]`` and of
    the true motion, scored against the notes of the true rolls ``midi [B, F, 3, P]``. A measure that is
    undefined for a window (string accuracy without contact) skips that window."""
    from violin_lightning.instrument import decode

    p, g, r = _np(pred).astype(np.float64), _np(target).astype(np.float64), _np(midi).astype(np.float64)
    out = []
    for i, keep in counting_windows(mask, p.shape[0], p.shape[1]):
        ref = rolls_to_notes(r[i][keep], fps, pitch_min)
        out.append(oracle_measures(decode(p[i][keep], fps), decode(g[i][keep], fps), ref))
    return _sums(out, ORACLE_MEASURES)


def oracle_window_measures(pred: Any, target: Any, midi: Any, mask: Any = None, **kw: Any) -> dict[str, torch.Tensor]:
    """Mean of the oracle's measures over the counting windows (see :func:`_oracle_update`)."""
    return measures_compute(*_oracle_update(pred, target, midi, mask, **kw), ORACLE_MEASURES)


def _bowing_update(pred: Any, target: Any, mask: Any = None, fps: float = 60.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum and count of :func:`bowing_f1` over the counting windows."""
    p, g = _np(pred).astype(np.float64), _np(target).astype(np.float64)
    out = [{"bowing_f1": bowing_f1(p[i][keep], g[i][keep], fps)} for i, keep in counting_windows(mask, p.shape[0],
            p.shape[1])]
    return _sums(out, ("bowing_f1",))


def bowing_window_f1(pred: Any, target: Any, mask: Any = None, fps: float = 60.0) -> torch.Tensor:
    """Mean bowing F1 over the counting windows."""
    return measures_compute(*_bowing_update(pred, target, mask, fps), ("bowing_f1",))["bowing_f1"]
