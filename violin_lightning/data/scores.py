"""Where scores come from: MIDI files, a seeded melody generator, and violin parts of the music21
corpus. Every source goes through :func:`validate_score`, which makes a score playable on a violin
(range, note lengths, at most a double stop on adjacent strings) or refuses it with a message that
names the score and the note.

Times are in seconds, pitches are MIDI note numbers, velocities are 1..127.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import warnings
import zipfile
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pretty_midi

from violin_lightning.data.score import GM_VIOLIN, Note, Score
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


class ScoreError(ValueError):
    """A score (or the file it came from) cannot be played on a violin or cannot be read."""


class ScoreWarning(UserWarning):
    """A score was changed to make it playable (transposed, trimmed, note dropped)."""


# --------------------------------------------------------------------------------------------------
# validation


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

    notes: list[Note] = []
    for n in score.notes:
        if not (np.isfinite(n.start) and np.isfinite(n.end)):
            raise ScoreError(f"score {name!r}: note {n.pitch} has a non-finite time ({n.start}, {n.end})")
        p = int(n.pitch)
        if p < pitch_min or p > pitch_max:
            if refuse:
                raise ScoreError(
                    f"score {name!r}: {_note_str(n)} is outside the violin's range {pitch_min}..{pitch_max}"
                )
            while p < pitch_min:
                p += 12
            while p > pitch_max:
                p -= 12
            if p < pitch_min:  # range narrower than an octave
                raise ScoreError(
                    f"score {name!r}: {_note_str(n)} cannot be transposed into {pitch_min}..{pitch_max}"
                )
            fixes.add("transposed by octaves into the violin's range", f"{_note_str(n)} -> {p}")
        dur = n.end - n.start
        if dur <= 0.0:
            if refuse:
                raise ScoreError(
                    f"score {name!r}: {_note_str(n)} has zero or negative length (a grace note?)"
                )
            fixes.add("dropped zero-length note", _note_str(n))
            continue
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
        notes.append(Note(p, float(n.start), float(end), v, int(n.slur)))
    if not notes:
        raise ScoreError(f"score {name!r} has no playable notes (all {len(score.notes)} had zero length)")

    notes = _limit_polyphony(notes, name, refuse, max_polyphony, fixes)
    if not notes:
        raise ScoreError(f"score {name!r} has no notes left after thinning")
    fixes.emit()
    meta = dict(score.meta)
    meta["validation"] = {"policy": policy, **{k: int(v) for k, v in fixes.counts.items()}}
    return Score(notes, name, meta)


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
        group = list(range(i, j))
        # a chord's duplicate pitches: keep the longest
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
        group = sorted(by_pitch.values(), key=lambda k: -notes[k].pitch)
        # held notes that have ended, legato overlaps and re-struck pitches
        still: list[int] = []
        for a in active:
            if ends[a] <= t0 + 1e-9:
                ends[a] = min(ends[a], t0)  # rounding: a note ending at the onset does not overlap it
                continue
            if ends[a] - t0 <= LEGATO_OVERLAP_S or notes[a].pitch in by_pitch:
                ends[a] = t0
                continue
            still.append(a)
        active = still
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


# --------------------------------------------------------------------------------------------------
# MIDI files

_VIOLIN_NAME = re.compile(r"vio?l(in|ino|on)?\b|\bvln\b|\bvn\b|violin", re.IGNORECASE)
_NOT_VIOLIN = re.compile(r"viola|cello|violone|contrab", re.IGNORECASE)


def _is_violin(inst: pretty_midi.Instrument) -> bool:
    name = inst.name or ""
    if _NOT_VIOLIN.search(name):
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


# --------------------------------------------------------------------------------------------------
# generated melodies

_MAJOR = (0, 2, 4, 5, 7, 9, 11)
_MINOR = (0, 2, 3, 5, 7, 8, 11)  # harmonic minor
_CELLS = {
    "cantabile": ([1.0], [2.0], [1.5, 0.5], [0.5, 0.5], [3.0], [1.0]),
    "scalar": ([0.5, 0.5], [0.25, 0.25, 0.25, 0.25], [0.75, 0.25], [0.5, 0.25, 0.25]),
    "arpeggio": ([0.5, 0.5], [1 / 3, 1 / 3, 1 / 3], [0.25, 0.25, 0.25, 0.25], [1.0]),
    "detache": ([0.5, 0.5], [0.25, 0.25, 0.25, 0.25], [1.0], [0.5, 0.25, 0.25]),
}
_SLUR_PROB = {"cantabile": 0.5, "scalar": 0.7, "arpeggio": 0.6, "detache": 0.15}
_DOUBLE_STOP_INTERVALS = (3, 4, 7, 8, 9, 12)  # thirds, fifth, sixths, octave


def generate_melody(
    seed: int,
    duration_s: float = 30.0,
    tempo_bpm: float | None = None,
    *,
    pitch_min: int = VIOLIN_MIN,
    pitch_max: int = 93,
    double_stop_prob: float = 0.25,
    rest_prob: float = 0.06,
    slur_prob: float = 1.0,
    name: str | None = None,
) -> Score:
    """A seeded violin melody of about ``duration_s`` seconds (no note ends later).

    Phrases of 2 or 4 bars in a random key (major or harmonic minor) and metre, each with its own
    texture (cantabile, scales, arpeggios across the strings, détaché), register (so the hand
    shifts position and the bow crosses strings), dynamic arc (velocity phrase), and slur groups
    (``Note.slur``, scaled by ``slur_prob``); rests inside and between phrases; a double stop on some
    notes of a beat or longer (probability ``double_stop_prob``, always playable on adjacent
    strings). ``tempo_bpm`` defaults to a seeded value in 60..144. Deterministic per ``seed``.
    """
    rng = np.random.default_rng([int(seed), 0x3E1])
    tempo = float(tempo_bpm) if tempo_bpm else float(rng.uniform(60.0, 144.0))
    beat = 60.0 / tempo
    meter = int(rng.choice([2, 3, 4], p=[0.2, 0.3, 0.5]))
    tonic = int(rng.integers(12))
    minor = bool(rng.random() < 0.4)
    degrees = _MINOR if minor else _MAJOR
    scale = [p for p in range(pitch_min, pitch_max + 1) if (p - tonic) % 12 in degrees]
    if len(scale) < 8:
        raise ValueError(f"pitch range {pitch_min}..{pitch_max} is too narrow for a melody")
    top = len(scale) - 1
    idx = int(rng.integers(2, max(3, top // 2)))

    raw: list[list] = []  # [pitch, start_beats, dur_beats, velocity, slur, articulation]
    slur_id = 0
    t = 0.0
    total_beats = duration_s / beat
    while t < total_beats - 0.5:
        bars = int(rng.choice([2, 4]))
        texture = str(rng.choice(list(_CELLS)))
        center = int(rng.integers(1, top - 1))  # the phrase's register: shifts and crossings
        base_vel = float(rng.uniform(45, 105))
        swell = float(rng.uniform(-25, 25))
        shape = str(rng.choice(["arc", "cresc", "dim", "flat"]))
        direction = 1 if rng.random() < 0.5 else -1
        articulation = 0.6 if (texture == "detache" and rng.random() < 0.5) else float(rng.uniform(0.88, 1.0))
        p_start = t
        p_len = bars * meter
        phrase: list[list] = []
        while t < p_start + p_len - 1e-9 and t < total_beats:
            cell = list(_CELLS[texture][int(rng.integers(len(_CELLS[texture])))])
            for d in cell:
                x = (t - p_start) / p_len
                if rng.random() < rest_prob:
                    phrase.append([None, t, d, 0, -1, 1.0])
                    t += d
                    continue
                if texture == "arpeggio":
                    step = direction * int(rng.choice([2, 2, 3]))
                elif texture == "cantabile":
                    step = int(rng.choice([-4, -2, -1, -1, 1, 1, 2, 3, 4]))
                else:
                    step = direction * int(rng.choice([1, 1, 1, 2]))
                if rng.random() < 0.15:
                    direction = -direction
                step += int(np.sign(center - idx)) if abs(center - idx) > 5 and rng.random() < 0.5 else 0
                idx += step
                if idx < 0 or idx > top:  # reflect at the range limits
                    idx = -idx if idx < 0 else 2 * top - idx
                    direction = -direction
                idx = int(np.clip(idx, 0, top))
                if shape == "arc":
                    dyn = np.sin(np.pi * x)
                elif shape == "cresc":
                    dyn = x
                elif shape == "dim":
                    dyn = 1.0 - x
                else:
                    dyn = 0.5
                vel = base_vel + swell * (dyn - 0.5) * 2 + rng.normal(0, 4)
                if abs((t - p_start) % meter) < 1e-6:
                    vel += 6  # downbeat accent
                phrase.append([scale[idx], t, d, int(np.clip(round(vel), 20, 127)), -1, articulation])
                t += d
        # phrase ending: a long note then a breath
        if phrase and phrase[-1][0] is not None:
            phrase[-1][2] += float(rng.choice([0.5, 1.0]))
            t = phrase[-1][1] + phrase[-1][2]
        t += float(rng.choice([0.5, 1.0, 1.5]))
        # slurs over runs of 2-4 consecutive notes
        k = 0
        while k < len(phrase):
            if phrase[k][0] is not None and rng.random() < _SLUR_PROB[texture] * slur_prob:
                n_slur = int(rng.integers(2, 5))
                run = []
                for q in range(k, min(k + n_slur, len(phrase))):
                    if phrase[q][0] is None:
                        break
                    run.append(q)
                if len(run) >= 2:
                    for q in run:
                        phrase[q][4] = slur_id
                    slur_id += 1
                    k = run[-1] + 1
                    continue
            k += 1
        raw.extend(phrase)

    notes: list[Note] = []
    for pitch, start_b, dur_b, vel, slur, art in raw:
        if pitch is None:
            continue
        start = start_b * beat
        legato = 1.0 if (slur >= 0 and art > 0.8) else art
        end = min(start + dur_b * beat * legato, duration_s)
        if end - start < 0.05:
            continue
        notes.append(Note(int(pitch), float(start), float(end), int(vel), int(slur)))
        if dur_b >= 1.0 and rng.random() < double_stop_prob:
            options = [pitch - i for i in _DOUBLE_STOP_INTERVALS if pitch - i >= pitch_min]
            options = [q for q in options if double_stop_playable(q, pitch)]
            if options:
                low = int(options[int(rng.integers(len(options)))])
                notes.append(Note(low, float(start), float(end), int(vel), int(slur)))
    # a slur needs two onsets (notes may have been cut at the end): renumber in time order
    onsets_of: dict[int, set] = {}
    for n in notes:
        if n.slur >= 0:
            onsets_of.setdefault(n.slur, set()).add(n.start)
    renum: dict[int, int] = {}
    for n in sorted(notes, key=lambda n: n.start):
        if n.slur >= 0 and len(onsets_of[n.slur]) >= 2:
            renum.setdefault(n.slur, len(renum))
    notes = [replace(n, slur=renum.get(n.slur, -1)) for n in notes]
    meta = {
        "source": "generated",
        "seed": int(seed),
        "tempo_bpm": tempo,
        "meter": meter,
        "tonic": tonic,
        "minor": minor,
    }
    score = Score(notes, name or f"melody_{int(seed):04d}", meta)
    return validate_score(score, policy="refuse")


# --------------------------------------------------------------------------------------------------
# music21 corpus

#: Bump when the extraction below changes: cached parts of another version are not read.
CORPUS_EXTRACTOR_VERSION = 2
#: Tempo marks outside this range (quarter-note bpm) are clamped into it.
TEMPO_CLAMP_BPM = (40.0, 200.0)
DEFAULT_TEMPO_BPM = 100.0
_CORPUS_SUFFIXES = (".mxl", ".xml", ".musicxml")
_PART_NAME = re.compile(r"<part-name[^>]*>([^<]*)</part-name>")
_FIRST_VIOLIN = re.compile(r"\b(1|i|1st|first|primo)\b\.?", re.IGNORECASE)


def _require_music21():
    try:
        import music21  # noqa: F401
    except ImportError as e:
        raise ImportError(
            "corpus scores need music21, the optional extra: pip install 'violin-lightning[corpus]'"
        ) from e
    return music21


def _decode_xml(raw: bytes) -> str:
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return raw.decode("utf-16", errors="ignore")
    return raw.decode("utf-8", errors="ignore")


def _raw_part_names(path: Path) -> list[str]:
    """Part names read straight from a MusicXML file (fast; no music21 parse)."""
    if path.suffix == ".mxl":
        with zipfile.ZipFile(path) as z:
            names = [
                n for n in z.namelist() if not n.startswith("META-INF") and n.endswith((".xml", ".musicxml"))
            ]
            if not names:
                return []
            text = _decode_xml(z.read(names[0]))
    else:
        text = _decode_xml(path.read_bytes())
    return [m.strip() for m in _PART_NAME.findall(text)]


def _is_violin_name(name: str) -> bool:
    return bool(re.search(r"violin|violino", name, re.IGNORECASE)) and not _NOT_VIOLIN.search(name)


def corpus_violin_files() -> list[tuple[str, Path]]:
    """``(corpus-relative path, absolute path)`` of every MusicXML file of the music21 corpus with a
    part named violin/violino, sorted by relative path. Reads part names only (about 1 s)."""
    _require_music21()
    from music21 import corpus

    out = []
    for p in corpus.getPaths():
        p = Path(str(p))
        if p.suffix not in _CORPUS_SUFFIXES:
            continue
        s = p.as_posix()
        rel = s.split("/corpus/", 1)[1] if "/corpus/" in s else p.name
        try:
            names = _raw_part_names(p)
        except (OSError, zipfile.BadZipFile):
            continue
        if any(_is_violin_name(n) for n in names):
            out.append((rel, p))
    return sorted(out)


def _tempo_map(stream) -> tuple[np.ndarray, np.ndarray]:
    """Quarter-length offsets and the seconds at them, from the metronome marks of ``stream``
    (clamped to ``TEMPO_CLAMP_BPM``). Returns knots for piecewise-linear interpolation."""
    from music21 import tempo as m21tempo

    marks: dict[float, float] = {}
    for mm in stream.flatten().getElementsByClass(m21tempo.MetronomeMark):
        try:
            bpm = mm.getQuarterBPM()
        except Exception:  # a mark without a number
            bpm = None
        if bpm is None or not np.isfinite(bpm) or bpm <= 0:
            continue
        marks[float(mm.offset)] = float(np.clip(bpm, *TEMPO_CLAMP_BPM))
    if 0.0 not in marks:
        first = min(marks) if marks else None
        marks[0.0] = marks[first] if first is not None else DEFAULT_TEMPO_BPM
    offs = np.array(sorted(marks))
    bpms = np.array([marks[o] for o in offs])
    secs = np.concatenate([[0.0], np.cumsum(np.diff(offs) * 60.0 / bpms[:-1])])
    # extend one knot far past the end with the last tempo
    offs = np.append(offs, offs[-1] + 1e6)
    secs = np.append(secs, secs[-1] + 1e6 * 60.0 / bpms[-1])
    return offs, secs


def _dynamic_map(part) -> tuple[np.ndarray, np.ndarray]:
    from music21 import dynamics

    offs, vels = [0.0], [80.0]
    for d in part.flatten().getElementsByClass(dynamics.Dynamic):
        scalar = getattr(d, "volumeScalar", None)
        if scalar is None:
            continue
        offs.append(float(d.offset))
        vels.append(float(np.clip(scalar * 127.0, 20, 127)))
    order = np.argsort(offs, kind="stable")
    return np.asarray(offs)[order], np.asarray(vels)[order]


def part_to_score(part, tempo_source, name: str) -> tuple[Score, int]:
    """Convert one music21 part to a :class:`Score` directly (no MIDI round trip). Ties are merged,
    repeats are not expanded, grace notes are dropped (their count is returned), chords become
    simultaneous notes, dynamics marks set velocities, and Slur spanners set ``Note.slur``.
    ``tempo_source`` is the stream whose metronome marks give the tempo (usually the whole score).
    Returns ``(score, n_grace_dropped)``; the score is not validated."""
    from music21 import chord as m21chord
    from music21 import note as m21note
    from music21 import spanner as m21spanner

    t_offs, t_secs = _tempo_map(tempo_source)
    d_offs, d_vels = _dynamic_map(part)
    flat = list(part.flatten().notes)
    position = {id(el): k for k, el in enumerate(flat)}
    # a Slur spanner read from MusicXML holds its first and last notes only: the slur covers every
    # note between them
    slur_at = np.full(len(flat), -1)
    slurs = part.spannerBundle.getByClass(m21spanner.Slur) if hasattr(part, "spannerBundle") else []
    for g, sl in enumerate(slurs):
        ks = [position[id(el)] for el in sl.getSpannedElements() if id(el) in position]
        if not ks:
            continue
        span = slur_at[min(ks) : max(ks) + 1]
        span[span < 0] = g
    events = []  # [start_ql, end_ql, pitch, velocity, slur]; slur ids are renumbered below
    open_ties: dict[int, int] = {}
    grace = 0
    for k_el, el in enumerate(flat):
        if isinstance(el, m21note.Unpitched):
            continue
        ql = float(el.duration.quarterLength)
        if el.duration.isGrace or ql <= 0:
            grace += 1
            continue
        start = float(el.offset)
        subs = list(el.notes) if isinstance(el, m21chord.Chord) else [el]
        group = int(slur_at[k_el])
        dyn = float(d_vels[max(0, np.searchsorted(d_offs, start, side="right") - 1)])
        accent = 12.0 if any(a.name in ("accent", "strong accent") for a in el.articulations) else 0.0
        for sub in subs:
            if not hasattr(sub, "pitch"):
                continue
            pitch = int(sub.pitch.midi)
            tie = getattr(sub, "tie", None) or getattr(el, "tie", None)
            ttype = tie.type if tie is not None else None
            if ttype in ("continue", "stop") and pitch in open_ties:
                events[open_ties[pitch]][1] = start + ql
                if ttype == "stop":
                    del open_ties[pitch]
                continue
            events.append([start, start + ql, pitch, min(127.0, dyn + accent), group])
            if ttype in ("start", "continue"):
                open_ties[pitch] = len(events) - 1
    if not events:
        return Score([], name), grace
    ev = np.array(events, dtype=np.float64)
    starts = np.interp(ev[:, 0], t_offs, t_secs)
    ends = np.interp(ev[:, 1], t_offs, t_secs)
    renum: dict[int, int] = {}
    notes = []
    for k in np.argsort(starts, kind="stable"):
        g = int(ev[k, 4])
        if g >= 0:
            g = renum.setdefault(g, len(renum))
        notes.append(Note(int(ev[k, 2]), float(starts[k]), float(ends[k]), int(round(ev[k, 3])), g))
    return Score(notes, name), grace


def _cache_file(cache_dir: Path, rel: str, abspath: Path) -> Path:
    try:
        size = abspath.stat().st_size
    except OSError:
        size = -1
    key = hashlib.sha1(f"{rel}|{size}|v{CORPUS_EXTRACTOR_VERSION}".encode()).hexdigest()[:12]
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", rel)
    return cache_dir / f"m21v{CORPUS_EXTRACTOR_VERSION}_{slug}_{key}.json"


def _write_json_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _extract_file(rel: str, abspath: Path) -> dict:
    """Parse one corpus file and extract its violin parts (raw, unvalidated)."""
    from music21 import converter

    record = {"corpus_path": rel, "extractor_version": CORPUS_EXTRACTOR_VERSION, "parts": [], "skipped": []}
    try:
        s = converter.parse(str(abspath))
    except Exception as e:  # music21 raises many kinds on malformed files
        record["skipped"].append({"part": None, "error": f"{type(e).__name__}: {e}"})
        return record
    violin_index = 0
    for k, part in enumerate(getattr(s, "parts", [])):
        pname = (part.partName or "").strip()
        if not _is_violin_name(pname):
            continue
        violin_index += 1
        name = (
            f"{Path(rel).with_suffix('').as_posix().replace('/', '_')}_{re.sub(r'[^A-Za-z0-9]+', '', pname)}"
        )
        try:
            score, grace = part_to_score(part, s, name)
        except Exception as e:  # a malformed part (repeats, spanners) is skipped, not fatal
            record["skipped"].append({"part": pname, "error": f"{type(e).__name__}: {e}"})
            continue
        if not score.notes:
            record["skipped"].append({"part": pname, "error": "no notes"})
            continue
        first = violin_index == 1 or bool(
            _FIRST_VIOLIN.search(pname.replace("Violin", "").replace("Violino", ""))
        )
        d = score.to_dict()
        d["meta"] = {
            "source": "music21",
            "corpus_path": rel,
            "part_index": k,
            "part_name": pname,
            "first_violin": first,
            "grace_notes_dropped": grace,
        }
        record["parts"].append(d)
    return record


def corpus_scores(
    cache_dir: str | os.PathLike,
    max_parts: int | None = None,
    parts: str = "violin",
    policy: str = "transpose",
    progress: bool = True,
) -> list[Score]:
    """Violin parts of the music21 corpus as validated scores.

    ``parts="violin"`` gives every violin part (first and second violins), ``"first"`` only the
    first violin of each piece. Files are visited in sorted corpus-path order and parsing stops once
    ``max_parts`` parts are collected. Each parsed file's parts are cached as one JSON file under
    ``cache_dir`` (keyed by corpus path, file size and ``CORPUS_EXTRACTOR_VERSION``; written
    atomically), so only the first call pays for music21's parsing (about 18 min for the whole
    corpus on 2 cores). A part that fails to extract is skipped with a warning. Validation repairs
    are summarised in one :class:`ScoreWarning` per part and in ``meta["validation"]``.

    Raises ``ImportError`` with an install hint when music21 is absent.
    """
    _require_music21()
    if parts not in ("violin", "first"):
        raise ValueError(f"parts must be 'violin' or 'first', got {parts!r}")
    from tqdm.auto import tqdm

    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    files = corpus_violin_files()
    out: list[Score] = []
    bar = tqdm(files, desc="corpus violin parts", unit="file", disable=not progress)
    for rel, abspath in bar:
        if max_parts is not None and len(out) >= max_parts:
            break
        cf = _cache_file(cache_dir, rel, abspath)
        record = None
        if cf.exists():
            try:
                record = json.loads(cf.read_text())
                if (
                    record.get("extractor_version") != CORPUS_EXTRACTOR_VERSION
                    or record.get("corpus_path") != rel
                ):
                    record = None
            except (OSError, json.JSONDecodeError):
                record = None
        if record is None:
            record = _extract_file(rel, abspath)
            _write_json_atomic(cf, record)
        for sk in record.get("skipped", []):
            warnings.warn(
                f"corpus file {rel!r}: skipped part {sk['part']!r}: {sk['error']}", ScoreWarning, stacklevel=2
            )
        for d in record["parts"]:
            if max_parts is not None and len(out) >= max_parts:
                break
            if parts == "first" and not d["meta"].get("first_violin", False):
                continue
            score = Score.from_dict(d)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ScoreWarning)
                    score = validate_score(score, policy=policy)
            except ScoreError as e:
                warnings.warn(f"corpus file {rel!r}: part refused: {e}", ScoreWarning, stacklevel=2)
                continue
            fixes = {k: v for k, v in score.meta["validation"].items() if k != "policy"}
            if fixes:
                warnings.warn(f"corpus part {score.name!r} repaired: {fixes}", ScoreWarning, stacklevel=2)
            out.append(score)
        bar.set_postfix(parts=len(out))
    bar.close()
    return out
