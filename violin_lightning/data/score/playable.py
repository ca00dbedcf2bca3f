"""A score made playable on a violin: the violin's range, note lengths, at most a double stop on
adjacent strings (:func:`validate_score`), or a refusal that names the score and the note. Every
source of scores goes through it.

Times are in seconds, pitches are MIDI note numbers, velocities are 1..127.
"""

from __future__ import annotations

import warnings
from collections import Counter
from dataclasses import replace

import numpy as np

from violin_lightning.data.score import Note, Score
from violin_lightning.errors import ScoreError, ScoreWarning
from violin_lightning.instrument import OPEN_STRINGS

#: The violin's range (inclusive): open G3 up to F#7, the default MIDI-roll range.
VIOLIN_MIN = 55
VIOLIN_MAX = 102
#: The highest stop (semitones above an open string) a double stop may use.
MAX_STOP_SEMITONES = 24
#: Notes whose onsets lie within this many seconds of each other form one chord (a double stop).
CHORD_TOLERANCE_S = 0.03
#: An earlier note that overlaps a later onset by at most this long is a legato overlap, not a
#: double stop: it is ended at the later onset.
LEGATO_OVERLAP_S = 0.05
#: Notes shorter than this (but longer than zero) are lengthened to it (s).
MIN_NOTE_S = 0.02

POLICIES = ("transpose", "refuse")


def double_stop_playable(low: int, high: int, max_stop: int = MAX_STOP_SEMITONES) -> bool:
    """Whether pitches ``low <= high`` can sound together on two adjacent strings with one hand
    frame: the lower on string s, the upper on s+1, each 0..``max_stop`` semitones above its open
    string, and the two stops at most a hand's width apart (the upper stop 5 below to 7 above the
    lower one) unless one of them is an open string."""
    low, high = int(min(low, high)), int(max(low, high))
    for s in range(len(OPEN_STRINGS) - 1):
        a, b = low - OPEN_STRINGS[s], high - OPEN_STRINGS[s + 1]
        if 0 <= a <= max_stop and 0 <= b <= max_stop and (a == 0 or b == 0 or -5 <= b - a <= 7):
            return True
    return False


def _set_playable(pitches: list[int]) -> bool:
    if len(pitches) <= 1:
        return True
    if len(pitches) == 2:
        return double_stop_playable(pitches[0], pitches[1])
    return False


def _note_str(n: Note) -> str:
    return f"pitch {n.pitch} at {n.start:.3f}-{n.end:.3f} s"


class _Fixes:
    """Counts the changes made to one score and emits one warning per kind."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.counts: Counter = Counter()
        self.first: dict[str, str] = {}

    def add(self, kind: str, detail: str) -> None:
        self.counts[kind] += 1
        self.first.setdefault(kind, detail)

    def emit(self) -> None:
        for kind, count in self.counts.items():
            warnings.warn(
                f"score {self.name!r}: {kind}: {count} note(s) (first: {self.first[kind]})",
                ScoreWarning,
                stacklevel=3,
            )


def validate_score(
    score: Score,
    policy: str = "transpose",
    max_polyphony: int = 2,
    pitch_min: int = VIOLIN_MIN,
    pitch_max: int = VIOLIN_MAX,
) -> Score:
    """Make ``score`` playable on a violin, or refuse it.

    ``policy="transpose"`` repairs, with one :class:`ScoreWarning` per kind of repair:

    - notes outside ``pitch_min..pitch_max`` are moved by whole octaves into the range;
    - notes of zero or negative length (grace notes whose note-off precedes the note-on) are
      dropped; notes shorter than ``MIN_NOTE_S`` are lengthened to it;
    - velocities are clipped to 1..127;
    - a note re-struck while the same pitch still sounds ends the earlier one; an overlap of at most
      ``LEGATO_OVERLAP_S`` into a later onset is ended at that onset (legato, not a double stop);
    - more than ``max_polyphony`` simultaneous notes, or a double stop that cannot be played on two
      adjacent strings, are thinned: held notes end at the new onset, then a chord keeps its top
      note and the highest note below it that forms a playable double stop.

    ``policy="refuse"`` raises :class:`ScoreError` (naming the score and the first offending note)
    for anything the repairs above would change, except legato overlaps and re-struck pitches,
    which are always ended silently. A score with no notes is refused under either policy.

    Returns a new :class:`Score` (same name; ``meta["validation"]`` holds the repair counts).
    """
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    if max_polyphony < 1:
        raise ValueError(f"max_polyphony must be >= 1, got {max_polyphony}")
    name = score.name
    refuse = policy == "refuse"
    fixes = _Fixes(name)
    if not score.notes:
        raise ScoreError(f"score {name!r} has no notes")
    notes = []
    for n in score.notes:
        checked = _checked_note(n, name, refuse, pitch_min, pitch_max, fixes)
        if checked is not None:
            notes.append(checked)
    if not notes:
        raise ScoreError(f"score {name!r} has no playable notes (all {len(score.notes)} had zero length)")
    notes = _limit_polyphony(notes, name, refuse, max_polyphony, fixes)
    if not notes:
        raise ScoreError(f"score {name!r} has no notes left after thinning")
    fixes.emit()
    meta = dict(score.meta)
    meta["validation"] = {"policy": policy, **{k: int(v) for k, v in fixes.counts.items()}}
    return Score(notes, name, meta)


def _checked_note(
    n: Note, name: str, refuse: bool, pitch_min: int, pitch_max: int, fixes: _Fixes
) -> Note | None:
    """One note of score ``name`` made playable on its own (range, length, velocity; see
    :func:`validate_score`), None when it is dropped; ``ScoreError`` when ``refuse`` and it needs a repair."""
    if not (np.isfinite(n.start) and np.isfinite(n.end)):
        raise ScoreError(f"score {name!r}: note {n.pitch} has a non-finite time ({n.start}, {n.end})")
    p = _in_range(n, name, refuse, pitch_min, pitch_max, fixes)
    dur = n.end - n.start
    if dur <= 0.0:
        if refuse:
            raise ScoreError(f"score {name!r}: {_note_str(n)} has zero or negative length (a grace note?)")
        fixes.add("dropped zero-length note", _note_str(n))
        return None
    end = n.end
    if dur < MIN_NOTE_S:
        if refuse:
            raise ScoreError(f"score {name!r}: {_note_str(n)} is shorter than {MIN_NOTE_S * 1000:.0f} ms")
        end = n.start + MIN_NOTE_S
        fixes.add(f"lengthened to {MIN_NOTE_S * 1000:.0f} ms", _note_str(n))
    v = int(n.velocity)
    if not 1 <= v <= 127:
        if refuse:
            raise ScoreError(f"score {name!r}: {_note_str(n)} has velocity {v} outside 1..127")
        fixes.add("velocity clipped to 1..127", f"{_note_str(n)} velocity {v}")
        v = int(np.clip(v, 1, 127))
    return Note(p, float(n.start), float(end), v, int(n.slur))


def _in_range(n: Note, name: str, refuse: bool, pitch_min: int, pitch_max: int, fixes: _Fixes) -> int:
    """The pitch of ``n`` moved by whole octaves into ``pitch_min..pitch_max`` (``ScoreError`` when
    ``refuse`` and it is outside, or when the range is narrower than an octave)."""
    p = int(n.pitch)
    if pitch_min <= p <= pitch_max:
        return p
    if refuse:
        raise ScoreError(
            f"score {name!r}: {_note_str(n)} is outside the violin's range {pitch_min}..{pitch_max}"
        )
    while p < pitch_min:
        p += 12
    while p > pitch_max:
        p -= 12
    if p < pitch_min:  # range narrower than an octave
        raise ScoreError(f"score {name!r}: {_note_str(n)} cannot be transposed into {pitch_min}..{pitch_max}")
    fixes.add("transposed by octaves into the violin's range", f"{_note_str(n)} -> {p}")
    return p


def _chord_pitches(notes: list[Note], group, ends: list[float], keep: list[bool]) -> dict[int, int]:
    """``{pitch: note index}`` of the notes of one onset ``group``; of a chord's duplicate pitches the longest is
    kept (the others' ``keep`` set False)."""
    by_pitch: dict[int, int] = {}
    for k in group:
        p = notes[k].pitch
        if p in by_pitch:
            other = by_pitch[p]
            drop, stay = (k, other) if ends[k] <= ends[other] else (other, k)
            keep[drop] = False
            by_pitch[p] = stay
        else:
            by_pitch[p] = k
    return by_pitch


def _still_held(notes: list[Note], active: list[int], ends: list[float], t0: float, by_pitch: dict) -> list[int]:
    """The held notes of ``active`` that still sound at the onset ``t0``: those that have ended, overlap legato or
    are struck again at ``t0`` end there (``ends`` updated)."""
    still: list[int] = []
    for a in active:
        if ends[a] <= t0 + 1e-9:
            ends[a] = min(ends[a], t0)  # rounding: a note ending at the onset does not overlap it
            continue
        if ends[a] - t0 <= LEGATO_OVERLAP_S or notes[a].pitch in by_pitch:
            ends[a] = t0
            continue
        still.append(a)
    return still


def _limit_polyphony(notes: list[Note], name: str, refuse: bool, max_poly: int, fixes: _Fixes) -> list[Note]:
    """Sweep the onsets in time order; see :func:`validate_score`."""
    notes = sorted(notes, key=lambda n: (n.start, -n.pitch))
    ends = [n.end for n in notes]  # mutable copy of the note ends
    keep = [True] * len(notes)
    active: list[int] = []
    i = 0
    while i < len(notes):
        t0 = notes[i].start
        j = i
        while j < len(notes) and notes[j].start - t0 <= CHORD_TOLERANCE_S:
            j += 1
        by_pitch = _chord_pitches(notes, range(i, j), ends, keep)
        group = sorted(by_pitch.values(), key=lambda k: -notes[k].pitch)
        active = _still_held(notes, active, ends, t0, by_pitch)
        pitches = sorted([notes[k].pitch for k in active + group])
        if len(pitches) > max_poly or (max_poly >= 2 and not _set_playable(pitches)):
            if refuse:
                what = (
                    f"{len(pitches)} simultaneous notes (at most {max_poly} allowed)"
                    if len(pitches) > max_poly
                    else "a double stop that cannot be played on adjacent strings"
                )
                raise ScoreError(f"score {name!r}: at {t0:.3f} s, pitches {pitches} make {what}")
            # end the held notes at the new onset
            for a in active:
                ends[a] = t0
                fixes.add(
                    "held note ended at a later onset to keep at most a double stop", _note_str(notes[a])
                )
            active = []
            kept = [group[0]]
            for k in group[1:]:
                cand = sorted([notes[q].pitch for q in kept] + [notes[k].pitch])
                if len(cand) <= max_poly and (max_poly < 2 or _set_playable(cand)):
                    kept.append(k)
                else:
                    keep[k] = False
                    fixes.add("chord thinned to a playable double stop", _note_str(notes[k]))
            group = kept
        active = active + group
        i = j
    out = []
    for k, n in enumerate(notes):
        if not keep[k]:
            continue
        end = ends[k]
        if end - n.start < MIN_NOTE_S:
            end = n.start + MIN_NOTE_S
        out.append(replace(n, end=float(end)))
    return out


def max_simultaneous(score: Score) -> int:
    """The largest number of notes of ``score`` that sound at one instant (half-open intervals)."""
    events = sorted(
        [(n.start, 1) for n in score.notes] + [(n.end, -1) for n in score.notes], key=lambda e: (e[0], e[1])
    )
    cur = best = 0
    for _, d in events:
        cur += d
        best = max(best, cur)
    return best
