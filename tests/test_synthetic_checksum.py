"""The synthetic violinist's takes are bit-identical from one version of the code to the next.

A small dataset is written by the dataset builder (``make_dataset``, as ``violin-synth`` and the
demo's ``prepare_data`` call it) with the demo's dataset seed and settings (seed 0, 6 performers,
30 fps, 24 kHz, melody source); only the number and length of the pieces are small. Every take the
builder saves is caught in memory, and a SHA-256 runs over every array (joints, violin, bow), every
audio sample (float32, before the 16-bit WAV), the performed score (every note's pitch, times,
velocity, slur), the metadata and the MIDI file written to disk. The digest was recorded on the code
before the synthetic violinist became a package and before ``render_violin``, ``generate_melody`` and
``validate_score`` were split into named steps: those changes keep the order of the random draws and
every floating-point operation, so the digest must not move. A change that means to alter the data
records a new digest here and says why.

The digest is of float arithmetic: another NumPy/SciPy build or CPU may round differently, so on such
a platform the first failure names the take whose arrays differ (record the platform's digest then).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np

from violin_lightning.data.audio import render_violin
from violin_lightning.data.score import Note, Score
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.score.playable import validate_score
from violin_lightning.data.take import MIDI_FILE, Take

#: The demo's dataset (conf/data/synthetic.yaml with conf/experiment/demo.yaml), two short pieces.
DATASET = dict(
    n_performers=6, n_pieces=2, piece_seconds=12.0, seed=0, source="melody", fps=30, sample_rate=24000
)
#: SHA-256 of the dataset above (see :func:`take_digest`), one per take, recorded on the code before
#: the refactor.
DIGESTS = {
    "p0_melody_000_000": "3e17e2699e19b3b33a0a42a551c3db21dc65ef8fa62cbd87974fa64f8464df98",
    "p0_melody_000_001": "97736782cee197e137e67c78bda8f51f89a4126cd3091247e13a5b4a36c84055",
    "p1_melody_000_000": "54432e9efd9f79944f038741762cdf13d940bc1aba90e2d33981618ecb6b0a50",
    "p1_melody_000_001": "71bf908d898fc62c4bc19a06d8b1430b8447b5fdac213b38d8ee62411a2cd81a",
    "p2_melody_000_000": "d5063491fc9f35b8d624febd4c71180753c5880f92358924f4fd5236ea5d7c74",
    "p2_melody_000_001": "b69fe82ab17a93b700cd9f21b621006ffe58edc129b06e3a0b3bdb6813937ed0",
    "p3_melody_000_000": "db7a56d1af5e4794141855ddf2e39f6631ce8df65ebb9655fd17776f64b69ac0",
    "p3_melody_000_001": "04d73f664929a8d0b0238adcaed616621498b860287cfa9063113f60f89c90ba",
    "p4_melody_000_000": "6f6917aafffddebc75e3a2446ce86a2a374558f1c751ae2d669d0e4089120144",
    "p4_melody_000_001": "deafb3ee5469d232892fe6613ab09a8b5dc47dde36036a50301d0c79ffbe6b7e",
    "p5_melody_000_000": "25f30eb55b93c4ca3b24509fce0a422bc856eaae6034a088d4ce310cec2a13de",
    "p5_melody_000_001": "5b6b9860db6dd851282058e5fabfa14edfedfa781ee792897d043c1e0ba42714",
}
#: SHA-256 of ``validate_score(_messy_score())`` (notes, metadata and warnings).
VALIDATED_DIGEST = "983974adaf4711d6f93d667881ba36883110caccd47d3b2052692d18a0f45e86"
#: SHA-256 of the NumPy synthesiser's samples for a melody without bow curves.
VELOCITY_AUDIO_DIGEST = "0c3c9513563cb3dbfc6237950edbf53056ff877bc07eb52bbd40f437a7ea5938"


def _update_array(h, name: str, a: np.ndarray) -> None:
    a = np.ascontiguousarray(a)
    h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
    h.update(a.tobytes())


def take_digest(take: Take, midi_bytes: bytes) -> str:
    """SHA-256 over a take's arrays, audio samples, notes, metadata and MIDI file."""
    h = hashlib.sha256()
    for name in ("joints", "violin", "bow", "audio"):
        _update_array(h, name, getattr(take, name))
    notes = [(n.pitch, n.start, n.end, n.velocity) for inst in take.midi.instruments for n in inst.notes]
    _update_array(h, "notes", np.array(notes, np.float64).reshape(-1, 4))
    meta = dict(
        name=take.name, performer=take.performer, piece=take.piece, fps=take.fps, sample_rate=take.sample_rate,
        source=take.source, extra=take.extra,
    )  # fmt: skip
    h.update(json.dumps(meta, sort_keys=True).encode())
    h.update(midi_bytes)
    return h.hexdigest()


def dataset_digests(out_dir: Path, monkeypatch, **kw) -> dict[str, str]:
    """Run ``make_dataset(out_dir, **kw)`` and return ``{take name: digest}`` of every take it saves."""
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
    return {
        name: take_digest(saved[name], (out_dir / name / MIDI_FILE).read_bytes()) for name in sorted(saved)
    }


def test_the_demo_seed_gives_the_recorded_takes(tmp_path, monkeypatch):
    got = dataset_digests(tmp_path / "takes", monkeypatch, **DATASET)
    assert len(got) == 12
    assert got == DIGESTS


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
    h = hashlib.sha256()
    _update_array(h, "notes", np.array([[n.pitch, n.start, n.end, n.velocity, n.slur] for n in fixed.notes]))
    h.update(json.dumps([fixed.meta, [str(w.message) for w in caught]], sort_keys=True).encode())
    assert len(fixed.notes) < len(_messy_score().notes)
    assert h.hexdigest() == VALIDATED_DIGEST


def test_render_violin_from_velocities_as_recorded():
    """The synthesiser's other path (loudness from the velocities, no bow curves), as in ``violin-audio``."""
    y = render_violin(generate_melody(3, 10.0), 24000, seed=5)
    h = hashlib.sha256()
    _update_array(h, "audio", y)
    assert h.hexdigest() == VELOCITY_AUDIO_DIGEST
