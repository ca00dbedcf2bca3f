"""The synthetic violinist's takes are the recorded ones from one version of the code to the next.

A small dataset is written by the dataset builder (``make_dataset``, as ``violin-synth`` and the
demo's ``prepare_data`` call it) with the demo's dataset seed and settings (seed 0, 6 performers,
30 fps, 24 kHz, melody source); only the number and length of the pieces are small. Every take the
builder saves is caught in memory and pinned (tests/_pins.py, tests/pins/synthetic.json): every array
(joints, violin, bow, the audio samples before the 16-bit WAV, the notes' times) by its fingerprint at
the tolerance of float32's rounding, and the integers exactly: shapes, the notes' pitches, velocities
and slurs, the metadata's integers and strings, and the MIDI file's bytes (times quantised to ticks).
Refactors that keep the order of the random draws and every floating-point operation keep the pin; a
change that means to alter the data records a new one (``VIOLIN_RECORD_PINS=1``) and says why. Another
CPU, BLAS or NumPy build rounds a few last bits otherwise, which the tolerance absorbs; a seed + 1 or
one constant of the synthesiser x 1.0001 does not pass (the mutation tests below).
"""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path

import numpy as np
import pytest

from tests._pins import RECORD, assert_pinned, mismatches
from violin_lightning.data import audio as audio_mod
from violin_lightning.data.audio import render_violin
from violin_lightning.data.score import Note, Score
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.score.playable import validate_score
from violin_lightning.data.take import MIDI_FILE, Take

#: The demo's dataset (conf/data/synthetic.yaml with conf/experiment/demo.yaml), two short pieces.
DATASET = dict(
    n_performers=6, n_pieces=2, piece_seconds=12.0, seed=0, source="melody", fps=30, sample_rate=24000
)
#: Float32 rounding steps of the synthesiser's arrays: float64 arithmetic stored once as float32 (the
#: audio) or kept as float64, with margin. The tolerance of the pins (tests/_pins.py).
SYNTH_DEPTH = 16


def _flat(prefix: str, value) -> dict:
    """A JSON-like value as pin entries: ints, strings and bools exactly, floats within the tolerance."""
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in _flat(f"{prefix}/{key}", item).items()}
    if isinstance(value, (list, tuple)):
        if all(isinstance(v, (bool, int)) for v in value):
            return {prefix: np.asarray(value, np.int64)}
        return {k: v for i, item in enumerate(value) for k, v in _flat(f"{prefix}/{i}", item).items()}
    return {prefix: value}


def take_pin(take: Take, midi_bytes: bytes) -> dict:
    """A take's pin entries: arrays, audio samples, notes, metadata and MIDI file."""
    out = {name: getattr(take, name) for name in ("joints", "violin", "bow", "audio")}
    notes = [n for inst in take.midi.instruments for n in inst.notes]
    out["note_pitch"] = np.array([n.pitch for n in notes], np.int64)
    out["note_velocity"] = np.array([n.velocity for n in notes], np.int64)
    out["note_times"] = np.array([(n.start, n.end) for n in notes], np.float64).reshape(-1, 2)
    meta = dict(name=take.name, performer=take.performer, piece=take.piece, fps=take.fps, sample_rate=take.sample_rate,
                source=take.source, extra=take.extra)  # fmt: skip
    out |= _flat("meta", meta)
    out["midi_file_sha"] = hashlib.sha256(midi_bytes).hexdigest()
    return out


def dataset_pins(out_dir: Path, monkeypatch, **kw) -> dict[str, dict]:
    """Run ``make_dataset(out_dir, **kw)`` and return ``{take name: pin entries}`` of every take it saves."""
    from violin_lightning.data.synthetic import make_dataset

    saved: dict[str, Take] = {}
    save = Take.save

    def catching_save(self, directory, overwrite=False):
        path = save(self, directory, overwrite=overwrite)
        saved[Path(path).name] = self
        return path

    monkeypatch.setattr(Take, "save", catching_save)
    paths = make_dataset(out_dir, workers=1, **kw)
    assert sorted(saved) == sorted(p.name for p in paths)
    return {name: take_pin(saved[name], (out_dir / name / MIDI_FILE).read_bytes()) for name in sorted(saved)}


def test_the_demo_seed_gives_the_recorded_takes(tmp_path, monkeypatch):
    got = dataset_pins(tmp_path / "takes", monkeypatch, **DATASET)
    assert len(got) == 12
    for name, entries in got.items():
        assert_pinned("synthetic", name, entries, SYNTH_DEPTH)


@pytest.mark.skipif(RECORD, reason="recording pins")
@pytest.mark.parametrize("mutation", ["seed + 1", "_GAIN x 1.0001", "BOW_SPEED_REF x 1.0001"])
def test_the_takes_pin_fails_on_a_seed_or_a_constant_changed(tmp_path, monkeypatch, mutation):
    """A seed + 1, or one constant of the synthesiser x 1.0001 (the output gain; the bow speed of full
    loudness), moves every take beyond the tolerance: the pin keeps the protection of a hash."""
    kw = dict(DATASET)
    if mutation == "seed + 1":
        kw["seed"] += 1
    else:
        name = mutation.split()[0]
        monkeypatch.setattr(audio_mod, name, getattr(audio_mod, name) * 1.0001)
    got = dataset_pins(tmp_path / "takes", monkeypatch, **kw)
    failed = {name for name, entries in got.items() if mismatches("synthetic", name, entries, SYNTH_DEPTH,
            record=False)}
    assert failed == set(got) and len(got) == 12


def _messy_score() -> Score:
    """Notes that need every repair of ``validate_score``: out of range, zero and negative lengths,
    too short, bad velocities, chords of three, unplayable double stops, legato overlaps, re-strikes."""
    rng = np.random.default_rng(19)
    notes, t = [], 0.0
    for _ in range(300):
        t += float(rng.choice([0.0, 0.01, 0.12, 0.3]))
        dur = float(rng.choice([-0.05, 0.0, 0.005, 0.1, 0.4, 0.9]))
        notes.append(
            Note(int(rng.integers(30, 120)), t, t + dur, int(rng.integers(-5, 140)), int(rng.integers(-1, 3)))
        )
    return Score(notes, "messy")


def test_validate_score_repairs_as_recorded():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fixed = validate_score(_messy_score())
    notes = np.array([[n.pitch, n.velocity, n.slur] for n in fixed.notes], np.int64)
    times = np.array([[n.start, n.end] for n in fixed.notes], np.float64)
    assert 0 < len(fixed.notes) < len(_messy_score().notes)
    pin = {"notes": notes, "times": times, "warnings": "\n".join(str(w.message) for w in caught)} | _flat("meta",
            fixed.meta)
    assert_pinned("synthetic", "validated_score", pin, SYNTH_DEPTH)


def test_render_violin_from_velocities_as_recorded():
    """The synthesiser's other path (loudness from the velocities, no bow curves), as in ``violin-audio``."""
    y = render_violin(generate_melody(3, 10.0), 24000, seed=5)
    assert_pinned("synthetic", "velocity_audio", {"audio": y}, SYNTH_DEPTH)


@pytest.mark.skipif(RECORD, reason="recording pins")
@pytest.mark.parametrize("mutation", ["seed + 1", "_GAIN x 1.0001"])
def test_the_velocity_audio_pin_fails_on_a_seed_or_a_constant_changed(monkeypatch, mutation):
    seed = 5
    if mutation == "seed + 1":
        seed += 1
    else:
        monkeypatch.setattr(audio_mod, "_GAIN", audio_mod._GAIN * 1.0001)
    y = render_violin(generate_melody(3, 10.0), 24000, seed=seed)
    assert mismatches("synthetic", "velocity_audio", {"audio": y}, SYNTH_DEPTH, record=False)
