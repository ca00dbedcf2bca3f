"""Scores from MIDI files: the violin track chosen, merged when a part is split over tracks, and
validated (:func:`~violin_lightning.data.score.playable.validate_score`)."""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

import numpy as np
import pretty_midi

from violin_lightning.data.score import GM_VIOLIN, Note, Score
from violin_lightning.data.score.playable import (
    VIOLIN_MAX,
    VIOLIN_MIN,
    ScoreError,
    ScoreWarning,
    validate_score,
)

#: Track names taken for a violin.
_VIOLIN_NAME = re.compile(r"vio?l(in|ino|on)?\b|\bvln\b|\bvn\b|violin", re.IGNORECASE)
#: Track and part names of the violin's larger relatives, never taken for the violin.
NOT_VIOLIN = re.compile(r"viola|cello|violone|contrab", re.IGNORECASE)


def _is_violin(inst: pretty_midi.Instrument) -> bool:
    name = inst.name or ""
    if NOT_VIOLIN.search(name):
        return False
    return inst.program == GM_VIOLIN or bool(_VIOLIN_NAME.search(name))


def _in_range_fraction(inst: pretty_midi.Instrument) -> float:
    p = np.array([n.pitch for n in inst.notes])
    return float(np.mean((p >= VIOLIN_MIN) & (p <= VIOLIN_MAX))) if len(p) else 0.0


def _count_note_ons(path: Path) -> int:
    """Note-on events (velocity > 0) in the file, all tracks and channels."""
    import mido

    try:
        mf = mido.MidiFile(str(path), clip=True)
    except Exception:  # already read by pretty_midi; a second parser's complaint is not fatal
        return 0
    return sum(1 for tr in mf.tracks for m in tr if m.type == "note_on" and m.velocity > 0)


def score_from_midi(path: str | os.PathLike, name: str | None = None, policy: str = "transpose") -> Score:
    """Read a MIDI file into a validated :class:`Score`.

    Track choice: the first violin track (GM program 40, or a track named violin/violino/vln that
    is not a viola); failing that, the only melodic (non-drum) track; failing that, the melodic
    track with most notes inside the violin's range (ties: the higher median pitch). Tracks with the
    same program and name as the chosen one are merged into it (a part split over tracks). Files
    written with many ticks per quarter (music21 writes 10080) are accepted.

    Raises :class:`ScoreError`, naming the file, when it cannot be read or holds no notes; then
    :func:`validate_score` with ``policy`` (which may warn or raise).
    """
    path = Path(path)
    name = name or path.stem
    old_max_tick = pretty_midi.pretty_midi.MAX_TICK
    try:
        pretty_midi.pretty_midi.MAX_TICK = max(old_max_tick, 1e10)
        pm = pretty_midi.PrettyMIDI(str(path))
    except Exception as e:  # mido/pretty_midi raise many kinds (OSError, EOFError, ValueError, KeyError...)
        raise ScoreError(f"cannot read MIDI file {str(path)!r}: {type(e).__name__}: {e}") from e
    finally:
        pretty_midi.pretty_midi.MAX_TICK = old_max_tick
    n_unended = _count_note_ons(path) - sum(len(inst.notes) for inst in pm.instruments)
    melodic = [inst for inst in pm.instruments if not inst.is_drum and inst.notes]
    if n_unended > 0:
        # a note-off at or before its note-on (music21 writes grace notes so): pretty_midi drops it
        msg = (
            f"MIDI file {str(path)!r}: {n_unended} note-on(s) with no later note-off "
            "(zero-length or grace notes whose note-off precedes the note-on)"
        )
        if policy == "refuse":
            raise ScoreError(msg)
        warnings.warn(msg + ": dropped zero-length note(s)", ScoreWarning, stacklevel=2)
    if not melodic:
        raise ScoreError(f"MIDI file {str(path)!r} has no notes (outside drum tracks)")
    violins = [inst for inst in melodic if _is_violin(inst)]
    if violins:
        chosen = violins[0]
        reason = "violin track"
    elif len(melodic) == 1:
        chosen = melodic[0]
        reason = "only melodic track"
    else:
        chosen = max(melodic, key=lambda i: (_in_range_fraction(i), np.median([n.pitch for n in i.notes])))
        reason = "track with most notes in the violin's range"
        warnings.warn(
            f"MIDI file {str(path)!r} has no violin track; using track {chosen.name!r} "
            f"(program {chosen.program}) of {len(melodic)}",
            ScoreWarning,
            stacklevel=2,
        )
    merged = [inst for inst in melodic if inst.program == chosen.program and inst.name == chosen.name]
    notes = [
        Note(int(n.pitch), float(n.start), float(n.end), int(n.velocity))
        for inst in merged
        for n in inst.notes
    ]
    meta = {"source": str(path), "track": chosen.name, "program": int(chosen.program), "track_choice": reason}
    return validate_score(Score(notes, name, meta), policy=policy)
