"""Guided generation: M's motion made to play the notes of a guide (:mod:`violin_lightning.data.guide`).

A :class:`Guidance` says where the guide's notes come from and how the motion follows it:

* ``source``: ``"t"`` (the learned transcriber T reads the audio's mel; the default), ``"tracker"``
  (the training-free pitch tracker reads the audio; long-form generation only, a window batch has no
  audio) or ``"midi"`` (the true MIDI: the upper bound a perfect transcription would give). With
  ``"t"`` or ``"tracker"`` the true MIDI is never read.
* ``mode``: ``"constrain"`` imposes the guide's rows on M's x0 estimate at every denoising step
  (:meth:`~violin_lightning.models.motion.module.MotionDiffusionModule.sample`'s ``constraint``, EDGE's
  replacement), so that M's other rows are denoised around them; ``"snap"`` moves a finished sample
  onto the guide afterwards (:func:`snap_to_guide`), the simple baseline.
* ``rows``: which rows (:meth:`~violin_lightning.data.guide.Guide.targets`): ``"contact"`` (the left
  fingertips and the bow) or ``"hands"`` (both hands and the bow).
* An M trained with ``guide_conditioning`` also gets the guide as a condition (:meth:`Guidance.features`;
  ``mode="condition"`` uses it alone, without constraining), with the classifier-free ``weight``.

M's ``test_step`` and long-form generation use it; the baselines' rows of the table use its snap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.errors import InputError

SOURCES = ("t", "tracker", "midi")
MODES = ("constrain", "snap", "condition")


def guide_label(source: str = "t", mode: str = "constrain", rows: str = "hands") -> str:
    """A guide's name in a table row: ``guide (T)`` (both hands and the bow constrained), ``guide (T,
    fingertips)`` (the left fingertips and the bow), ``guide (true MIDI)``, ``snap (T)``, ..."""
    src = {"t": "T", "tracker": "tracker", "midi": "true MIDI"}[source]
    name = {"constrain": "guide", "snap": "snap", "condition": "condition"}[mode]
    return f"{name} ({src}{', fingertips' if rows == 'contact' and mode == 'constrain' else ''})"


@dataclass
class Guidance:
    """See the module docstring. ``transcriber``: T (for ``source="t"``); ``fps``/``pitch_min``: the
    data's; ``seed``: the guide's planned variations."""

    source: str = "t"
    mode: str = "constrain"
    rows: str = "hands"
    fps: float = 30.0
    pitch_min: int = 55
    seed: int = 0
    transcriber: Any = None
    #: ``take index -> full take`` (:meth:`ViolinDataModule.full_take`): when given, each window's guide is
    #: its slice of the guide planned on the whole take's transcription (as long-form generation plans it);
    #: otherwise each window is transcribed and planned alone.
    takes: Any = None
    window: int = 120
    #: Classifier-free guidance weight for an M trained with the guide as a condition (1: conditional).
    weight: float = 1.0

    def __post_init__(self) -> None:
        from violin_lightning.data.guide import TARGET_ROWS

        if self.source not in SOURCES or self.mode not in MODES or self.rows not in TARGET_ROWS:
            raise ValueError(f"guide source must be one of {SOURCES}, mode one of {MODES}, rows one of {TARGET_ROWS}; "
                             f"got {self.source!r}, {self.mode!r}, {self.rows!r}")  # fmt: skip
        if self.source == "t" and self.transcriber is None:
            raise ValueError("guide source 't' needs a transcriber (t_ckpt=...)")

    @property
    def label(self) -> str:
        """How a table row names it: ``guide (T)``, ``snap (true MIDI)``, ..."""
        return guide_label(self.source, self.mode, self.rows)

    def window_notes(self, batch: dict) -> list[np.ndarray]:
        """The notes ``[N, 4]`` each window of ``batch`` plays, read from its mel by T (``"t"``) or from its
        true rolls (``"midi"``); a note sounding at a window's first frame starts there."""
        from violin_lightning.metrics.notes import rolls_to_notes

        mask = batch["mask"].bool()
        if self.source == "t":
            return self.transcriber.notes(batch["mel"].to(self.transcriber.head.weight.device),
                                          mask.to(self.transcriber.head.weight.device))
        if self.source == "midi":
            rolls, keep = batch["midi"].float().cpu().numpy(), mask.cpu().numpy()
            return [rolls_to_notes(rolls[b][keep[b]], self.fps, self.pitch_min,
                                   sustained_start=True) for b in range(len(rolls))]
        raise ValueError("the tracker reads audio: it guides long-form generation, not a batch of windows")

    def guides(self, notes: list[np.ndarray], n_frames: int) -> list:
        """One :class:`~violin_lightning.data.guide.Guide` (or None: no playable note) per window."""
        from violin_lightning.data.guide import guide_from_notes

        tidy = self.source != "midi"  # a transcription is tidied, a score is taken as written
        return [guide_from_notes(n, n_frames, self.fps, seed=self.seed, tidy=tidy) if len(n) else None for n in notes]

    def batch_guides(self, batch: dict) -> tuple[list, list[np.ndarray]]:
        """``(guides, notes)`` of each window of ``batch``: slices of the whole takes' guides when ``takes``
        is given (planned once per take, then kept), else each window's own (:meth:`window_notes`)."""
        F = batch["motion"].shape[1]
        if self.takes is None:
            guides = self.guides(self.window_notes(batch), F)
            return guides, [np.zeros((0, 4)) if g is None else g.notes for g in guides]
        cache = self.__dict__.setdefault("_take_guides", {})
        out = []
        for t, s in zip(batch["take"].tolist(), batch["start"].tolist()):
            if t not in cache:
                cache[t] = self.take_guide(self.takes(t))
            out.append(None if cache[t] is None else cache[t].window(int(s), F))
        return out, [np.zeros((0, 4)) if g is None else g.notes for g in out]

    def take_guide(self, take: dict):
        """The guide of a whole take (:meth:`ViolinDataModule.full_take`): its transcription by T, or its
        true notes, planned by :func:`~violin_lightning.data.guide.guide_from_notes` (None: no playable note)."""
        from violin_lightning.data.guide import guide_from_notes
        from violin_lightning.metrics.notes import rolls_to_notes
        from violin_lightning.models.motion.longform import transcribe_long

        if self.source == "t":
            notes = self.transcriber.read_notes(transcribe_long(self.transcriber, np.asarray(take["mel"]), self.window))
        elif self.source == "midi":
            notes = rolls_to_notes(np.asarray(take["midi"]), self.fps, self.pitch_min)
        else:
            raise ValueError("the tracker reads audio; the data module's takes hold features")
        tidy = self.source != "midi"
        return guide_from_notes(notes, len(take["mel"]), self.fps, seed=self.seed, tidy=tidy) if len(notes) else None

    def constraint(self, guides: list, like: Tensor, rows: str | None = None) -> tuple[Tensor, Tensor] | None:
        """``(mask [B, F, 77, 1], value [B, F, 77, 3])`` for :meth:`MotionDiffusionModule.sample` (windows
        without a guide are left free; ``rows``: default this guidance's); None when no window has one."""
        if all(g is None for g in guides):
            return None
        B, F = like.shape[:2]
        mask = np.zeros((B, F, sk.N_ROWS), bool)
        value = np.zeros((B, F, sk.N_ROWS, 3), np.float32)
        for b, g in enumerate(guides):
            if g is not None:
                mask[b], value[b] = g.targets(rows or self.rows)
        return torch.from_numpy(mask)[..., None].to(like.device), torch.from_numpy(value).to(like)

    def features(self, guides: list, like: Tensor) -> Tensor:
        """The guide stream ``[B, F, 19]`` of an M trained with ``guide_conditioning``: each window's
        :meth:`~violin_lightning.data.guide.Guide.features` and a presence flag (zeros without a guide)."""
        from violin_lightning.data.guide import stream

        return torch.from_numpy(np.stack([stream(g, like.shape[1]) for g in guides])).to(like)

    def snap(self, pred: Tensor, guides: list) -> Tensor:
        """:func:`snap_to_guide` on every window with a guide."""
        out = pred.clone()
        for b, g in enumerate(guides):
            if g is not None:
                out[b] = torch.from_numpy(snap_to_guide(pred[b].double().cpu().numpy(), g)).to(pred)
        return out


def snap_to_guide(x: np.ndarray, guide, sigma: float = 1.5) -> np.ndarray:
    """Post-hoc inverse kinematics of motion ``x [F, 77, 3]`` (violin-local) onto ``guide``.

    * The bow takes the guide's pose, and the right hand moves with it rigidly (its joints keep their
      place in the bow's frame: the hand holds the frog as it did).
    * The left hand is translated as a whole (it keeps its shape) by the mean offset of its fingertips to
      the guide's fingertips, smoothed over time (Gaussian, ``sigma`` frames, so the motion stays smooth);
      then each finger bends the rest of the way: its PIP, DIP and tip move by 1/3, 2/3 and all of the
      remaining offset, so that every fingertip lands on the guide's.
    """
    from scipy.ndimage import gaussian_filter1d

    x = np.asarray(x, np.float64).copy()
    bow_m = x[:, list(sk.BOW_POSE_ROWS)]
    r_rows = list(sk.RIGHT_HAND_ROWS) + sk.idx("r_wrist")
    x[:, r_rows] = geometry.points_to_world(geometry.points_to_local(x[:, r_rows], bow_m), guide.bow_pose)
    x[:, list(sk.BOW_POSE_ROWS)] = guide.bow_pose
    tips = list(sk.FINGERTIPS_LEFT)
    d = guide.fingertips - x[:, tips]  # [F, 4, 3]
    shift = gaussian_filter1d(d.mean(1), sigma, axis=0, mode="nearest") if len(x) > 1 else d.mean(1)
    l_rows = list(sk.LEFT_HAND_ROWS) + sk.idx("l_wrist")
    x[:, l_rows] += shift[:, None]
    rest = guide.fingertips - x[:, tips]
    for k, f in enumerate(sk.FINGERS):
        for w, joint in zip((1 / 3, 2 / 3, 1.0), ("pip", "dip", "tip")):
            x[:, sk.idx(f"l_{f}_{joint}")[0]] += w * rest[:, k]
    return x


def notes_from_audio(source: str, audio: np.ndarray, sr: int, fps: float, n_frames: int, mel: np.ndarray | None = None,
                     window: int | None = None, transcriber=None, midi=None, progress: bool = False):  # fmt: skip
    """``(notes [N, 4], how)``: the notes ``source`` reads from a whole piece, as read (not tidied), and
    a phrase saying who read them. ``source``: ``"t"`` (T reads ``mel [F, n_mels]`` in windows of
    ``window`` frames, :func:`~violin_lightning.models.motion.longform.transcribe_long`, with a progress bar over
    the windows of long audio when ``progress``), ``"tracker"`` (the pitch tracker reads ``audio``; notes
    starting after the ``n_frames`` frames at ``fps`` are dropped) or ``"midi"`` (the notes of the MIDI
    file ``midi``: a score the audio plays, aligned to it)."""
    from violin_lightning.models.motion.longform import transcribe_long
    from violin_lightning.models.transcriber import track_notes

    if source == "t":
        notes = transcriber.read_notes(transcribe_long(transcriber, mel, window, progress=progress))
        how = f"T ({getattr(transcriber, 'checkpoint_path', 'in memory')})"
    elif source == "tracker":
        notes, how = track_notes(audio, sr, fps), "the pitch tracker (pyin)"
        notes = notes[notes[:, 0] < n_frames / fps]
    elif source == "midi":
        import pretty_midi

        from violin_lightning.data.features import notes_array

        try:
            notes = notes_array(pretty_midi.PrettyMIDI(str(midi)))
        except Exception as err:
            raise InputError(f"guide_midi: {midi} could not be read as MIDI ({type(err).__name__}: {err})") from None
        how = f"the MIDI file {midi}"
    else:
        raise ValueError(f"guide source must be t, tracker, midi or none, got {source!r}")
    return notes, how


def reading_mismatch(n_notes: int, audio: np.ndarray, sr: int) -> str | None:
    """Why ``n_notes`` read from ``audio`` (``[S]`` or ``[S, C]`` at ``sr`` Hz) look wrong, or None: no
    note in audio that sounds (RMS above -50 dBFS), or over three times as many notes, or under a third,
    as the audio has onsets (librosa's onset detector), with 10 notes of slack for legato and ornaments."""
    import librosa

    y = np.asarray(audio, np.float32)
    y = y.mean(axis=1) if y.ndim == 2 else y
    rms = float(np.sqrt(np.mean(np.square(y, dtype=np.float64)))) if y.size else 0.0
    if rms < 10 ** (-50 / 20):
        return None
    onsets = len(librosa.onset.onset_detect(y=y, sr=sr, units="time"))
    if n_notes == 0:
        return f"no note was read from audio that sounds ({20 * np.log10(rms):.0f} dBFS RMS, {onsets} onsets)"
    if n_notes > 3 * onsets + 10 or 3 * n_notes + 10 < onsets:
        return f"{n_notes} notes were read where the audio has {onsets} onsets"
    return None


def guide_for_audio(source: str, audio: np.ndarray, sr: int, mel: np.ndarray | None, fps: float, window: int | None,
                    transcriber=None, seed: int = 0, midi=None, progress: bool = False,
                    n_frames: int | None = None):  # fmt: skip
    """The guide of a whole piece for long-form generation: ``(Guide or None, notes [N, 4], message)``, the
    notes being those the guide plays (a transcription tidied, :func:`~violin_lightning.data.guide.tidy_transcription`).
    ``source``: ``"t"``, ``"tracker"`` or ``"midi"`` (:func:`notes_from_audio`) or ``"none"``; the guide
    covers the frames of ``mel [F, n_mels]`` (or ``n_frames`` of them when no mel is given, as the
    tracker and a MIDI file need none). A transcription without a playable note gives no guide
    (unguided motion) and says so."""
    from violin_lightning.data.guide import guide_from_notes, guide_midi_mismatch

    F = len(mel) if mel is not None else int(n_frames)
    if source == "none":
        return None, np.zeros((0, 4)), "unguided (guide=none)"
    notes, how = notes_from_audio(source, audio, sr, fps, F, mel, window, transcriber, midi, progress)
    if source in ("t", "tracker") and audio is not None and (why := reading_mismatch(len(notes), audio, sr)):
        import warnings

        warnings.warn(f"{how}: {why}; the recording may be outside what it was trained on (docs/transcription.md)",
                      stacklevel=2)  # fmt: skip
    guide = guide_from_notes(notes, F, fps, seed=seed, tidy=source != "midi") if len(notes) else None
    if guide is None:
        return None, notes, f"the transcription by {how} holds no playable note: generating unguided motion"
    fixed = f"; repaired: {guide.repairs}" if guide.repairs else ""
    if source == "midi" and (why := guide_midi_mismatch(notes, len(guide.notes), F / fps, audio, sr)):
        import warnings

        rep = f" (repaired: {guide.repairs})" if guide.repairs else ""
        warnings.warn(f"guide_midi: {midi}: {why}{rep}; is it the MIDI of this recording, aligned to it?",
                      stacklevel=2)
    return (guide, guide.notes,
            f"guided by {'the transcription of ' if source != 'midi' else ''}{how}: {len(guide.notes)} notes{fixed}")
