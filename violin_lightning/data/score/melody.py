"""A seeded violin melody generator: phrases of varied texture, register, dynamics, slurs, rests and
double stops, always playable."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from violin_lightning.data.score import Note, Score
from violin_lightning.data.score.playable import VIOLIN_MIN, double_stop_playable, validate_score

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
    key, idx = _key(rng, tempo_bpm, pitch_min, pitch_max)
    raw: list[list] = []  # [pitch, start_beats, dur_beats, velocity, slur, articulation]
    slur_id = 0
    t = 0.0
    total_beats = duration_s / key.beat
    while t < total_beats - 0.5:
        phrase, t, idx, texture = _phrase(rng, key, t, idx, total_beats, rest_prob)
        slur_id = _slur_runs(rng, phrase, _SLUR_PROB[texture] * slur_prob, slur_id)
        raw.extend(phrase)
    notes = _renumber_slurs(_notes(rng, raw, key.beat, duration_s, double_stop_prob, pitch_min))
    meta = {
        "source": "generated",
        "seed": int(seed),
        "tempo_bpm": key.tempo,
        "meter": key.meter,
        "tonic": key.tonic,
        "minor": key.minor,
    }
    score = Score(notes, name or f"melody_{int(seed):04d}", meta)
    return validate_score(score, policy="refuse")


@dataclass(frozen=True)
class _Key:
    """A melody's tempo (bpm; ``beat`` in s), metre (beats per bar), key (tonic pitch class, minor or
    major) and the scale's pitches in range (``top`` is the last index)."""

    tempo: float
    beat: float
    meter: int
    tonic: int
    minor: bool
    scale: list[int]
    top: int


def _key(rng, tempo_bpm: float | None, pitch_min: int, pitch_max: int) -> tuple[_Key, int]:
    """The melody's tempo (``tempo_bpm`` or seeded), metre and key, and the scale degree it starts on."""
    tempo = float(tempo_bpm) if tempo_bpm else float(rng.uniform(60.0, 144.0))
    meter = int(rng.choice([2, 3, 4], p=[0.2, 0.3, 0.5]))
    tonic = int(rng.integers(12))
    minor = bool(rng.random() < 0.4)
    degrees = _MINOR if minor else _MAJOR
    scale = [p for p in range(pitch_min, pitch_max + 1) if (p - tonic) % 12 in degrees]
    if len(scale) < 8:
        raise ValueError(f"pitch range {pitch_min}..{pitch_max} is too narrow for a melody")
    top = len(scale) - 1
    idx = int(rng.integers(2, max(3, top // 2)))
    return _Key(tempo, 60.0 / tempo, meter, tonic, minor, scale, top), idx


@dataclass(frozen=True)
class _PhraseStyle:
    """One phrase's length (bars), texture, register (the scale degree it leans to), dynamic arc
    (base velocity, swell, shape), starting direction and articulation (the part of a beat sounded)."""

    bars: int
    texture: str
    center: int
    base_vel: float
    swell: float
    shape: str
    direction: int
    articulation: float


def _phrase_style(rng, top: int) -> _PhraseStyle:
    bars = int(rng.choice([2, 4]))
    texture = str(rng.choice(list(_CELLS)))
    center = int(rng.integers(1, top - 1))  # the phrase's register: shifts and crossings
    base_vel = float(rng.uniform(45, 105))
    swell = float(rng.uniform(-25, 25))
    shape = str(rng.choice(["arc", "cresc", "dim", "flat"]))
    direction = 1 if rng.random() < 0.5 else -1
    articulation = 0.6 if (texture == "detache" and rng.random() < 0.5) else float(rng.uniform(0.88, 1.0))
    return _PhraseStyle(bars, texture, center, base_vel, swell, shape, direction, articulation)


def _phrase(rng, key: _Key, t: float, idx: int, total_beats: float, rest_prob: float):
    """One phrase from beat ``t`` and scale degree ``idx``: cells of its texture, rests, a long last
    note and a breath. Returns ``(notes [[pitch or None, start, dur, velocity, slur, articulation]],
    the beat after the breath, the last degree, the texture)``."""
    st = _phrase_style(rng, key.top)
    direction = st.direction
    p_start = t
    p_len = st.bars * key.meter
    phrase: list[list] = []
    while t < p_start + p_len - 1e-9 and t < total_beats:
        cell = list(_CELLS[st.texture][int(rng.integers(len(_CELLS[st.texture])))])
        for d in cell:
            x = (t - p_start) / p_len
            if rng.random() < rest_prob:
                phrase.append([None, t, d, 0, -1, 1.0])
                t += d
                continue
            idx, direction = _next_degree(rng, st, direction, idx, key.top)
            vel = st.base_vel + st.swell * (_dynamic(st.shape, x) - 0.5) * 2 + rng.normal(0, 4)
            if abs((t - p_start) % key.meter) < 1e-6:
                vel += 6  # downbeat accent
            phrase.append([key.scale[idx], t, d, int(np.clip(round(vel), 20, 127)), -1, st.articulation])
            t += d
    # phrase ending: a long note then a breath
    if phrase and phrase[-1][0] is not None:
        phrase[-1][2] += float(rng.choice([0.5, 1.0]))
        t = phrase[-1][1] + phrase[-1][2]
    t += float(rng.choice([0.5, 1.0, 1.5]))
    return phrase, t, idx, st.texture


def _next_degree(rng, st: _PhraseStyle, direction: int, idx: int, top: int) -> tuple[int, int]:
    """The next scale degree (a step of the texture, drawn toward the phrase's register, reflected at
    the range limits) and the direction after it."""
    if st.texture == "arpeggio":
        step = direction * int(rng.choice([2, 2, 3]))
    elif st.texture == "cantabile":
        step = int(rng.choice([-4, -2, -1, -1, 1, 1, 2, 3, 4]))
    else:
        step = direction * int(rng.choice([1, 1, 1, 2]))
    if rng.random() < 0.15:
        direction = -direction
    step += int(np.sign(st.center - idx)) if abs(st.center - idx) > 5 and rng.random() < 0.5 else 0
    idx += step
    if idx < 0 or idx > top:  # reflect at the range limits
        idx = -idx if idx < 0 else 2 * top - idx
        direction = -direction
    return int(np.clip(idx, 0, top)), direction


def _dynamic(shape: str, x: float) -> float:
    """The phrase's dynamic (0..1) at ``x`` (0..1 through the phrase) for its ``shape``."""
    if shape == "arc":
        return np.sin(np.pi * x)
    if shape == "cresc":
        return x
    if shape == "dim":
        return 1.0 - x
    return 0.5


def _slur_runs(rng, phrase: list[list], prob: float, slur_id: int) -> int:
    """Slurs over runs of 2-4 consecutive notes of ``phrase`` (in place), each run starting with
    probability ``prob``; returns the next slur id."""
    k = 0
    while k < len(phrase):
        if phrase[k][0] is not None and rng.random() < prob:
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
    return slur_id


def _notes(rng, raw: list[list], beat: float, duration_s: float, double_stop_prob: float, pitch_min: int):
    """The notes in seconds (articulated, cut at ``duration_s``), with a playable double stop below some
    notes of a beat or longer."""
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
    return notes


def _renumber_slurs(notes: list[Note]) -> list[Note]:
    """A slur needs two onsets (notes may have been cut at the end): slurs renumbered in time order,
    those with one onset removed."""
    onsets_of: dict[int, set] = {}
    for n in notes:
        if n.slur >= 0:
            onsets_of.setdefault(n.slur, set()).add(n.start)
    renum: dict[int, int] = {}
    for n in sorted(notes, key=lambda n: n.start):
        if n.slur >= 0 and len(onsets_of[n.slur]) >= 2:
            renum.setdefault(n.slur, len(renum))
    return [replace(n, slur=renum.get(n.slur, -1)) for n in notes]
