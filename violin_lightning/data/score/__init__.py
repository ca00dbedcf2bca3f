"""A score: the notes a take plays, independent of where they came from. This module holds the
:class:`Score` and :class:`Note` types (and their MIDI and array forms); the modules beside it hold
where scores come from and how they are made playable:

* :mod:`.playable` — :func:`~.playable.validate_score` makes a score playable on a violin (range,
  note lengths, at most a double stop on adjacent strings) or refuses it, naming the score and note;
* :mod:`.midi` — :func:`~.midi.score_from_midi` reads the violin part of a MIDI file;
* :mod:`.melody` — :func:`~.melody.generate_melody`, a seeded melody generator;
* :mod:`.corpus` — :func:`~.corpus.corpus_scores`, violin parts of the music21 corpus.

Every source goes through :func:`~.playable.validate_score`. Times are in seconds, pitches are MIDI
note numbers, velocities are 1..127.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pretty_midi

#: General MIDI program 40 is "Violin".
GM_VIOLIN = 40


@dataclass(frozen=True)
class Note:
    """One note. Times in seconds; ``velocity`` in 1..127; ``slur`` is a group id (notes sharing a
    non-negative id are played in one bow stroke), -1 for none."""

    pitch: int
    start: float
    end: float
    velocity: int = 80
    slur: int = -1

    @property
    def duration(self) -> float:
        return self.end - self.start


@dataclass
class Score:
    notes: list[Note]
    name: str = "score"
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.notes = sorted(self.notes, key=lambda n: (n.start, n.pitch))

    @property
    def duration(self) -> float:
        return max((n.end for n in self.notes), default=0.0)

    def shifted(self, dt: float) -> Score:
        return Score(
            [replace(n, start=n.start + dt, end=n.end + dt) for n in self.notes], self.name, dict(self.meta)
        )

    def to_pretty_midi(self, program: int = GM_VIOLIN) -> pretty_midi.PrettyMIDI:
        pm = pretty_midi.PrettyMIDI(initial_tempo=120.0)
        inst = pretty_midi.Instrument(program=program, name="violin")
        for n in self.notes:
            inst.notes.append(
                pretty_midi.Note(
                    velocity=int(n.velocity), pitch=int(n.pitch), start=float(n.start), end=float(n.end)
                )
            )
        pm.instruments.append(inst)
        return pm

    @classmethod
    def from_pretty_midi(cls, pm: pretty_midi.PrettyMIDI, name: str = "score") -> Score:
        notes = [
            Note(int(n.pitch), float(n.start), float(n.end), int(n.velocity))
            for inst in pm.instruments
            if not inst.is_drum
            for n in inst.notes
        ]
        return cls(notes, name)

    def as_array(self) -> np.ndarray:
        """``[N, 4]`` float64 array of (onset_s, offset_s, pitch_midi, velocity_1_127), the shared
        notes-array layout."""
        return np.array(
            [[n.start, n.end, n.pitch, n.velocity] for n in self.notes], dtype=np.float64
        ).reshape(-1, 4)

    @classmethod
    def from_array(cls, notes: np.ndarray, name: str = "score", slur: np.ndarray | None = None) -> Score:
        """Inverse of :meth:`as_array`: ``notes [N, 4]`` (onset_s, offset_s, pitch_midi, velocity);
        ``slur [N]`` optional group ids (-1 for none)."""
        a = np.asarray(notes, dtype=np.float64).reshape(-1, 4)
        groups = np.full(len(a), -1) if slur is None else np.asarray(slur).reshape(-1)
        return cls(
            [
                Note(int(round(p)), float(s), float(e), int(round(v)), int(g))
                for (s, e, p, v), g in zip(a, groups)
            ],
            name,
        )

    def to_dict(self) -> dict:
        """JSON-serialisable form: ``{"name", "meta", "notes": [[pitch, start_s, end_s, velocity, slur], ...]}``."""
        return {
            "name": self.name,
            "meta": dict(self.meta),
            "notes": [[n.pitch, n.start, n.end, n.velocity, n.slur] for n in self.notes],
        }

    @classmethod
    def from_dict(cls, d: dict) -> Score:
        """Inverse of :meth:`to_dict`."""
        notes = [Note(int(p), float(s), float(e), int(v), int(g)) for p, s, e, v, g in d["notes"]]
        return cls(notes, str(d.get("name", "score")), dict(d.get("meta", {})))
