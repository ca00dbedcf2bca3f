"""Notes -> a per-frame fingering and bowing guide: where the violinist should put the finger and the
bow to play these notes, laid out on motion frames.

:func:`guide_from_notes` plans with the synthetic violinist's own planners (:mod:`.synthetic`): the
notes are checked and repaired like any score (:func:`~violin_lightning.data.score.playable.validate_score`:
octave transposition into the violin's range, at most a double stop, ...; the repairs are counted in
``Guide.repairs``, never raised), grouped into events (:func:`~.synthetic.group_events`), fingered by
:func:`~violin_lightning.instrument.plan_fingering` (Viterbi over string and hand position) and bowed
by :func:`~.synthetic.bow_plan` (stroke directions, speed and contact point from the dynamics, the
hair budget). Unlike the synthetic violinist it adds no rubato and no lead-in: the notes' times are
already the performance's. Without slurs (a transcription knows none) every note is its own stroke.
A transcription is first tidied (:func:`tidy_transcription`): a frame-wise transcriber reads the two
voices of a double stop with staggered onsets and breaks long notes into pieces, and either would
make the fingering plan play a passage on the neighbouring string.

Per frame a :class:`Guide` holds the symbolic plan (sounding strings, stop semitones, stopping
fingers, the vibrato-free stop points in the violin frame, the bow's inclination, the stroke
direction, bow changes and onsets, bow speed, bow-bridge distance and contact coordinate) and the
planned trajectories (left fingertips, hand base, the bow's pose in the violin frame). Its
:meth:`Guide.targets` turns these into the rows of the model tensor that M's sampler is constrained
to (:meth:`~violin_lightning.models.motion.module.MotionDiffusionModule.sample`), and
:meth:`Guide.features` into a conditioning stream.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk

#: Which rows of the model tensor the guide's targets cover.
TARGET_ROWS = ("contact", "hands")
#: Per-frame conditioning features (:meth:`Guide.features`).
N_FEATURES = 18
#: :func:`tidy_transcription`: a note starting at most this long after another that still sounds
#: (of another pitch) joins it as a double stop.
CHORD_ALIGN_S = 0.12
#: :func:`tidy_transcription`: pieces of one pitch this close (or 1.5 frames) are one note when one
#: of them is a fragment of at most :data:`FRAGMENT_S` (or 1.5 frames), or another note sounds across.
JOIN_GAP_S = 0.05
FRAGMENT_S = 0.05
#: :func:`tidy_transcription`: pieces of one pitch under a held voice (another note sounding across the
#: whole gap) are one note across gaps up to this long: the weaker voice of a double stop flickers.
HELD_GAP_S = 0.25


@dataclass
class Guide:
    """A fingering and bowing plan on ``n_frames`` frames at ``fps`` (arrays ``[F, ...]``; violin frame,
    metres, radians). ``strings``/``semitone``/``finger`` ``[F, 2]``: the sounding string(s), the stop above
    the open string and the finger (0 open, 1..4), second column -1 unless a double stop, -1 where
    nothing sounds; ``stop [F, 2, 3]`` the vibrato-free stop points (NaN where none)."""

    fps: float
    notes: np.ndarray
    strings: np.ndarray
    semitone: np.ndarray
    finger: np.ndarray
    stop: np.ndarray
    inclination: np.ndarray
    direction: np.ndarray
    bow_change: np.ndarray
    onset: np.ndarray
    speed: np.ndarray
    beta: np.ndarray
    contact: np.ndarray
    lift: np.ndarray
    fingertips: np.ndarray
    hand_base: np.ndarray
    bow_pose: np.ndarray
    repairs: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.strings.shape[0])

    def window(self, start: int, n: int) -> Guide:
        """The guide of frames ``start .. start + n`` (a window of a longer piece; frames past the end
        repeat the last one, as a window's padding does), its notes shifted to the window's time."""
        idx = np.minimum(np.arange(start, start + n), self.n_frames - 1)
        t0, t1 = start / self.fps, (start + n) / self.fps
        notes = self.notes[(self.notes[:, 1] > t0) & (self.notes[:, 0] < t1)].copy()
        notes[:, :2] = np.clip(notes[:, :2] - t0, 0.0, t1 - t0)
        per_frame = {k: getattr(self, k)[idx] for k in ("strings", "semitone", "finger", "stop", "inclination",
                     "direction", "bow_change", "onset", "speed", "beta", "contact", "lift", "fingertips",
                     "hand_base", "bow_pose")}  # fmt: skip
        return Guide(fps=self.fps, notes=notes, repairs=dict(self.repairs), **per_frame)

    def targets(self, rows: str = "contact") -> tuple[np.ndarray, np.ndarray]:
        """``(mask [F, 77] bool, value [F, 77, 3])`` in the violin-local model tensor. ``rows``:
        ``"contact"`` constrains the left fingertips and the bow's pose (what plays the note);
        ``"hands"`` also the rest of both hands (the left hand shaped around its fingertips, the right
        hand holding the frog), as the synthetic violinist builds them."""
        if rows not in TARGET_ROWS:
            raise ValueError(f"rows must be one of {TARGET_ROWS}, got {rows!r}")
        from violin_lightning.data.synthetic import left_hand, right_hand

        F = self.n_frames
        mask = np.zeros((F, sk.N_ROWS), bool)
        value = np.zeros((F, sk.N_ROWS, 3))
        value[:, list(sk.BOW_POSE_ROWS)] = self.bow_pose
        mask[:, list(sk.BOW_POSE_ROWS)] = True
        if rows == "contact":
            value[:, list(sk.FINGERTIPS_LEFT)] = self.fingertips
            mask[:, list(sk.FINGERTIPS_LEFT)] = True
            return mask, value
        for side, joints in (("l", left_hand(self.fingertips, self.hand_base)), ("r", right_hand(self.contact))):
            names = list(joints)
            pts = np.stack([joints[n] for n in names], 1)
            if side == "r":  # the right hand is built in the bow's frame
                pts = geometry.points_to_world(pts, self.bow_pose)
            rows_ = sk.idx(*(f"{side}_{n}" for n in names))
            value[:, rows_] = pts
            mask[:, rows_] = True
        return mask, value

    def features(self) -> np.ndarray:
        """``[F, N_FEATURES]`` float32 per-frame conditioning: the sounding string (one-hot), whether a
        string sounds and a double stop, the stop semitone and finger (scaled), the inclination, the
        stroke direction and speed, bow changes and onsets, beta and the contact coordinate (scaled),
        and the lift."""
        F = self.n_frames
        lo = self.strings[:, 0]
        out = np.zeros((F, N_FEATURES), np.float32)
        out[np.arange(F)[lo >= 0], lo[lo >= 0]] = 1.0
        out[:, 4] = lo >= 0
        out[:, 5] = self.strings[:, 1] >= 0
        out[:, 6:8] = np.where(self.strings >= 0, self.semitone / 12.0, 0.0)
        out[:, 8:10] = np.where(self.strings >= 0, self.finger / 4.0, 0.0)
        out[:, 10] = self.inclination
        out[:, 11] = self.direction
        out[:, 12] = self.speed / 0.3
        out[:, 13] = self.bow_change
        out[:, 14] = self.onset
        out[:, 15] = (self.beta - 0.03) / 0.02
        out[:, 16] = self.contact / ins.HAIR_LENGTH - 0.5
        out[:, 17] = self.lift / 0.03
        return out


def stream(guide: Guide | None, n_frames: int) -> np.ndarray:
    """The conditioning stream ``[F, N_FEATURES + 1]`` of an M trained with the guide as a condition:
    the guide's :meth:`Guide.features` and a presence flag (all zeros without a guide)."""
    out = np.zeros((n_frames, N_FEATURES + 1), np.float32)
    if guide is not None:
        out[:, :N_FEATURES], out[:, N_FEATURES] = guide.features(), 1.0
    return out


def _align_staggered_onsets(n: np.ndarray, f: float) -> int:
    """Rule 1 of :func:`tidy_transcription`, in place on ``n`` (sorted by onset and pitch; ``f``: one frame, s):
    a note that starts at most :data:`CHORD_ALIGN_S` after another of a different pitch that sounds on with it
    starts with it. Returns how many onsets moved."""
    moved = 0
    for j in range(1, len(n)):
        for i in range(j - 1, -1, -1):
            if n[j, 0] - n[i, 0] > CHORD_ALIGN_S:
                break
            if n[i, 2] == n[j, 2] or n[j, 0] == n[i, 0]:
                continue
            overlap = min(n[i, 1], n[j, 1]) - n[j, 0]
            if overlap > min(0.5 * min(n[i, 1] - n[i, 0], n[j, 1] - n[j, 0]), 2 * f):
                n[j, 0] = n[i, 0]
                moved += 1
                break
    return moved


def _join_pieces(n: np.ndarray, f: float) -> np.ndarray:
    """Rule 2 of :func:`tidy_transcription`, in place on ``n`` (sorted by onset and pitch; ``f``: one frame, s):
    the pieces of one note are joined into the first. Returns the mask of the notes that are kept."""
    keep = np.ones(len(n), bool)
    gap_max, fragment, held_max = max(JOIN_GAP_S, 1.5 * f), max(FRAGMENT_S, 1.5 * f), max(HELD_GAP_S, 1.5 * f)
    for p in np.unique(n[:, 2]):
        idx = np.flatnonzero(n[:, 2] == p)
        cur = idx[0]
        for k in idx[1:]:
            gap = n[k, 0] - n[cur, 1]
            short = min(n[cur, 1] - n[cur, 0], n[k, 1] - n[k, 0]) <= fragment
            across = np.any(keep & (n[:, 2] != p) & (n[:, 0] <= n[cur, 1] - f) & (n[:, 1] >= n[k, 0] + f))
            if (gap <= gap_max and short) or (gap <= held_max and across):
                n[cur, 1], n[cur, 3] = max(n[cur, 1], n[k, 1]), max(n[cur, 3], n[k, 3])
                keep[k] = False
            else:
                cur = k
    return keep


def tidy_transcription(notes: np.ndarray, fps: float) -> tuple[np.ndarray, dict[str, int]]:
    """Undo two artefacts of frame-wise transcription before the fingering is planned; ``notes [N, 4]``
    (onset_s, offset_s, pitch, velocity) -> ``(notes, counts)``, sorted by onset and pitch.

    1. *A double stop read with a stagger*: a note that starts at most :data:`CHORD_ALIGN_S` after
       another note of a different pitch, while that one sounds on for at least half the shorter
       note's length (or two frames), starts with it, so that the two are one double-stop event.
    2. *A note read in pieces*: consecutive notes of one pitch with a gap of at most
       :data:`JOIN_GAP_S` (or 1.5 frames) are joined when one of them is a fragment (at most
       :data:`FRAGMENT_S` or 1.5 frames), and with a gap of at most :data:`HELD_GAP_S` when another
       note sounds across the gap (the weaker voice of a double stop, which a bowed string cannot
       re-articulate while the other voice sounds on). Two full-length notes of one pitch with
       nothing across the gap stay two notes (a repeated note).
    3. *A third voice*: a note that starts and ends while two notes of other pitches sound (a blip
       inside a double stop, often a semitone off one of its voices) is dropped. Left in, the score
       validator would keep at most a double stop by ending both held voices at its onset.

    Measured on the demo's pieces (docs/guided.md): rules 1 and 2 took the guide notes' F1 on whole test
    takes from 0.960 to 0.978 and the guide's string agreement with the performance from 0.945 to 0.961;
    the held-voice gap and rule 3 took the guided string accuracy per window from 0.948 to 0.952 on the
    validation pieces and from 0.939 to 0.956 on the test pieces. A score is not tidied: its chords and
    repeated notes are written as meant."""
    n = np.asarray(notes, np.float64).reshape(-1, 4).copy()
    counts = {"double-stop onsets aligned": 0, "note pieces joined": 0, "third voices dropped": 0}
    if len(n) < 2:
        return n, counts
    f = 1.0 / float(fps)
    n = n[np.lexsort((n[:, 2], n[:, 0]))]
    counts["double-stop onsets aligned"] = _align_staggered_onsets(n, f)
    n = n[np.lexsort((n[:, 2], n[:, 0]))]
    keep = _join_pieces(n, f)
    counts["note pieces joined"] = int((~keep).sum())
    n = n[keep]
    n = n[np.lexsort((n[:, 2], n[:, 0]))]
    drop = np.zeros(len(n), bool)
    for j in range(len(n)):
        held = ~drop & (n[:, 2] != n[j, 2]) & (n[:, 0] <= n[j, 0]) & (n[:, 1] >= n[j, 1] - f)
        held[j] = False
        if held.sum() >= 2:
            drop[j] = True
    counts["third voices dropped"] = int(drop.sum())
    return n[~drop], counts


def _validated(notes: np.ndarray, n_frames: int, fps: float, name: str, slur: np.ndarray | None = None):
    """The notes inside the frames, as a validated :class:`Score`, and the repair counts."""
    from violin_lightning.data.score import Score
    from violin_lightning.data.score.playable import validate_score
    from violin_lightning.errors import ScoreError, ScoreWarning

    end = n_frames / fps
    n = np.asarray(notes, np.float64).reshape(-1, 4)
    slur = np.full(len(n), -1) if slur is None else np.asarray(slur, np.int64)
    dropped = int((n[:, 0] >= end).sum())
    slur, n = slur[n[:, 0] < end], n[n[:, 0] < end].copy()
    n[:, 1] = np.minimum(n[:, 1], end)
    if not len(n):
        return None, {"outside the frames": dropped}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ScoreWarning)
        try:
            # the fingering reaches E5 + MAX_STOP (MIDI 100); the score range (to 102) would let 101-102 through
            score = validate_score(Score.from_array(n, name=name, slur=slur),
                                   pitch_max=ins.OPEN_STRINGS[-1] + ins.MAX_STOP)
        except ScoreError:
            return None, {"outside the frames": dropped, "unplayable": len(n)}
    repairs = {str(k): int(v) for k, v in (score.meta.get("validation") or {}).items() if k != "policy"}
    if dropped:
        repairs["outside the frames"] = dropped
    if caught and not repairs:
        repairs["repaired"] = len(caught)
    return score, repairs


def guide_from_notes(notes: np.ndarray, n_frames: int, fps: float, style=None, seed: int = 0,
                     name: str = "guide", slur: np.ndarray | None = None,
                     tidy: bool = False) -> Guide | None:  # fmt: skip
    """The :class:`Guide` for ``notes [N, 4]`` (onset_s, offset_s, pitch, velocity) on ``n_frames`` frames
    at ``fps``; ``style``: a :class:`~.synthetic.PerformerStyle` (default :func:`~.synthetic.neutral_style`);
    ``seed`` seeds the small planned variations (vibrato phase); ``slur``: a slur group per note (-1: none),
    where the score has them (a transcription has none: every note is then its own stroke); ``tidy``: the
    notes are a transcription, tidied first (:func:`tidy_transcription`; its counts join the repairs). None
    when no playable note falls in the frames (generation is then unguided)."""
    from violin_lightning.data import synthetic as syn

    tidied = {}
    if tidy:
        if slur is not None:
            raise ValueError("a transcription has no slurs: tidy=True takes no slur")
        notes, tidied = tidy_transcription(notes, fps)
    score, repairs = _validated(notes, n_frames, fps, name, slur)
    repairs.update({k: v for k, v in tidied.items() if v})
    if score is None:
        return None
    style = syn.neutral_style() if style is None else style
    rng = np.random.default_rng([int(seed), 0x6D1])
    ev = syn.group_events(score)
    fing = syn.finger_events(ev, fps, name)
    t = np.arange(n_frames) / fps
    a, v, sigma, beta, lift, _ = syn.bow_plan(ev, fing, style, n_frames / fps, int(round(fps)), rng)
    tips, hb = syn.finger_plan(ev, fing, style, t, rng)
    psi = syn.inclination_of(sigma)
    tilt = np.deg2rad(style.bow_tilt_deg + 6.0 * (0.5 - a / ins.HAIR_LENGTH))
    bow = ins.bow_pose(syn.contact_of(sigma, beta), psi, a, np.deg2rad(style.bow_skew_deg), tilt, lift)
    e = np.searchsorted(ev.start, t + 0.5 / fps, side="right") - 1  # the event each frame belongs to
    on = (e >= 0) & (t < ev.end[np.maximum(e, 0)] - 0.5 / fps)
    ei = np.maximum(e, 0)
    strings = np.where(on[:, None], fing.strings[ei], -1)
    semis = np.where(strings >= 0, fing.semitone[ei], -1).astype(np.float64)
    stop = np.full((n_frames, 2, 3), np.nan)
    ok = strings >= 0
    stop[ok] = ins.stop_point(strings[ok], semis[ok])
    onset = np.zeros(n_frames, bool)
    start_frames = np.clip(np.round(ev.start * fps).astype(int), 0, n_frames - 1)
    onset[start_frames] = True
    change = np.zeros(n_frames, bool)
    slurred = np.zeros(len(ev.start), bool)
    slurred[1:] = (ev.slur[1:] >= 0) & (ev.slur[1:] == ev.slur[:-1])
    change[start_frames[1:][~slurred[1:]]] = True  # a stroke's start after the first is a bow change
    return Guide(
        fps=float(fps), notes=np.asarray([[n.start, n.end, n.pitch, n.velocity] for n in score.notes], np.float64),
        strings=strings, semitone=semis, finger=np.where(ok, fing.finger[ei], -1), stop=stop, inclination=psi,
        direction=np.sign(np.where(np.abs(v) > 1e-6, v, 0.0)), bow_change=change, onset=onset, speed=v, beta=beta,
        contact=a, lift=lift, fingertips=tips, hand_base=hb, bow_pose=bow, repairs=repairs,
    )  # fmt: skip


def training_arrays(notes: np.ndarray, n_frames: int, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """What the prepared cache stores of a take's guide (planned from its own MIDI, as a transcription
    would give it: no slurs, the neutral style): ``features [F, N_FEATURES]`` and ``points [F, 2, 3]``,
    the stop point of the stopping finger and the bow's contact point on the played string (zeros where
    nothing sounds)."""
    from violin_lightning.data.synthetic import contact_of

    feats = np.zeros((n_frames, N_FEATURES), np.float32)
    points = np.zeros((n_frames, 2, 3), np.float32)
    g = guide_from_notes(notes, n_frames, fps) if len(notes) else None
    if g is None:
        return feats, points
    on = g.strings[:, 0] >= 0
    points[on, 0] = np.nan_to_num(g.stop[on, 0])
    sigma = np.where(g.strings[:, 1] >= 0, g.strings[:, 0] + 0.5, g.strings[:, 0]).astype(np.float64)
    points[on, 1] = contact_of(sigma[on], g.beta[on])
    return g.features(), points


# --- does a guide MIDI fit the audio? -------------------------------------------------------------------

#: A guide MIDI of which fewer than this share of the notes can be played over the audio is named.
MIN_PLAYED_SHARE = 0.9
#: A guide MIDI whose onsets correlate less than this with the audio's (:func:`onset_correlation`) is
#: named: on four of the synthetic violinist's 12 s takes a take's own MIDI gave 0.65 to 0.77 and the
#: other three pieces' MIDI -0.19 to 0.18 (``tests/test_bad_input.py`` holds one pair). Short audio has
#: fewer onsets to tell them apart: on 8 s takes the own MIDI gave 0.55 to 0.72, and one other piece 0.31.
MIN_ONSET_CORRELATION = 0.3
#: The width (s) of the Gaussian each onset becomes in :func:`onset_correlation`: the detector's timing
#: spread on bowed notes, and a frame or two of misalignment, are inside it.
ONSET_SIGMA_S = 0.05
#: Audio quieter than this RMS (dBFS) has no onsets to compare with.
SOUNDING_DBFS = -50.0


def onset_correlation(onsets_s: np.ndarray, audio: np.ndarray, sr: int, duration_s: float) -> float | None:
    """The Pearson correlation of the onsets ``onsets_s`` (a MIDI's note starts, s) and the audio's (librosa's
    onset detector on ``audio`` ``[S]`` or ``[S, C]`` at ``sr`` Hz), each a train of Gaussians of
    :data:`ONSET_SIGMA_S` on a 100 Hz grid over ``[0, duration_s)``, at zero lag (the MIDI is meant to be
    aligned to the audio). None where it is not defined: audio that does not sound (under
    :data:`SOUNDING_DBFS`), or no onset of either inside the span."""
    import librosa
    from scipy.ndimage import gaussian_filter1d

    y = np.asarray(audio, np.float32)
    y = y.mean(axis=1) if y.ndim == 2 else y
    rms = float(np.sqrt(np.mean(np.square(y, dtype=np.float64)))) if y.size else 0.0
    if rms < 10 ** (SOUNDING_DBFS / 20):
        return None
    heard = librosa.onset.onset_detect(y=y, sr=sr, units="time")
    rate = 100.0
    n = max(int(np.ceil(duration_s * rate)), 1)
    trains = []
    for t in (np.asarray(onsets_s, np.float64), np.asarray(heard, np.float64)):
        k = np.round(t[(t >= 0) & (t < duration_s)] * rate).astype(np.int64)
        if not len(k):
            return None
        x = np.bincount(np.clip(k, 0, n - 1), minlength=n).astype(np.float64)
        trains.append(gaussian_filter1d(x, ONSET_SIGMA_S * rate, mode="constant"))
    a, b = trains
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a @ a) * (b @ b)))
    return float(a @ b / den) if den > 0 else None


def guide_midi_mismatch(notes: np.ndarray, played: int, duration_s: float, audio: np.ndarray | None = None,
                        sr: int | None = None) -> str | None:  # fmt: skip
    """Why a guide MIDI's ``notes [N, 4]``, of which the guide plays ``played`` over the audio's ``duration_s``,
    look like another recording's, or None: under :data:`MIN_PLAYED_SHARE` of them played, or (given the
    ``audio`` at ``sr`` Hz) onsets that correlate under :data:`MIN_ONSET_CORRELATION` with the audio's. The
    reason names both: the notes dropped and the correlation."""
    n = len(notes)
    corr = onset_correlation(notes[:, 0], audio, int(sr), duration_s) if audio is not None and n else None
    few = played < MIN_PLAYED_SHARE * n
    if not few and (corr is None or corr >= MIN_ONSET_CORRELATION):
        return None
    if few:
        count = f"only {played} of its {n} notes"
    else:
        count = f"all {n} of its notes" if played == n else f"{played} of its {n} notes"
    why = f"{count} can be played over the audio's {duration_s:.1f} s ({n - played} dropped)"
    if corr is not None:
        why += (f"{'; ' if few else ', but '}its onsets correlate {corr:.2f} with the audio's (librosa's onset "
                f"detector; under {MIN_ONSET_CORRELATION:g} the notes are not the ones the audio plays, or not "
                "aligned to it)")
    return why
